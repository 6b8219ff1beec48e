"""Actuator limits: coil-current and amplifier-voltage margins of simulated blocks.

The closed loop is linear: it never clips a current. This module checks, block by
block, whether a simulated control current ``i`` (outputs ``i_*`` of
:data:`amb_env.channels.OUTPUTS`) stays where the linear model holds
(:class:`~amb_env.model.components.ActuatorLimits`):

* **coil current**: both coils of an axis's push-pull pair, ``i0 + i`` and ``i0 - i``,
  in ``[0, i_max]``. Margin ``1 - max |i| / i_lim`` with ``i_lim = min(i0, i_max - i0)``:
  1 without control current, 0 at the limit, negative beyond it;
* **amplifier voltage**: ``u = R i_coil + L di_coil/dt`` of both coils within
  ``u_max``. Margin ``1 - max |u| / u_max``. ``di/dt`` is the backward difference
  ``(i[k] - i[k-1]) / dt`` of the sampled current (the amplifier's first-order lag keeps
  it smooth at the 10 kHz rate); across blocks the last sample is carried, in the first
  block of a run the difference starts at its second sample.

A block is *in range* when both margins are ``>= 0``. The margins are the smallest over
the block's samples and the four axes. Callers (the environment's ``info``, a record's
metadata) report them and warn with :class:`ActuatorLimitWarning` when a run leaves the
range: the signals are then a linear extrapolation, not what the rig would do.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from amb_env.model.rigs import RigParams

__all__ = ["ActuatorLimitWarning", "AxisLimits", "axis_limits", "block_margins", "margin_summary"]

#: Rows of :func:`axis_limits`: bias current [A], control-current range [A], R [Ohm], L [H], u_max [V].
AxisLimits = np.ndarray
BIAS, RANGE, RES, IND, UMAX = range(5)


class ActuatorLimitWarning(UserWarning):
    """A simulated block leaves the coil-current or amplifier-voltage range (the linear model's)."""


def axis_limits(params: RigParams) -> AxisLimits:
    """Per-axis limits of a rig, shape (5, 4): rows bias, range, R, L, u_max (axes x1, y1, x2, y2)."""
    act = params.actuator
    out = np.empty((5, 4))
    for a, brg in enumerate((params.bearing1, params.bearing1, params.bearing2, params.bearing2)):
        out[:, a] = (brg.i0, act.control_range(brg.i0), act.resistance, act.inductance, act.u_max)
    return out


@njit(cache=True, nogil=True)
def _margins_kernel(i, lim, prev, inv_dt, cur, volt) -> None:
    """Fill ``cur[r]``, ``volt[r]`` (smallest margins of run ``r``) and ``prev[r]`` (last sample).

    Per axis it needs only ``max |i|`` and ``max |s|`` with ``s = R i + L di/dt``: the two
    coils' voltages are ``R i0 + s`` and ``R i0 - s``, so ``max |u| = R i0 + max |s|``
    (``R i0 >= 0``). ``i`` may be a strided view (read in place).
    """
    n_runs, n, n_ax = i.shape
    for r in range(n_runs):
        worst_i, worst_u = 0.0, 0.0
        for a in range(n_ax):
            res, ind = lim[r, 2, a], lim[r, 3, a] * inv_dt
            last = i[r, 0, a] if np.isnan(prev[r, a]) else prev[r, a]  # no previous sample: di = 0
            mi, ms = 0.0, 0.0
            for k in range(n):
                v = i[r, k, a]
                mi = max(mi, abs(v))
                ms = max(ms, abs(res * v + ind * (v - last)))
                last = v
            prev[r, a] = last
            worst_i = max(worst_i, mi / lim[r, 1, a])
            worst_u = max(worst_u, (res * lim[r, 0, a] + ms) / lim[r, 4, a])
        cur[r] = 1.0 - worst_i
        volt[r] = 1.0 - worst_u


def block_margins(i: np.ndarray, limits: np.ndarray, prev: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Coil-current and voltage margins of one block of every run.

    Parameters
    ----------
    i : ndarray, shape (runs, N, 4)
        Control currents [A] (float64; a strided view, e.g. the current columns of the
        simulator's output, is read in place).
    limits : ndarray, shape (runs, 5, 4) or (5, 4)
        :func:`axis_limits` of each run's plant (or one for all).
    prev : ndarray, shape (runs, 4)
        Last current sample of each run's previous block [A], NaN for none; updated in
        place to this block's last sample.
    dt : float
        Sample interval [s].

    Returns
    -------
    current_margin, voltage_margin : ndarray, shape (runs,)
        Smallest margins over the block (module docstring); ``>= 0`` is in range.
    """
    i = np.asarray(i, dtype=np.float64)
    if i.ndim != 3 or i.shape[2] != 4 or i.shape[1] < 1:
        raise ValueError(f"block_margins: i has shape {i.shape}; need (runs, N >= 1, 4) currents [A]")
    if prev.shape != (i.shape[0], 4):
        raise ValueError(f"block_margins: prev has shape {prev.shape}; need {(i.shape[0], 4)}")
    lim = np.asarray(limits, dtype=np.float64)
    if lim.ndim == 2:
        lim = np.ascontiguousarray(np.broadcast_to(lim, (i.shape[0], 5, 4)))
    cur, volt = np.empty(i.shape[0]), np.empty(i.shape[0])
    _margins_kernel(i, lim, prev, 1.0 / float(dt), cur, volt)
    return cur, volt


def margin_summary(current: np.ndarray, params: RigParams, dt: float) -> dict[str, float | bool]:
    """The margins of a whole record's current (N, 4) [A], for its metadata (JSON types)."""
    prev = np.full((1, 4), np.nan)
    cur, volt = block_margins(np.asarray(current)[None], axis_limits(params), prev, dt)
    return {"coil_current_margin": float(cur[0]), "voltage_margin": float(volt[0]),
            "in_range": bool(cur[0] >= 0 and volt[0] >= 0)}
