"""Batched rig simulation: scenarios, fault switching, disturbances and test signal.

:class:`RigSimulator` drives :class:`amb_env.sim.simulator.BlockSimulator` with the inputs of
:data:`amb_env.channels.INPUTS`: the test signal (same for every run), and per run the
disturbances of :mod:`amb_env.sim.disturbances`. Each run follows its own
:class:`~amb_env.sim.scenario.Scenario`; the plant switches at the exact sample of each
fault onset (and of each staircase level of a ramp, see :mod:`amb_env.model.variants`) with
``BlockSimulator.set_model(..., offset=sample)``, which keeps the physical state, and so
the displacement, continuous. Runs start at rest (zero state) in their initial plant.

Sample ``k`` is at time ``k / fs``; an event is active from the first sample with
``k / fs >= onset_s``. Labels (state, severity) are the scenario's; the plant's
severity follows them to within the staircase of :data:`~amb_env.model.variants.SEVERITY_GRID`.
"""

from __future__ import annotations

import sys
import warnings
from dataclasses import asdict, dataclass

import numpy as np
from tqdm import tqdm

from amb_env.channels import IDX_CURR, IDX_DISP, INPUTS
from amb_env.model.build import resolve
from amb_env.model.modal import DiscreteModalModel
from amb_env.model.rigs import OperatingPoint, RigParams
from amb_env.model.variants import REFERENCE, VariantKey, build_variants, plant_levels, snap_operating_point
from amb_env.records import MeasurementRecord, RecordTruth
from amb_env.sim.disturbances import DisturbanceConfig, DisturbanceGenerator, generate_batch
from amb_env.sim.fit_shift import add_loose_fit_unbalance, loose_fit_phase, loose_nut_severity
from amb_env.sim.limits import ActuatorLimitWarning, margin_summary
from amb_env.sim.scenario import FaultEvent, Scenario
from amb_env.sim.signals import ExcitationSignal
from amb_env.sim.simulator import BlockSimulator

DEFAULT_DISTURBANCES = DisturbanceConfig()

__all__ = ["BlockRecord", "RigSimulator", "plant_schedule", "simulate_record"]


@dataclass(frozen=True, eq=False)
class BlockRecord:
    """One block of every run, with ground truth at the block's last sample.

    Attributes
    ----------
    start_sample : int
        Absolute index of the block's first sample.
    u_test : ndarray, shape (runs, N, 4)
        Test signal [A].
    x : ndarray, shape (runs, N, 4)
        Measured displacement [m].
    i : ndarray, shape (runs, N, 4)
        Control current [A], as measured (with the mains pickup of :mod:`amb_env.sim.tones`).
    state_index : ndarray of int64, shape (runs,)
        Index into :data:`~amb_env.channels.FAULT_STATES`.
    severity : ndarray, shape (runs,)
        Severity [-] (scenario value; 0 for reference).
    time_since_onset_s : ndarray, shape (runs,)
        Time since the active event's onset [s]; NaN before the first onset.
    speed_rpm : ndarray, shape (runs,)
        Shaft speed [rpm] (snapped to the variant grid).
    """

    start_sample: int
    u_test: np.ndarray
    x: np.ndarray
    i: np.ndarray
    state_index: np.ndarray
    severity: np.ndarray
    time_since_onset_s: np.ndarray
    speed_rpm: np.ndarray


def _first_sample(event: FaultEvent, level: float, fs: float) -> int:
    """First sample ``k`` whose time ``k / fs`` has ``event.severity_at >= level``.

    ``level = 0`` means the onset itself. Uses the same float expression as the labels.
    """
    frac = 0.0 if event.severity == 0 else level / event.severity
    k = max(0, int(np.ceil((event.onset_s + event.ramp_s * frac) * fs)) - 2)

    def active(j: int) -> bool:
        t = j / fs
        return t >= event.onset_s and (level == 0 or float(event.severity_at(t)) >= level)

    while not active(k):
        k += 1
    return k


def plant_schedule(scenario: Scenario, fs: float) -> list[tuple[int, VariantKey]]:
    """Plant switches of a scenario: ``(sample, (state, plant severity))``, sorted.

    The first entry is at sample 0. Abrupt events switch once at their onset; ramped
    events step through :func:`~amb_env.model.variants.plant_levels` (reference model until
    the ramp passes half the first level). Entries at the same sample keep the last.
    """
    sched: dict[int, VariantKey] = {0: REFERENCE}
    for e in scenario.events:
        onset = _first_sample(e, 0.0, fs)
        if e.state == "reference" or e.ramp_s == 0:
            sched[onset] = REFERENCE if e.state == "reference" else (e.state, float(e.severity))
            continue
        sched[onset] = REFERENCE
        levels = plant_levels(e.severity)
        for j, lev in enumerate(levels):
            mid = 0.5 * (lev + (levels[j - 1] if j else 0.0))
            sched[_first_sample(e, mid, fs)] = (e.state, float(lev))
    return sorted(sched.items())


