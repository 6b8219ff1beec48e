"""The environment's feature extractor, fitted on simulated rig experiments.

The detectors (:mod:`detectors`) are generic and learn from records; this module makes
those records with the plant model, as a rig would take them:

* :func:`simulate_identification`: per state, a few seconds of independent broadband
  noise on all four axes (:class:`detectors.identification.BroadbandNoise`) under the
  rig's default disturbances (:mod:`amb_env.sim.disturbances`: unbalance, hydraulic
  force, sensor noise, runout);
* :func:`simulate_monitoring`: per state and seed, block-periodic multisine monitoring
  records (the environment's test signal), each seed with its own disturbance
  realization (unbalance phase, noise);
* :func:`build_default_extractor`: :meth:`detectors.pipeline.FeatureExtractor.fit` on
  both, cached on disk (:func:`amb_env._io.cache_dir`);
* :func:`known_modes`: the lightly damped closed-loop modes of the known model per state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from amb_env._io import cache_dir, cache_key
from amb_env.constants import BLOCK, FS_HZ
from amb_env.model.analysis import modes
from amb_env.model.build import full_loop
from amb_env.model.rigs import RigParams
from amb_env.model.rigs import rig as get_rig
from amb_env.sim.rig_simulator import DEFAULT_DISTURBANCES, RigSimulator
from amb_env.sim.scenario import FaultEvent, Scenario
from amb_env.sim.signals import make_test_signal
from amb_env.sim.tones import mains_hz
from detectors.identification import BroadbandNoise
from detectors.pipeline import STATES, FeatureExtractor, PipelineConfig, relevant_modes

FloatArray = NDArray[np.float64]


def _scenario(state: str, severity: float, speed_rpm: float):
    if state == "reference":
        return Scenario(speed_rpm=speed_rpm)
    return Scenario(events=(FaultEvent(state, severity, 0.0),), speed_rpm=speed_rpm)


def simulate_runs(params, test_signal, scenarios: list, seeds: list[int], n: int,
         disturbances=None) -> tuple[FloatArray, FloatArray]:
    dist = DEFAULT_DISTURBANCES if disturbances is None else disturbances
    sim = RigSimulator(params, len(scenarios), test_signal, dist, seeds=seeds)
    sim.reset(scenarios, seeds)
    us, xs = [], []
    for _ in range(0, n, BLOCK):
        rec = sim.step()
        us.append(rec.u_test)
        xs.append(rec.x)
    return np.concatenate(us, axis=1)[:, :n], np.concatenate(xs, axis=1)[:, :n]


def simulate_identification(
    params, states: Sequence[str] = STATES, duration_s: float = 3.0, seed: int = 100,
    rms_a: float = 0.25, speed_rpm: float | None = None, disturbances=None,
) -> dict[str, tuple[FloatArray, FloatArray]]:
    """Identification experiment per state (broadband noise on all axes).

    Parameters
    ----------
    params : RigParams
    states : sequence of str
    duration_s : float
        Record length per state [s].
    seed : int
        Disturbance seed of the first state (``seed + i`` for state ``i``); the noise
        phases use ``seed`` too.
    rms_a : float
        Excitation RMS per axis [A].
    speed_rpm : float, optional
        Default: the rig's nominal speed.
    disturbances : DisturbanceConfig, optional

    Returns
    -------
    dict state → (u (N, 4) [A], x (N, 4) [m])
    """
    speed = params.nominal.speed_rpm if speed_rpm is None else speed_rpm
    n = int(round(duration_s * 1e4))
    ts = BroadbandNoise(n=max(65_536, n), rms_a=rms_a, seed=seed)
    sc = [_scenario(s, 1.0, speed) for s in states]
    u, x = simulate_runs(params, ts, sc, [seed + i for i in range(len(states))], n, disturbances)
    return {s: (u[i], x[i]) for i, s in enumerate(states)}


def simulate_monitoring(
    params, states: Sequence[str] = STATES, severity: float = 1.0, n_blocks: int = 60,
    seeds: Sequence[int] = (0,), speed_rpm: float | None = None, amplitude_a: float = 0.25,
    disturbances=None,
) -> dict[str, list[tuple[FloatArray, FloatArray]]]:
    """Multisine monitoring records per state and seed (the environment's test signal).

    Returns
    -------
    dict state → list over seeds of (u (n_blocks·500, 4) [A], x (same) [m])
    """
    speed = params.nominal.speed_rpm if speed_rpm is None else speed_rpm
    ts = make_test_signal("multisine", amplitude_a=amplitude_a, seed=0)
    sc = [_scenario(s, severity, speed) for s in states for _ in seeds]
    sd = [1000 * int(k) + i for i, _ in enumerate(states) for k in seeds]
    u, x = simulate_runs(params, ts, sc, sd, n_blocks * BLOCK, disturbances)
    out: dict[str, list] = {s: [] for s in states}
    for j, s in enumerate(s for s in states for _ in seeds):
        out[s].append((u[j], x[j]))
    return out


def simulate_states(rig: str | RigParams, states: Sequence[str] = STATES, severity: float = 1.0,
                    n_blocks: int = 60, seed: int = 0, speed_rpm: float | None = None
                    ) -> dict[str, tuple[FloatArray, FloatArray]]:
    """One multisine monitoring record per state (:func:`simulate_monitoring`).

    Returns
    -------
    dict state → (u (n_blocks·500, 4) [A], x (same) [m])
    """
    params = get_rig(rig) if isinstance(rig, str) else rig
    rec = simulate_monitoring(params, states, severity, n_blocks, (seed,), speed_rpm)
    return {s: r[0] for s, r in rec.items()}


def known_modes(rig: str | RigParams, states: Sequence[str] = STATES) -> dict[str, list[float]]:
    """Relevant modes [Hz] of the known model per state (:func:`relevant_modes`)."""
    return {s: relevant_modes(modes(full_loop(rig, s, 1.0), 1000.0)) for s in states}


def pipeline_config(rig: str | RigParams, **overrides) -> PipelineConfig:
    """The rig's :class:`~detectors.pipeline.PipelineConfig`: the speed orders 1x, 2x, 3x and
    the blade-pass order ``z`` (``RigParams.blade_count``), and the mains lines of the default
    disturbances (50 Hz and harmonics), removed by the detectors' least squares; the bank
    weights every test bin by its own noise (``balancing="bins"``) and keeps the bins next
    to 1x-3x (``guard_hz=0``: rig B's wear shows at 20-140 Hz, docs/paper_reproduction.md);
    ``overrides`` replace any field."""
    params = get_rig(rig) if isinstance(rig, str) else rig
    fields = dict(harmonics=(1, 2, 3, params.blade_count), lines_hz=tuple(mains_hz(DEFAULT_DISTURBANCES, FS_HZ)),
                  balancing="bins", guard_hz=0.0)
    return PipelineConfig(**{**fields, **overrides})


def build_default_extractor(rig: str | RigParams, config: PipelineConfig | None = None,
                            n_blocks: int = 20, seeds: Sequence[int] = tuple(range(24)),
                            use_cache: bool = True) -> FeatureExtractor:
    """Fit an extractor on simulated rig experiments (seeded), cached on disk.

    Identification: :func:`simulate_identification` (3 s per state,
    seed 100). Monitoring (balancing filter, frequencies, classifiers): ``n_blocks``
    blocks per state for each of ``seeds``. The cache key hashes the rig parameters, the
    config and these settings; files live in :func:`amb_env._io.cache_dir`.

    Parameters
    ----------
    rig : str or RigParams
    config : PipelineConfig, optional
        Default :func:`pipeline_config` of the rig.
    n_blocks : int
    seeds : sequence of int
    use_cache : bool
    """
    params = get_rig(rig) if isinstance(rig, str) else rig
    cfg = pipeline_config(params) if config is None else config
    path = cache_dir() / f"extractor_{cache_key('extractor', params, cfg.key(), n_blocks, tuple(seeds))}.npz"
    if use_cache and path.exists():
        try:
            return FeatureExtractor.load(path)
        except (OSError, ValueError, KeyError):
            pass
    ident = simulate_identification(params, speed_rpm=cfg.speed_rpm)
    mon = simulate_monitoring(params, n_blocks=n_blocks, seeds=tuple(seeds),
                              speed_rpm=cfg.speed_rpm)
    ex = FeatureExtractor.fit(ident, mon, cfg)
    if use_cache:
        ex.save(path)
    return ex




__all__ = ["build_default_extractor", "known_modes", "pipeline_config", "simulate_identification",
           "simulate_monitoring", "simulate_states"]
