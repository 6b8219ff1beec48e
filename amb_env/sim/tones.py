"""Tonal disturbances: the blade-pass force at ``z n`` and the mains pickup at 50 Hz and harmonics.

=================  ==================================================================  ================
line               model                                                               default
=================  ==================================================================  ================
blade pass         force at the impeller rotating forward at ``z Omega`` (``x cos, y   2 N at the
                   sin``), ``z`` = ``RigParams.blade_count``; amplitude                nominal point
                   ``F_bp = F_n hydraulic_factor`` (:func:`~amb_env.model.hydraulics.
                   hydraulic_factor`: ``(n / n_n)^2``, rising away from the
                   best-efficiency flow, times the liquid fill; the impeller-volute
                   interaction of Gülich, *Centrifugal Pumps*, 3rd ed. 2014, sec. 10.7,
                   whose pressure pulsations scale with ``rho u_2^2`` and grow at part
                   load and over-load); phase per run
mains pickup       sum over harmonics ``h = 1..6`` of ``a_h cos(2 pi h f_m t +          0.1 um and 5 mA
                   phi_{h,c})`` on each displacement sensor (a closed-loop input: the   at 50 Hz
                   controller sees it) and on each coil-current measurement (additive
                   to the recorded current, outside the loop); phases per run and
                   channel
=================  ==================================================================  ================

Both amplitudes are estimates (:mod:`amb_env.sim.disturbance_config`). The mains lines are
periodic in ``P`` samples (the least ``P`` with ``P f_m / fs`` whole: 200 at 50 Hz and
10 kHz), so they are a per-run table indexed by ``k mod P``: a function of the absolute
sample index alone, exact, and one addition per sample.
"""

from __future__ import annotations

import numpy as np

from amb_env.model.hydraulics import hydraulic_factor
from amb_env.model.rigs import OperatingPoint, RigParams
from amb_env.sim.disturbance_config import DisturbanceConfig

__all__ = ["MAX_MAINS_PERIOD", "blade_pass_amplitude", "blade_pass_hz", "mains_hz", "mains_period", "mains_table"]

#: Longest mains table [samples] (one second at 10 kHz).
MAX_MAINS_PERIOD = 10_000


def blade_pass_hz(params: RigParams, speed_rpm: float) -> float:
    """Blade-pass frequency ``z n`` [Hz]."""
    return params.blade_count * speed_rpm / 60.0


def mains_hz(config: DisturbanceConfig, fs: float | None = None) -> list[float]:
    """Frequencies of the mains harmonics of ``config`` [Hz] (below ``fs / 2`` if given)."""
    f = [config.mains_hz * (h + 1) for h in range(max(len(config.mains_sensor_m), len(config.mains_current_a)))]
    return [x for x in f if fs is None or x < fs / 2]


def blade_pass_amplitude(params: RigParams, op: OperatingPoint, nominal_n: float) -> float:
    """Amplitude of the blade-pass force at ``op`` [N]: ``nominal_n hydraulic_factor(params, op)``
    (``params`` with the fault applied: a dry run lowers it, wear moves it on the curve)."""
    return nominal_n * hydraulic_factor(params, op)


def mains_period(f_hz: float, fs: float) -> int:
    """Least ``P`` [samples] with ``P f_hz / fs`` whole (the mains table's length).

    Raises
    ------
    ValueError
        If none is at most :data:`MAX_MAINS_PERIOD` (``mains_hz`` and ``fs`` incommensurate).
    """
    for p in range(1, MAX_MAINS_PERIOD + 1):
        cycles = p * f_hz / fs
        if abs(cycles - round(cycles)) < 1e-9:
            return p
    raise ValueError(f"DisturbanceConfig.mains_hz = {f_hz!r}: no period of at most {MAX_MAINS_PERIOD} samples "
                     f"at fs = {fs!r} Hz; use a mains frequency that divides a whole number of samples")


def mains_table(config: DisturbanceConfig, fs: float, phases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One period of the mains pickup, ``(sensors (P, 4) [m], currents (P, 4) [A])``.

    ``phases`` (n_harmonics, 8) [rad]: the 4 sensor channels, then the 4 current channels.
    Off (``config.mains`` False): one zero row each.
    """
    if not config.mains:
        return np.zeros((1, 4)), np.zeros((1, 4))
    P = mains_period(config.mains_hz, fs)
    t = np.arange(P) / fs
    out = np.zeros((P, 8))
    for amps, cols in ((config.mains_sensor_m, slice(0, 4)), (config.mains_current_a, slice(4, 8))):
        for h, a in enumerate(amps):
            f = config.mains_hz * (h + 1)
            if a == 0 or f >= fs / 2:
                continue
            out[:, cols] += a * np.cos(2 * np.pi * f * t[:, None] + phases[h, cols][None, :])
    return out[:, :4], out[:, 4:]