class RigSimulator:
    """Many runs of one rig, each with its own scenario, advanced one block at a time.

    Parameters
    ----------
    rig_or_params : str or RigParams
        ``"A"``, ``"B"`` or a parameter set (e.g. with hidden effects).
    n_runs : int
        Number of runs in the batch.
    test_signal : ExcitationSignal
        Excitation added to the current reference of every axis [A] (all runs).
    disturbances : DisturbanceConfig
        Disturbance components and strengths.
    block : int
        Samples per :meth:`step` [samples] (500 = the paper's Goertzel block).
    seeds : sequence of int, optional
        Default per-run seeds for :meth:`reset` (``0 .. n_runs - 1``).

    Notes
    -----
    Memory is O(runs x states) plus one block of inputs and outputs; the models (a few
    kB each) are shared. Everything is deterministic given the seeds.
    """

    def __init__(self, rig_or_params: str | RigParams, n_runs: int, test_signal: ExcitationSignal,
                 disturbances: DisturbanceConfig = DEFAULT_DISTURBANCES, block: int = 500,
                 seeds: list[int] | None = None) -> None:
        self.params = resolve(rig_or_params)
        self.n_runs, self.block = int(n_runs), int(block)
        self.test_signal, self.disturbances = test_signal, disturbances
        self.fs = float(test_signal.fs)
        self.seeds = list(range(self.n_runs)) if seeds is None else [int(s) for s in seeds]
        if len(self.seeds) != self.n_runs:
            raise ValueError(f"RigSimulator.seeds: {len(self.seeds)} seeds for {self.n_runs} runs")
        self.reset()

    def reset(self, scenarios: list[Scenario] | None = None, seeds: list[int] | None = None) -> None:
        """Start new runs from rest (sample 0).

        Parameters
        ----------
        scenarios : list of Scenario, optional
            One per run; default: healthy at the nominal point.
        seeds : list of int, optional
            One per run (disturbance phases and noise); default ``self.seeds``.
        """
        scenarios = [Scenario()] * self.n_runs if scenarios is None else list(scenarios)
        seeds = self.seeds if seeds is None else [int(s) for s in seeds]
        if len(scenarios) != self.n_runs or len(seeds) != self.n_runs:
            raise ValueError(f"RigSimulator.reset: need {self.n_runs} scenarios and seeds, got "
                             f"{len(scenarios)} and {len(seeds)}")
        self.scenarios, self.seeds = scenarios, seeds
        self.ops = [snap_operating_point(self.params, s.speed_rpm, s.flow_m3h) for s in scenarios]
        scheds = [plant_schedule(s, self.fs) for s in scenarios]
        index = self._build_models(scheds)
        self._switch_samples = [np.array([k for k, _ in sc], np.int64) for sc in scheds]
        self._switch_models = [np.array([index[op, key] for _, key in sc], np.int64)
                               for op, sc in zip(self.ops, scheds, strict=True)]
        self._sim = BlockSimulator(self._models, self.n_runs, [m[0] for m in self._switch_models])
        # the plant schedule sets the fault-dependent disturbance levels (the same as the env's)
        self._gens = [DisturbanceGenerator(self.params, op, self.disturbances, seed, self.fs, schedule=sc)
                      for op, seed, sc in zip(self.ops, seeds, scheds, strict=True)]
        self._speed = np.array([op.speed_rpm for op in self.ops])
        self.position = 0

    def _build_models(self, scheds: list) -> dict[tuple[OperatingPoint, VariantKey], int]:
        """Build every variant the schedules need; return ``(op, key) -> model index``."""
        needed: dict[OperatingPoint, set[VariantKey]] = {}
        for op, sc in zip(self.ops, scheds, strict=True):
            needed.setdefault(op, set()).update(key for _, key in sc)
        self._models: list[DiscreteModalModel] = []
        index: dict[tuple[OperatingPoint, VariantKey], int] = {}
        for op, keys in needed.items():
            keys_sorted = sorted(keys)
            for key, model in zip(keys_sorted, build_variants(self.params, op, keys_sorted), strict=True):
                index[op, key] = len(self._models)
                self._models.append(model)
        return index

    def _inputs(self, n: int) -> np.ndarray:
        u = np.empty((self.n_runs, n, len(INPUTS)))
        u[:, :, :4] = self.test_signal.generate(n, self.position)
        u[:, :, 4:] = generate_batch(self._gens, n, self.position)
        for r, (sc, op) in enumerate(zip(self.scenarios, self.ops, strict=True)):  # impeller shift on its fit
            sev = loose_nut_severity(sc, self.position, n, self.fs) if self.disturbances.unbalance else None
            if sev is not None:
                add_loose_fit_unbalance(u[r, :, 4:6], self.params, op.speed_rpm, loose_fit_phase(self.seeds[r]),
                                        sev, self.position, self.fs)
        return u

    def step(self, n_samples: int | None = None) -> BlockRecord:
        """Advance every run by one block (``n_samples``, default ``block``) [samples]."""
        n, k0 = self.block if n_samples is None else int(n_samples), self.position
        for r in range(self.n_runs):
            samples = self._switch_samples[r]
            for j in np.flatnonzero((samples >= max(k0, 1)) & (samples < k0 + n)):
                self._sim.set_model(r, int(self._switch_models[r][j]), offset=int(samples[j] - k0))
        u = self._inputs(n)
        y = self._sim.step(u)
        current = y[:, :, IDX_CURR] + np.stack([g.current_pickup(n, k0) for g in self._gens])  # mains pickup
        self.position += n
        t_end = (self.position - 1) / self.fs
        sc = self.scenarios
        return BlockRecord(
            start_sample=k0, u_test=u[:, :, :4], x=y[:, :, IDX_DISP], i=current,
            state_index=np.array([int(s.state_at(t_end)) for s in sc], np.int64),
            severity=np.array([float(s.severity_at(t_end)) for s in sc]),
            time_since_onset_s=np.array([float(s.time_since_onset_at(t_end)) for s in sc]),
            speed_rpm=self._speed.copy(),
        )


