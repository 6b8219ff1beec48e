"""Batched episode engine shared by the single and the native vector environment.

One :class:`PumpBatch` holds ``n`` independent episodes. Every episode has its own
random generator (the environment's ``np_random``), scenario, disturbance generator and
fault schedule; the plant of all episodes is one :class:`~amb_env.simulator.BlockSimulator`
over a fixed set of variants (every fault state at every grid severity, at every grid
speed of the configuration), built once and cached on disk. A run's result does not
depend on the other runs in the batch, so episode ``i`` of a vector environment equals a
single environment with the same seed, bit for bit.

Episodes start in the periodic steady state of the test signal (computed in closed form
per mode), so there is no start-up transient in the first blocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amb_env.channels import FAULT_STATES, IDX_CURR, IDX_DISP, INPUTS
from amb_env.disturbances import DisturbanceConfig, DisturbanceGenerator
from amb_env.envs.config import EnvConfig
from amb_env.modal import DiscreteModalModel
from amb_env.rig_simulator import plant_schedule
from amb_env.rigs import OperatingPoint, RigParams
from amb_env.scenario import FaultEvent, Scenario
from amb_env.simulator import BlockSimulator
from amb_env.variants import REFERENCE, build_variants, grid_keys

BLOCK = 500
FS = 10_000.0
DIST_CHUNK = 8  # blocks of disturbances generated per call


@dataclass
class EpisodeState:
    """Book-keeping of one episode (mutable, owned by :class:`PumpBatch`)."""

    scenario: Scenario
    op: OperatingPoint
    disturbances: DisturbanceGenerator
    switch_samples: np.ndarray
    switch_models: np.ndarray


def steady_state(model: DiscreteModalModel, u_block: np.ndarray) -> np.ndarray:
    """Modal state at the start of a period of the periodic input ``u_block`` (N, 10)."""
    n = u_block.shape[0]
    b = u_block @ model.Bm.T  # (N, n_modes)
    lam = model.lam
    powers = np.cumprod(np.broadcast_to(lam, (n, lam.size)), axis=0)  # lam^1 .. lam^N
    # x[0] = sum_k lam^(N-1-k) b[k] / (1 - lam^N): row k needs lam^(N-1-k)
    weights = np.vstack([powers[n - 2 :: -1], np.ones((1, lam.size))])
    return np.sum(weights * b, axis=0) / (1.0 - powers[-1])


class PumpBatch:
    """``n_runs`` episodes of the pump, stepped together one 500-sample block at a time."""

    def __init__(self, cfg: EnvConfig, params: RigParams, n_runs: int, test_block: np.ndarray) -> None:
        self.cfg, self.params, self.n_runs = cfg, params, int(n_runs)
        self.set_test_block(test_block)
        states = ("reference", *cfg.fault_menu)
        # every grid level up to the largest drawable severity: ramps step through them
        self.keys = [k for k in grid_keys(states) if k == REFERENCE or k[1] <= max(cfg.severity_levels) + 1e-9]
        self.models: list[DiscreteModalModel] = []
        self.index: dict[tuple[float, tuple[str, float]], int] = {}
        for speed in cfg.speeds_rpm:
            op = OperatingPoint(speed, params.nominal.flow_m3h)
            for key, m in zip(self.keys, build_variants(params, op, self.keys), strict=True):
                self.index[speed, key] = len(self.models)
                self.models.append(m)
        # the currents feed only the raw feature: without it, simulate the displacements only
        self.with_currents = "raw" in cfg.features
        outputs = None if self.with_currents else np.arange(IDX_DISP.start, IDX_DISP.stop)
        self.sim = BlockSimulator(self.models, self.n_runs, outputs=outputs)
        scale = cfg.noise_scale
        base = DisturbanceConfig()
        self.dist_cfg = DisturbanceConfig(
            unbalance=scale > 0, hydraulic=scale > 0, sensor_noise=scale > 0, runout=scale > 0,
            hydraulic_rms_n=base.hydraulic_rms_n * scale,
            noise_rms_m=params.sensor.noise_rms * scale, runout_m=params.sensor.runout * scale,
        )
        self._steady: dict[tuple[int, int], np.ndarray] = {}
        self._events = np.zeros((self.n_runs, 4))  # state index, severity, onset [s], ramp [s]
        self._speed = np.zeros(self.n_runs)
        self.episodes: list[EpisodeState | None] = [None] * self.n_runs
        self.position = np.zeros(self.n_runs, dtype=np.int64)
        self._dist_buf = np.zeros((self.n_runs, DIST_CHUNK * BLOCK, 6))  # per-run chunk
        self._dist_end = np.full(self.n_runs, -1, dtype=np.int64)  # chunk valid below this sample
        self._last_switch = np.full(self.n_runs, -1, dtype=np.int64)  # last switch sample per run

    def set_test_block(self, test_block: np.ndarray) -> None:
        """Use another periodic test signal, one period (500, 4) [A], from the next block."""
        self.test_block = np.array(test_block, dtype=float)
        self._steady_key = hash(self.test_block.tobytes())

    # -- scenarios -------------------------------------------------------------------------
    def draw_scenario(self, rng: np.random.Generator, options: dict | None) -> Scenario:
        """Draw (or force, through ``options``) one episode's scenario on the model grid."""
        cfg, opt = self.cfg, dict(options or {})
        speed = float(rng.choice(cfg.speeds_rpm))
        faulty = rng.random() >= cfg.p_no_fault
        state = str(rng.choice(cfg.fault_menu))
        sev = float(rng.choice(cfg.severity_levels))
        onset = float(rng.uniform(*cfg.onset_range_s))
        ramp = float(rng.uniform(*cfg.ramp_range_s)) if rng.random() < cfg.p_incipient else 0.0
        speed = float(opt.pop("speed_rpm", speed))
        if "fault" in opt:
            state = str(opt.pop("fault"))
            faulty = state != "reference"
        sev = float(opt.pop("severity", sev))
        onset = float(opt.pop("onset_s", onset))
        ramp = float(opt.pop("ramp_s", ramp))
        if opt:
            raise ValueError(f"reset options: unknown keys {sorted(opt)}; allowed keys are "
                             "('fault', 'severity', 'onset_s', 'ramp_s', 'speed_rpm')")
        if speed not in cfg.speeds_rpm:
            raise ValueError(f"reset options: speed_rpm = {speed!r}: allowed values are {cfg.speeds_rpm}")
        if faulty:
            if state not in cfg.fault_menu:
                raise ValueError(f"reset options: fault = {state!r}: allowed values are "
                                 f"{('reference', *cfg.fault_menu)}")
            if not any(abs(sev - g) < 1e-9 for g in cfg.severity_levels):
                raise ValueError(f"reset options: severity = {sev!r}: allowed values are {cfg.severity_levels}")
            return Scenario((FaultEvent(state, sev, onset, ramp),), speed, None)
        return Scenario((), speed, None)

    # -- episodes --------------------------------------------------------------------------
    def reset_runs(self, runs: np.ndarray, rngs: list[np.random.Generator], options: dict | None) -> None:
        """Start new episodes for ``runs``, each drawn from its own generator."""
        for r, rng in zip(runs, rngs, strict=True):
            sc = self.draw_scenario(rng, options)
            op = OperatingPoint(sc.speed_rpm, self.params.nominal.flow_m3h)
            sched = plant_schedule(sc, FS)
            models = np.array([self.index[sc.speed_rpm, key] for _, key in sched], np.int64)
            seed = int(rng.integers(2**63))
            gen = DisturbanceGenerator(self.params, op, self.dist_cfg, seed, FS)
            self.episodes[r] = EpisodeState(sc, op, gen, np.array([k for k, _ in sched], np.int64), models)
            e = sc.events[0] if sc.events else None
            self._events[r] = (0, 0, 0, 0) if e is None else (FAULT_STATES.index(e.state), e.severity,
                                                              e.onset_s, e.ramp_s)
            self._speed[r] = sc.speed_rpm
            m0 = int(models[0])
            self.sim.reset(runs=[r], state=self._steady_state(m0)[None, :], model_index=m0)
            self.position[r] = 0
            self._dist_end[r] = -1
            self._last_switch[r] = int(sched[-1][0]) if len(sched) > 1 else -1

    def _steady_state(self, m: int) -> np.ndarray:
        key = (m, self._steady_key)
        if key not in self._steady:
            u = np.zeros((BLOCK, len(INPUTS)))
            u[:, :4] = self.test_block
            x = steady_state(self.models[m], u)
            pad = np.zeros(self.sim.n_modes, complex)
            pad[: x.size] = x
            self._steady[key] = pad
        return self._steady[key]

    def step(self, runs: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Advance every episode (or only ``runs``) one block; signals and truth at its end.

        Returns arrays with one row per advanced run, in the order of ``runs``.
        """
        sel = np.arange(self.n_runs) if runs is None else np.asarray(runs, dtype=np.int64)
        u = np.empty((sel.size, BLOCK, len(INPUTS)))
        u[:, :, :4] = self.test_block
        for r in sel[self._last_switch[sel] >= self.position[sel]]:  # runs with switches ahead
            ep = self.episodes[r]
            k0 = int(self.position[r])
            due = (ep.switch_samples >= max(k0, 1)) & (ep.switch_samples < k0 + BLOCK)
            for m in np.flatnonzero(due):
                self.sim.set_model(int(r), int(ep.switch_models[m]), offset=int(ep.switch_samples[m] - k0))
        self._disturbances(sel, u[:, :, 4:])
        y = self.sim.step(u, None if runs is None else sel)
        self.position[sel] += BLOCK
        truth = self._truth(sel, (self.position[sel] - 1) / FS)
        signals = dict(u_test=u[:, :, :4], x=y[:, :, IDX_DISP])
        if self.with_currents:
            signals["i"] = y[:, :, IDX_CURR]
        return dict(**signals, **truth)

    def _disturbances(self, sel: np.ndarray, out: np.ndarray) -> None:
        """Write the next block of disturbances of runs ``sel`` into ``out`` (runs, 500, 6).

        Each run's generator fills ``DIST_CHUNK`` blocks at once (one numba call per run
        and chunk: the call overhead, ~20 us, is larger than a block's work), served block
        by block. The values depend on the absolute sample index only, so chunking does
        not change them.
        """
        pos = self.position[sel]
        n_chunk = DIST_CHUNK * BLOCK
        for j, r in enumerate(sel):
            if pos[j] >= self._dist_end[r]:
                self.episodes[r].disturbances.generate_into(self._dist_buf[r], int(pos[j]))
                self._dist_end[r] = pos[j] + n_chunk
            off = int(pos[j] - (self._dist_end[r] - n_chunk))
            out[j] = self._dist_buf[r, off : off + BLOCK]

    def _truth(self, sel: np.ndarray, t_end: np.ndarray) -> dict[str, np.ndarray]:
        """Ground truth at ``t_end`` [s] of runs ``sel`` (single-event scenarios).

        ``onset_s`` is -1 without a fault, ``time_since_onset_s`` -1 before the onset (no
        NaN, so that infos compare equal between same-seed rollouts).
        """
        ev = self._events[sel]  # (runs, 4): state index (0 = none), severity, onset, ramp
        has = ev[:, 0] > 0
        after = has & (t_end >= ev[:, 2])
        ramped = ev[:, 3] > 0
        frac = np.where(ramped, np.clip((t_end - ev[:, 2]) / np.where(ramped, ev[:, 3], 1.0), 0.0, 1.0), 1.0)
        return dict(
            state=np.where(after, ev[:, 0], 0).astype(np.int64),
            severity=np.where(after, ev[:, 1] * frac, 0.0),
            fault_severity=np.where(has, ev[:, 1], 0.0),
            onset_s=np.where(has, ev[:, 2], -1.0),
            time_since_onset_s=np.where(after, t_end - ev[:, 2], -1.0),
            speed_rpm=self._speed[sel].copy(),
            episode_fault=ev[:, 0].astype(np.int64),
            time_s=t_end.copy(),
        )
