"""The largest test-signal amplitude that keeps a rig's actuators in range.

By superposition the control current of a record is ``i(a) = a i_u + i_d``: ``i_u`` the
response to the test signal at 1 A, ``i_d`` the response to the disturbances (unbalance,
hydraulic force, noise, runout), which does not depend on ``a``. Both come from two
simulations with the same seed (at 1 A and at 0 A; ``i_u`` is their difference). Both
``max |i(a)|`` and ``max |R i_coil + L di_coil/dt|`` are convex in ``a``, so the in-range
amplitudes form an interval ``[0, a_max]`` (:mod:`amb_env.sim.limits`), found by bisection;
it holds for that disturbance realisation (the broadband hydraulic force and noise are
random: another seed moves it by a few percent).
"""

from __future__ import annotations

import warnings

import numpy as np

from amb_env.model.rigs import RigParams
from amb_env.sim.disturbances import DisturbanceConfig
from amb_env.sim.limits import ActuatorLimitWarning, axis_limits, block_margins
from amb_env.sim.rig_simulator import simulate_record
from amb_env.sim.scenario import FaultEvent, Scenario
from amb_env.sim.signals import make_test_signal

__all__ = ["linear_range"]


def _margins(i: np.ndarray, lim: np.ndarray, dt: float) -> tuple[float, float]:
    cur, volt = block_margins(i[None], lim, np.full((1, 4), np.nan), dt)
    return float(cur[0]), float(volt[0])


def _largest(i_u: np.ndarray, i_d: np.ndarray, lim: np.ndarray, dt: float, which: int) -> float:
    """Largest ``a`` [A] with margin ``which`` (0 current, 1 voltage) of ``a i_u + i_d`` >= 0."""
    if _margins(i_d, lim, dt)[which] < 0:
        return 0.0
    hi = 1.0
    while _margins(hi * i_u + i_d, lim, dt)[which] >= 0:
        hi *= 2.0
        if hi > 1e4:
            return float("inf")
    lo = 0.0
    for _ in range(50):  # to ~1e-15 of hi
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _margins(mid * i_u + i_d, lim, dt)[which] >= 0 else (lo, mid)
    return lo


def linear_range(params: RigParams, state: str = "reference", severity: float = 1.0, signal: str = "multisine",
                 duration_s: float = 2.0, settle_s: float = 1.0, seed: int = 0,
                 disturbances: DisturbanceConfig | None = None) -> dict[str, float]:
    """Largest test amplitude [A] (every axis) that keeps the coils and the amplifier in range.

    Parameters
    ----------
    params : RigParams
        The rig (its nominal operating point).
    state, severity : str, float
        Fault state, present from the start at ``severity`` [-] (``"reference"``: none).
    signal : str
        Test signal, as :func:`~amb_env.sim.signals.make_test_signal` (its amplitude is
        the one scaled).
    duration_s, settle_s : float
        Simulated length [s], and the start-up transient left out [s] (runs start at rest).
    seed : int
        Seed of the disturbances and the signal's phases.
    disturbances : DisturbanceConfig, optional
        Default: the rig's default disturbances.

    Returns
    -------
    dict
        ``amplitude_a`` (the smaller of ``current_limited_a``, ``voltage_limited_a``) and
        the disturbances' own margins at zero amplitude (``disturbance_current_margin``,
        ``disturbance_voltage_margin``).
    """
    if not 0 <= settle_s < duration_s:
        raise ValueError(f"linear_range.settle_s = {settle_s!r}: must be in [0, duration_s = {duration_s!r})")
    scenario = Scenario(() if state == "reference" else (FaultEvent(state, severity, 0.0, 0.0),),
                        params.nominal.speed_rpm, None)
    dist = DisturbanceConfig() if disturbances is None else disturbances
    currents = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ActuatorLimitWarning)  # 1 A may be out of range: that is the point
        for amp in (1.0, 0.0):
            rec, _ = simulate_record(params, scenario, duration_s, make_test_signal(signal, amp, seed), seed, dist,
                                     progress=False)
            currents.append(rec.current)
    k0 = int(round(settle_s * rec.fs))
    i_d = currents[1][k0:]
    i_u = currents[0][k0:] - i_d
    lim, dt = axis_limits(params), 1.0 / rec.fs
    a_cur, a_volt = _largest(i_u, i_d, lim, dt, 0), _largest(i_u, i_d, lim, dt, 1)
    m_cur, m_volt = _margins(i_d, lim, dt)
    return {"amplitude_a": min(a_cur, a_volt), "current_limited_a": a_cur, "voltage_limited_a": a_volt,
            "disturbance_current_margin": m_cur, "disturbance_voltage_margin": m_volt}