def _labels(scenario: Scenario, n: int, fs: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / fs
    return scenario.state_at(t), scenario.severity_at(t)


def simulate_record(rig_or_params: str | RigParams, scenario: Scenario, duration_s: float,
                    test_signal: ExcitationSignal, seed: int = 0,
                    disturbances: DisturbanceConfig = DEFAULT_DISTURBANCES,
                    progress: bool | None = None) -> tuple[MeasurementRecord, RecordTruth]:
    """Simulate one record and its ground truth.

    Parameters
    ----------
    rig_or_params : str or RigParams
        Rig or parameter set of the (truth) plant.
    scenario : Scenario
        Operating point and fault events.
    duration_s : float
        Length [s] (rounded to whole samples).
    test_signal : ExcitationSignal
        Excitation [A].
    seed : int
        Disturbance seed.
    disturbances : DisturbanceConfig
        Disturbances.
    progress : bool, optional
        tqdm bar on stderr; default for records longer than 20 s of signal.

    Returns
    -------
    MeasurementRecord
        Record; its metadata names the rig, flow and test signal, never faults, and the
        actuator margins of :mod:`amb_env.sim.limits` (``coil_current_margin``,
        ``voltage_margin``, ``actuator_in_range``).

    Warns
    -----
    ActuatorLimitWarning
        The record leaves the coil-current or voltage range; it is still returned, marked
        ``actuator_in_range = False`` (a record that says so can still serve, e.g. to test
        how a detector reacts, and the mark travels with the file).
    RecordTruth
        Labels per sample and ``extra`` (seed, scenario, snapped operating point).
    """
    sim = RigSimulator(rig_or_params, 1, test_signal, disturbances, seeds=[seed])
    sim.reset([scenario], [seed])
    n = int(round(duration_s * sim.fs))
    if n < 1:
        raise ValueError(f"duration_s = {duration_s!r}: must give at least one sample")
    out = np.empty((3, n, 4))
    starts = range(0, n, sim.block)
    show = n > 20 * sim.fs if progress is None else progress
    for k in tqdm(starts, desc="simulating", unit="block", file=sys.stderr, disable=not show):
        rec = sim.step(min(sim.block, n - k))
        out[:, k:k + rec.x.shape[1]] = rec.u_test[0], rec.x[0], rec.i[0]
    op = sim.ops[0]
    limits = margin_summary(out[2], sim.params, 1.0 / sim.fs)
    meta = {"source": "amb_env simulation", "rig": sim.params.name, "flow_m3h": op.flow_m3h,
            "test_signal": type(test_signal).__name__,
            "test_amplitude_a": [float(a) for a in np.atleast_1d(test_signal.amplitude_a)],
            "coil_current_margin": limits["coil_current_margin"], "voltage_margin": limits["voltage_margin"],
            "actuator_in_range": limits["in_range"]}
    if not limits["in_range"]:
        warnings.warn(f"simulate_record: the record leaves the actuator's linear range (coil current margin "
                      f"{limits['coil_current_margin']:.3f}, voltage margin {limits['voltage_margin']:.3f}; < 0 is "
                      f"out of range): its signals are a linear extrapolation, marked in metadata "
                      f"['actuator_in_range'] = False; lower the test amplitude", ActuatorLimitWarning, stacklevel=2)
    record = MeasurementRecord(fs=sim.fs, test_signal=out[0], displacement=out[1], current=out[2],
                               speed_rpm=op.speed_rpm, metadata=meta)
    extra = {"seed": int(seed), "speed_rpm": op.speed_rpm, "flow_m3h": op.flow_m3h,
             "events": [asdict(e) for e in scenario.events],
             "disturbances": asdict(disturbances), "plant_severity_grid_step": 0.1}
    truth = RecordTruth.from_labels(*_labels(scenario, n, sim.fs), extra=extra, tol=1e-9)
    return record, truth
