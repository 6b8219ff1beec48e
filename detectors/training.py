"""The SynchronousBank feature path used for training, on block-aligned records.

Everything the detectors learn from comes from records a rig would take:

* identification records (for the simulated rigs:
  :func:`amb_env.envs.extractor.simulate_identification`): per state, a few seconds of
  independent broadband noise on all four axes
  (:class:`detectors.identification.BroadbandNoise`) under the rig's default
  disturbances (:mod:`amb_env.sim.disturbances`: unbalance, hydraulic force, sensor
  noise, runout);
* monitoring records (:func:`amb_env.envs.extractor.simulate_monitoring`): per state and
  seed, block-periodic multisine monitoring records (the environment's test signal),
  each seed with its own disturbance realization (unbalance phase, noise).

:func:`synchronous_features` computes the paper's two feature sets on them exactly as
the environment does (:class:`detectors.synchronous.SynchronousBank`): per block,
``log`` of the balanced residual std per model and axis, and the Goertzel transfer
factors, both on the synchronous average of the last ``n_avg`` blocks.

Generic code: works on any record, no dependency on the plant model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from detectors.defaults import FS_HZ
from detectors.synchronous import SynchronousBank

FloatArray = NDArray[np.float64]
STATES = ("reference", "dry_run", "wear", "loose_nut")


def synchronous_features(
    models: Sequence, balancing, u_period: FloatArray, freqs: Sequence[float] | FloatArray, y: FloatArray,
    n_avg: int, speed_rpm: float, skip: int = 4,
    lines: tuple[Sequence[int], Sequence[float]] = ((1, 2, 3), ()), guard_hz: float = 25.0,
) -> tuple[FloatArray, NDArray[np.complex128]]:
    """Per-block SynchronousBank features of one record (the environment's path).

    Parameters
    ----------
    models, balancing, u_period, freqs :
        As :class:`~detectors.synchronous.SynchronousBank`.
    y : ndarray, shape (n_blocks·N, 4)
        Displacement [m], block aligned with ``u_period``.
    n_avg : int
        Blocks in the synchronous average.
    speed_rpm : float
    skip : int
        Leading blocks dropped (start-up transient); the first ``n_avg - 1`` blocks after
        them (partial averages) are dropped too.
    lines : (sequence of int, sequence of float)
        Speed orders and fixed lines [Hz] the bank removes (``harmonics``, ``lines_hz``
        of :class:`~detectors.synchronous.SynchronousBank`).
    guard_hz : float
        Half width of the band around 1x-3x left out [Hz] (the bank's ``ls_guard_hz``).

    Returns
    -------
    mm : ndarray, shape (n, n_models·4)
        ``log`` of the balanced residual std [log m].
    T : ndarray, complex, shape (n, n_freq, 4)
        Goertzel transfer factors [m/A].
    """
    bank = SynchronousBank(models, balancing, u_period, freqs, n_runs=1, n_avg=n_avg, harmonics=lines[0],
                           lines_hz=lines[1], ls_guard_hz=guard_hz)
    bank.set_speed(np.array([0]), np.array([speed_rpm]))
    n = len(u_period)
    nb = len(y) // n
    yb = y[: nb * n].reshape(nb, n, -1)[skip:]
    mm, T = [], []
    for b in yb:
        s, t = bank.step(b[None])
        mm.append(np.log(np.maximum(s[0].ravel(), 1e-30)))
        T.append(t[0])
    k = n_avg - 1
    return np.array(mm)[k:], np.array(T)[k:]


def features_by_state(
    models: Sequence, balancing, u_period: FloatArray, freqs: Sequence[float] | FloatArray,
    records: Mapping[str, list[tuple[FloatArray, FloatArray]]], n_avg: int, speed_rpm: float,
    lines: tuple[Sequence[int], Sequence[float]] = ((1, 2, 3), ()), guard_hz: float = 25.0,
) -> tuple[dict[str, FloatArray], dict[str, NDArray[np.complex128]]]:
    """:func:`synchronous_features` of every record, stacked per state."""
    mm: dict[str, FloatArray] = {}
    tf: dict[str, NDArray[np.complex128]] = {}
    for s, recs in records.items():
        f = [synchronous_features(models, balancing, u_period, freqs, y, n_avg, speed_rpm, lines=lines,
                                  guard_hz=guard_hz)
             for _, y in recs]
        mm[s] = np.concatenate([a for a, _ in f])
        tf[s] = np.concatenate([b for _, b in f])
    return mm, tf


def candidate_tones(u_period: FloatArray, speed_rpm: float, fs: float = FS_HZ,
                    guard_hz: float = 25.0, exclude_hz: Sequence[float] = ()) -> FloatArray:
    """Excited tones of ``u_period`` away from the speed harmonics 1x..3x, and not on a
    line of ``exclude_hz`` (e.g. a mains harmonic on the test grid: the tone and the
    pickup cannot be told apart) [Hz]."""
    f = np.fft.rfftfreq(len(u_period), 1 / fs)
    amp = np.abs(np.fft.rfft(u_period, axis=0)).min(axis=1)
    keep = (amp > 1e-6 * amp.max()) & (f > 0)
    for h in (1, 2, 3):
        keep &= np.abs(f - h * speed_rpm / 60.0) > guard_hz
    for f0 in exclude_hz:
        keep &= np.abs(f - f0) > 1e-6
    return f[keep]


def tf_features(T: NDArray[np.complex128], scale: FloatArray | None = None) -> FloatArray:
    """``[Re, Im]`` of the transfer factors (divided by ``scale``, shape (n_freq, 4))."""
    Ts = T if scale is None else T / scale
    flat = Ts.reshape(len(Ts), -1)
    return np.hstack([flat.real, flat.imag])


__all__ = ["STATES", "candidate_tones", "features_by_state", "synchronous_features", "tf_features"]
