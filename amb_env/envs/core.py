"""Batched episode engine shared by the single and the native vector environment.

One :class:`PumpBatch` holds ``n`` independent episodes. Every episode has its own
random generator (the environment's ``np_random``), scenario, disturbance generator and
fault schedule; the plant of all episodes is one :class:`~amb_env.sim.simulator.BlockSimulator`
over the plant variants. In the ideal world (``AMBPump-v0``, ``ideal=True``) these are a
fixed set (every fault state at every grid severity, at every grid speed of the
configuration), built once and cached on disk; in a fleet world (``AMBPump-v1``) each
episode's unit and operating point (:mod:`amb_env.envs.world`) get their variants when
the episode starts, built on demand into a bounded cache. A run's result does not
depend on the other runs in the batch, so episode ``i`` of a vector environment equals a
single environment with the same seed, bit for bit.

Episodes start in the periodic steady state of the test signal (computed per variant
from the signal's DFT), so there is no start-up transient in the first blocks. By superposition
(:mod:`amb_env.sim.periodic`) the simulator carries only the deviation from that steady
state, driven by the six disturbance inputs; the steady-state output of the current
variant, the same in every block, is added to it.

Every block's control currents are checked against the plant's actuator limits
(:mod:`amb_env.sim.limits`): the currents are always simulated (the ``raw`` feature only
decides whether they are returned), their margins go into the truth (and so ``info``),
and an episode that leaves the range warns once (:class:`~amb_env.sim.limits.ActuatorLimitWarning`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from amb_env.channels import ALL_STATES, IDX_CURR, IDX_DISP, INPUTS
from amb_env.constants import BLOCK
from amb_env.constants import FS_HZ as FS
from amb_env.envs.config import WORLD_OPTIONS, EnvConfig
from amb_env.envs.world import Fleet, VariantCache, World, fleet_variant_keys
from amb_env.model.build import build_model
from amb_env.model.modal import DiscreteModalModel
from amb_env.model.rigs import OperatingPoint, RigParams
from amb_env.model.variants import REFERENCE, build_variants
from amb_env.sim.disturbance_batch import DisturbanceBatch
from amb_env.sim.disturbances import DisturbanceConfig, DisturbanceGenerator
from amb_env.sim.fit_shift import add_loose_fit_unbalance, loose_fit_phase, loose_nut_severity
from amb_env.sim.limits import ActuatorLimitWarning, axis_limits, block_margins
from amb_env.sim.periodic import PeriodicInput, PeriodicResponse, restrict_inputs
from amb_env.sim.rig_simulator import plant_schedule
from amb_env.sim.scenario import FaultEvent, Scenario
from amb_env.sim.simulator import BlockSimulator

TEST_INPUTS = np.arange(4)  # u_test_* [A]
DIST_INPUTS = np.arange(4, len(INPUTS))  # hydraulic forces [N], sensor noise and runout [m]
NO_SWITCH = np.iinfo(np.int64).max  # next-switch sample of a run without switches ahead
#: Padded width [modes] of a fleet batch's simulator (nominal variants of both rigs have
#: 27-33 modes, units up to 38 seen): variants added later fit without widening, so a run's
#: result does not depend on which variants the batch holds (a wider one widens every
#: array, see ``add_models``; results then agree with a single env to rounding only).
FLEET_MODE_WIDTH = 40
#: Fewest variants a fleet batch keeps in memory (and at least 12 per run: an episode
#: needs at most 11, the reference and ten ramp levels).
FLEET_CACHE_VARIANTS = 256


def _pick(rng: np.random.Generator, seq: tuple):
    """``rng.choice(seq)`` (the same draw: ``rng.integers(len(seq))``) without turning the
    tuple into an array first."""
    return seq[int(rng.integers(len(seq)))]


@dataclass
class EpisodeState:
    """Book-keeping of one episode (mutable, owned by :class:`PumpBatch`; its disturbance
    stream is a row of the batch's :class:`~amb_env.sim.disturbance_batch.DisturbanceBatch`)."""

    scenario: Scenario
    op: OperatingPoint
    switch_samples: list[int]  # plant schedule: sample of each switch (0 first), sorted
    switch_models: list[int]  # variant from that sample on
    next_switch: int = 1  # index of the first switch not applied yet


class PumpBatch:
    """``n_runs`` episodes of the pump, stepped together one 500-sample block at a time."""

    def __init__(self, cfg: EnvConfig, params: RigParams, n_runs: int, test_block: np.ndarray) -> None:
        self.cfg, self.params, self.n_runs = cfg, params, int(n_runs)
        self._periodic: dict[int, dict[int, PeriodicResponse]] = {}  # variant -> test key -> steady state
        self._u_periods: dict[int, PeriodicInput] = {}  # test key -> full-input period
        self._u_test_views: dict[tuple[int, int], np.ndarray] = {}  # (runs, test key) -> view
        self.set_test_block(test_block)
        self.models: list[DiscreteModalModel] = []
        self.index: dict[tuple[float, tuple[str, float]], int] = {}
        self.fleet = Fleet(cfg, params) if cfg.fleet else None
        if self.fleet is None:
            self._build_grid()
        else:
            self.models.append(build_model(params, "reference"))
        # the currents are returned for the raw, current_factor and coil_impedance features only,
        # but always simulated: every block is checked against the actuator limits
        self.with_currents = bool({"raw", "current_factor", "coil_impedance"} & set(cfg.features))
        self.outputs = np.arange(self.models[0].Cm.shape[0])
        self.sim = BlockSimulator([restrict_inputs(m, DIST_INPUTS) for m in self.models], self.n_runs,
                                  outputs=self.outputs, n_modes=None if self.fleet is None else FLEET_MODE_WIDTH,
                                  cache_maps=self.fleet is None)
        if self.fleet is not None:
            self.variants = VariantCache(self._add_models, max(FLEET_CACHE_VARIANTS, 12 * self.n_runs),
                                         first_order=cfg.operating_model == "first_order")
            self.variants.register(World(("nominal",), 0, params.nominal), REFERENCE, 0)
        # every component's strength times noise_scale (tones included; off at 0)
        self.dist_cfg = DisturbanceConfig().scaled(cfg.noise_scale, params.sensor.noise_rms, params.sensor.runout)
        self._events = np.zeros((self.n_runs, len(EVENT_COLUMNS)))  # one row per run, columns EVENT_COLUMNS
        self._speed = np.zeros(self.n_runs)
        self._world = np.zeros((self.n_runs, 3))  # unit id, flow [m^3/h], temperature [degC] of each run
        self.episodes: list[EpisodeState | None] = [None] * self.n_runs
        self.position = np.zeros(self.n_runs, dtype=np.int64)
        self._dist = DisturbanceBatch(self.n_runs)  # row r: the disturbance stream of run r
        self._fit_shift: list[tuple[RigParams, float] | None] = [None] * self.n_runs  # plant, phase [rad]
        self._next_switch = np.full(self.n_runs, NO_SWITCH, dtype=np.int64)  # sample of each run's next switch
        self._limits = np.broadcast_to(axis_limits(params), (self.n_runs, 5, 4)).copy()  # each run's plant's
        self.controllers = [params.controller] * self.n_runs  # each run's plant's controller
        self._i_last = np.full((self.n_runs, 4), np.nan)  # last control current of each run [A]
        self._warned = np.zeros(self.n_runs, dtype=bool)  # episode has warned of leaving the range

    def _build_grid(self) -> None:
        """The ideal world's variants: every grid variant at every grid speed, nominal flow."""
        cfg, params = self.cfg, self.params
        keys = fleet_variant_keys(cfg)  # every grid level up to the largest drawable severity: ramps step through
        for speed in cfg.speeds_rpm:
            op = OperatingPoint(speed, params.nominal.flow_m3h)
            for key, m in zip(keys, build_variants(params, op, keys), strict=True):
                self.index[speed, key] = len(self.models)
                self.models.append(m)

    def _add_models(self, models: list[DiscreteModalModel], slots: list[int] | None) -> np.ndarray:
        """Put full-input variants into the simulator and :attr:`models` (append, or
        overwrite ``slots`` and forget their steady states)."""
        idx = self.sim.add_models([restrict_inputs(m, DIST_INPUTS) for m in models], slots)
        for g, m in zip(idx.tolist(), models, strict=True):
            if g < len(self.models):
                self.models[g] = m
                self._periodic.pop(g, None)
            else:
                self.models.append(m)
        return idx

    def set_test_block(self, test_block: np.ndarray) -> None:
        """Use another periodic test signal, one period (500, 4) [A], from the next block.

        Running episodes keep their physical state: their deviation takes up the change
        of the steady state.
        """
        old = getattr(self, "_test_key", None)
        self.test_block = np.array(test_block, dtype=float)
        self._test_key = hash(self.test_block.tobytes())
        if self._test_key not in self._u_periods:  # the active env switches among a few
            u = np.zeros((BLOCK, len(INPUTS)))
            u[:, TEST_INPUTS] = self.test_block
            self._u_periods[self._test_key] = PeriodicInput(u)
        if old is None or old == self._test_key:
            return
        models = self.sim.model_index
        for r in (r for r, ep in enumerate(self.episodes) if ep is not None):
            m = int(models[r])
            self.sim.shift_state([r], self._response(m, old).x0 - self._response(m).x0)

    # -- scenarios -------------------------------------------------------------------------
    def draw_scenario(self, rng: np.random.Generator, options: dict | None) -> Scenario:
        """Draw (or force, through ``options``) one episode's scenario on the model grid.

        ``options`` are checked by :meth:`EnvConfig.check_options` first; the draws are
        made whatever is forced, so that a forced key does not shift the later draws.
        """
        cfg, opt = self.cfg, self.cfg.check_options(options)
        speed = float(_pick(rng, cfg.speeds_rpm))
        faulty = rng.random() >= cfg.p_no_fault
        state = str(_pick(rng, cfg.episode_menu))
        sev = float(_pick(rng, cfg.severity_levels))
        onset = float(rng.uniform(*cfg.onset_range_s))
        ramp = float(rng.uniform(*cfg.ramp_range_s)) if rng.random() < cfg.p_incipient else 0.0
        speed = opt.get("speed_rpm", speed)
        if "fault" in opt:
            state = str(opt["fault"])
            faulty = state != "reference"
        if faulty:
            event = FaultEvent(state, opt.get("severity", sev), opt.get("onset_s", onset), opt.get("ramp_s", ramp))
            return Scenario((event,), speed, None)
        return Scenario((), speed, None)

    # -- episodes --------------------------------------------------------------------------
    def reset_runs(self, runs: np.ndarray, rngs: list[np.random.Generator], options: dict | None) -> None:
        """Start new episodes for ``runs``, each drawn from its own generator.

        Every episode starts in the periodic steady state of its first variant: zero
        deviation (module docstring).
        """
        runs = np.asarray(runs, dtype=np.int64)
        opt = self.cfg.check_options(options)  # before any draw or run change (refuses world keys in v0)
        first = np.empty(runs.size, np.int64)
        world_opt = {k: opt.pop(k) for k in WORLD_OPTIONS if k in opt}
        if self.fleet is not None and "unit" in world_opt:
            self.fleet.unit_key(world_opt["unit"])  # a unit file is read (and its rig checked) before any draw
        busy = self._busy(runs)
        for j, (r, rng) in enumerate(zip(runs, rngs, strict=True)):
            sc = self.draw_scenario(rng, opt)
            sched = plant_schedule(sc, FS)
            if self.fleet is None:
                op = OperatingPoint(sc.speed_rpm, self.params.nominal.flow_m3h)
                models = np.array([self.index[sc.speed_rpm, key] for _, key in sched], np.int64)
                plant, dist_cfg, unit_id = self.params, self.dist_cfg, 0
            else:
                world = self.fleet.draw(rng, sc.speed_rpm, world_opt)
                op, plant = world.op, self.fleet.plant(world).params
                models = np.array(self.variants.indices(world, plant, [k for _, k in sched], busy), np.int64)
                busy.update(models.tolist())
                dist_cfg, unit_id = self.fleet.disturbances(world, self.dist_cfg, self.cfg.noise_scale), world.unit_id
            seed = int(rng.integers(2**63))
            self._dist.load(r, DisturbanceGenerator(plant, op, dist_cfg, seed, FS, schedule=sched))
            self._fit_shift[r] = (plant, loose_fit_phase(seed)) if dist_cfg.unbalance else None
            self.episodes[r] = EpisodeState(sc, op, [int(k) for k, _ in sched], models.tolist())
            e = sc.events[0] if sc.events else None
            row = EventRow(0, 0.0, 0.0, 0.0) if e is None else EventRow(ALL_STATES.index(e.state), e.severity,
                                                                        e.onset_s, e.ramp_s)
            self._events[r] = row
            self._speed[r] = sc.speed_rpm
            self._world[r] = (unit_id, op.flow_m3h, op.temperature_c)
            self._limits[r] = axis_limits(plant)
            self.controllers[r] = plant.controller
            first[j] = models[0]
            self._next_switch[r] = int(sched[1][0]) if len(sched) > 1 else NO_SWITCH
        self.sim.reset(runs=runs, model_index=first)
        self.position[runs] = 0
        self._i_last[runs] = np.nan
        self._warned[runs] = False

    def _busy(self, resetting: np.ndarray) -> set[int]:
        """Variants the running episodes other than ``resetting`` are on or switch to."""
        skip = set(resetting.tolist())
        return {g for r, ep in enumerate(self.episodes) if ep is not None and r not in skip
                for g in ep.switch_models}

    def _response(self, m: int, key: int | None = None) -> PeriodicResponse:
        """Periodic steady state of variant ``m`` under the test signal ``key`` (default:
        the current one), cached."""
        key = self._test_key if key is None else key
        of_m = self._periodic.setdefault(m, {})
        if key not in of_m:
            of_m[key] = PeriodicResponse.of(self.models[m], self._u_periods[key], self.outputs,
                                            fast=self.fleet is not None)
        return of_m[key]

    def _switch_shift(self, old: int, new: int, k: int) -> np.ndarray:
        """Change of the deviation at a switch ``old -> new`` at sample ``k`` of a block:
        ``T xi_ss,old[k] - xi_ss,new[k]`` (:mod:`amb_env.sim.periodic`)."""
        xa, xb = self._response(old).state(k), self._response(new).state(k)
        return self.sim.map_state(new, old, np.concatenate([xa.real, xa.imag])) - xb

    def step(self, runs: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Advance every episode (or only ``runs``) one block; signals and truth at its end.

        Returns arrays with one row per advanced run, in the order of ``runs``.
        """
        sel = np.arange(self.n_runs) if runs is None else np.asarray(runs, dtype=np.int64)
        start = self.sim.models_of(sel)
        # switches of this block: (row, sample, variant before, variant after)
        switches: list[tuple[int, int, int, int]] = []
        for j in (self._next_switch[sel] < self.position[sel] + BLOCK).nonzero()[0].tolist():
            r = int(sel[j])
            ep, k0, cur = self.episodes[r], int(self.position[r]), int(start[j])
            if ep is None:  # runs without an episode keep NO_SWITCH: never selected here
                raise RuntimeError(f"PumpBatch.step: run {r} has a plant switch but no episode; call reset")
            i, samples = ep.next_switch, ep.switch_samples
            while i < len(samples) and samples[i] < k0 + BLOCK:
                k, new = samples[i] - k0, ep.switch_models[i]
                self.sim.set_model(r, new, offset=k, shift=self._switch_shift(cur, new, k))
                switches.append((int(j), k, cur, new))
                cur, i = new, i + 1
            ep.next_switch = i
            self._next_switch[r] = samples[i] if i < len(samples) else NO_SWITCH
        d = self._dist.generate_into(np.empty((sel.size, BLOCK, len(DIST_INPUTS))), sel)
        self._add_fit_shift(d, sel)
        y = self.sim.step(d, None if runs is None else sel)
        for j, m in enumerate(start.tolist()):
            y[j] += self._response(m).y
        for j, k, old, new in switches:  # in sample order per run: from k on, the new variant's
            y[j, k:] += self._response(new).y[k:] - self._response(old).y[k:]
        signals = dict(u_test=self._u_test(sel.size), x=y[:, :, IDX_DISP])
        if self.with_currents:  # plus the mains pickup of the current measurement
            signals["i"] = y[:, :, IDX_CURR] + self._dist.current_pickup(sel, self.position[sel], BLOCK)
        self.position[sel] += BLOCK
        truth = self._truth(sel, (self.position[sel] - 1) / FS)
        return dict(**signals, **truth, **self._margins(sel, y[:, :, IDX_CURR]))

    def _margins(self, sel: np.ndarray, current: np.ndarray) -> dict[str, np.ndarray]:
        """Actuator margins of the block (:func:`~amb_env.sim.limits.block_margins`); warns
        once per episode that leaves the range."""
        last = self._i_last[sel]
        cur, volt = block_margins(current, self._limits[sel], last, 1.0 / FS)
        self._i_last[sel] = last
        ok = (cur >= 0) & (volt >= 0)
        new = sel[~ok & ~self._warned[sel]]
        if new.size:
            self._warned[new] = True
            j = int(np.flatnonzero(~ok)[0])
            warnings.warn(f"AMBPump: run(s) {new.tolist()} left the actuator's linear range (run {int(sel[j])}: "
                          f"coil current margin {cur[j]:.3f}, voltage margin {volt[j]:.3f}; < 0 is out of range): "
                          "the signals are a linear extrapolation (info['actuator_in_range'] is False); lower "
                          "the test amplitude", ActuatorLimitWarning, stacklevel=3)
        return dict(coil_current_margin=cur, voltage_margin=volt, actuator_in_range=ok)

    def _add_fit_shift(self, d: np.ndarray, sel: np.ndarray) -> None:
        """The loose impeller's added 1x force (loose_nut episodes), into ``d`` in place."""
        for j, r in enumerate(sel.tolist()):
            ep, shift = self.episodes[r], self._fit_shift[r]
            sev = None if ep is None or shift is None else \
                loose_nut_severity(ep.scenario, int(self.position[r]), BLOCK, FS)
            if sev is not None and shift is not None:
                plant, phase = shift
                add_loose_fit_unbalance(d[j, :, :2], plant, ep.op.speed_rpm, phase, sev, int(self.position[r]), FS)

    def _u_test(self, n: int) -> np.ndarray:
        """The test signal of ``n`` runs' blocks (a read-only broadcast view, cached)."""
        views = self._u_test_views
        if (n, self._test_key) not in views:
            views[n, self._test_key] = np.broadcast_to(self.test_block, (n, BLOCK, len(TEST_INPUTS)))
        return views[n, self._test_key]

    def _truth(self, sel: np.ndarray, t_end: np.ndarray) -> dict[str, np.ndarray]:
        """Ground truth at ``t_end`` [s] of runs ``sel`` (single-event scenarios).

        ``onset_s`` is -1 without a fault, ``time_since_onset_s`` -1 before the onset (no
        NaN, so that infos compare equal between same-seed rollouts).
        """
        state, episode_fault = np.empty(sel.size, np.int64), np.empty(sel.size, np.int64)
        real = np.empty((5, sel.size))  # severity, fault_severity, onset_s, time_since_onset_s, speed_rpm
        _truth_kernel(self._events, self._speed, sel, t_end, state, episode_fault, real)
        world = self._world[sel]
        return dict(state=state, severity=real[0], fault_severity=real[1], onset_s=real[2],
                    time_since_onset_s=real[3], speed_rpm=real[4], episode_fault=episode_fault,
                    time_s=t_end.copy(), unit_id=world[:, 0].astype(np.int64), flow_m3h=world[:, 1],
                    temperature_c=world[:, 2])


class EventRow(NamedTuple):
    """One run's fault event as the truth kernel reads it (a row of ``PumpBatch._events``)."""

    state_index: int  # index into ALL_STATES; 0: no fault in the episode
    severity: float  # final severity (0, 1]
    onset_s: float  # onset time [s]
    ramp_s: float  # ramp duration [s]; 0: abrupt


EVENT_COLUMNS = EventRow._fields
EV_STATE, EV_SEVERITY, EV_ONSET, EV_RAMP = range(len(EVENT_COLUMNS))


@numba.njit(cache=True, nogil=True)
def _truth_kernel(events, speed, sel, t_end, state, episode_fault, real) -> None:
    """:meth:`PumpBatch._truth` run by run (about 25 numpy calls on a few-element array
    cost more than the environment's whole reward); ``events`` rows: state index (0 =
    none), severity, onset [s], ramp [s]."""
    for j in range(sel.size):
        r, t = sel[j], t_end[j]
        kind, sev, onset, ramp = events[r, EV_STATE], events[r, EV_SEVERITY], events[r, EV_ONSET], events[r, EV_RAMP]
        has = kind > 0
        after = has and t >= onset
        frac = min(max((t - onset) / ramp, 0.0), 1.0) if ramp > 0 else 1.0
        state[j] = np.int64(kind) if after else 0
        episode_fault[j] = np.int64(kind)
        real[0, j] = sev * frac if after else 0.0
        real[1, j] = sev if has else 0.0
        real[2, j] = onset if has else -1.0
        real[3, j] = t - onset if after else -1.0
        real[4, j] = speed[r]
