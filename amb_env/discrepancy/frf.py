"""Closed-loop responses test signal -> displacement/current, with per-bin uncertainty.

The test signal is the reference (an H1 estimate current -> displacement is biased in
closed loop). The record is cut into blocks of ``block`` samples (the multisine period);
per block and excited DFT bin ``k`` we have ``U_b(k)`` (4 test axes) and ``Y_b(k)``
(8 outputs). Two estimators:

``"frf"``
    The blocks carry different excitation vectors (rank 4 per bin): ``H(k)`` (8 x 4) by
    least squares over blocks, ``H = Y U^+``; sigma from the LS residual.
``"response"``
    A periodic multisine repeats the same ``U(k)`` in every period, so the 4 x 4 matrix
    cannot be separated per bin. Then the observation is the period-averaged response
    ``Ybar(k)`` (8 channels), compared with the model's ``H(k) Ubar(k)``; sigma from the
    spread over periods. This is an unbiased test of ``H`` in the excited directions.
    With the monitoring multisine (the same lines on all four axes) that is one
    direction ``Ubar(k)`` per line; with the zippered identification multisine
    (:class:`amb_env.sim.signals.Multisine` ``zipper=True``) each line excites one axis, so
    the observations are the columns ``H(k)[:, a(k)]`` themselves: every one of the 32
    responses is measured, each on a quarter of the lines.

Synchronous disturbances (unbalance, 1x/2x runout) are periodic at the shaft speed, not
at the block length: in each block they leak into every bin with a phase that rotates
from block to block. They average out of the block mean but inflate the spread, so the
sigma from the spread over blocks would be too large (a correct model scored a gap of
~0.5 instead of 1). :func:`remove_synchronous` therefore fits and subtracts the shaft
harmonics from the outputs before the block spectra; excited bins that coincide with a
harmonic (commensurate speeds) are dropped, since there the disturbance cannot be told
apart from the response.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amb_env.channels import AXES, OUTPUTS
from amb_env.records import MeasurementRecord


class ExcitationError(ValueError):
    """The record's test signal cannot identify the requested responses."""


@dataclass(frozen=True)
class Observation:
    """Measured complex observations per bin and channel with standard deviations.

    Attributes
    ----------
    f_hz : ndarray, shape (K,)
        Excited bin frequencies [Hz].
    value, sigma : ndarray, shape (K, C)
        Observations (complex; [m/A] or [A/A] for ``"frf"``, DFT units for
        ``"response"``) and their standard deviation (total complex, same units).
    u : ndarray, shape (K, 4)
        Period-averaged test-signal spectrum (``"response"`` mode) [A, DFT units].
    channels : tuple of str
        Channel names: ``"x_x1"`` (response) or ``"x_x1<-u_x2"`` (frf).
    mode : str
        ``"frf"`` or ``"response"``.
    n_blocks : int
        Blocks used.
    """

    f_hz: np.ndarray
    value: np.ndarray
    sigma: np.ndarray
    u: np.ndarray
    channels: tuple[str, ...]
    mode: str
    n_blocks: int

    def predict(self, h_test: np.ndarray) -> np.ndarray:
        """Observations a model with ``h_test`` (K, 8, 4) would give, shape (K, C)."""
        if self.mode == "frf":
            return h_test.reshape(h_test.shape[0], -1)
        return np.einsum("koa,ka->ko", h_test, self.u)


N_HARMONICS = 4  # shaft harmonics removed by :func:`remove_synchronous`


def shaft_harmonics(rec: MeasurementRecord, n_harmonics: int = N_HARMONICS) -> np.ndarray:
    """Frequencies [Hz] of the shaft harmonics 1x..``n_harmonics``x below Nyquist.

    Empty for a standing shaft or a speed that varies by more than 0.1 % over the record.
    """
    speed = np.atleast_1d(np.asarray(rec.speed_rpm, dtype=float))
    f1 = float(np.mean(speed)) / 60.0
    if f1 <= 0 or np.ptp(speed) > 1e-3 * f1 * 60.0:
        return np.zeros(0)
    f = f1 * np.arange(1, n_harmonics + 1)
    return f[f < 0.5 * rec.fs]


def tonal_lines(blade_count: int, speed_rpm: float, fs: float, mains_hz: float = 50.0,
                n_mains: int | None = None) -> tuple[float, ...]:
    """The tonal lines of a pump record besides the shaft harmonics [Hz], below ``fs / 2``.

    Blade pass ``z n`` and its second harmonic, and the mains harmonics ``mains_hz k``
    (``k`` up to ``n_mains``, by default as many as the default
    :class:`~amb_env.sim.disturbance_config.DisturbanceConfig` models). The mains frequency is the
    site's (50 Hz by default); the record does not hold it.
    """
    from amb_env.sim.disturbance_config import DisturbanceConfig

    if n_mains is None:
        cfg = DisturbanceConfig()
        n_mains = max(len(cfg.mains_sensor_m), len(cfg.mains_current_a))
    bp = blade_count * speed_rpm / 60.0
    f = [bp, 2 * bp] if bp > 0 else []
    f += [mains_hz * (k + 1) for k in range(n_mains)]
    return tuple(float(x) for x in f if x < 0.5 * fs)


def remove_synchronous(y: np.ndarray, fs: float, f_h: np.ndarray) -> np.ndarray:
    """``y`` (N, C) minus its least-squares fit of sines/cosines at ``f_h`` [Hz] and a mean.

    Parameters
    ----------
    y : ndarray, shape (N, C)
        Output samples.
    fs : float
        Sampling rate [Hz].
    f_h : ndarray
        Frequencies of the periodic disturbance [Hz].

    Returns
    -------
    ndarray, shape (N, C)
        Residual; over a record of many periods the fit is nearly orthogonal to the
        multisine tones (on the block grid), so the test response is not touched.
    """
    if f_h.size == 0:
        return y
    t = np.arange(y.shape[0]) / fs
    ph = 2 * np.pi * np.outer(t, f_h)
    X = np.concatenate([np.ones((t.size, 1)), np.cos(ph), np.sin(ph)], axis=1)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    return y - X @ coef


def _block_spectra(rec: MeasurementRecord, block: int, skip: int,
                   f_h: np.ndarray) -> tuple[np.ndarray, ...]:
    n_b = rec.n_samples // block - skip
    if n_b < 4:
        raise ExcitationError(f"record has {rec.n_samples} samples: need at least "
                              f"{(skip + 4) * block} ({skip + 4} blocks of {block})")
    sl = slice(skip * block, (skip + n_b) * block)
    u = rec.test_signal[sl].reshape(n_b, block, 4)
    y = np.concatenate([rec.displacement[sl], rec.current[sl]], axis=1)
    y = remove_synchronous(y, rec.fs, f_h).reshape(n_b, block, 8)
    return np.fft.rfft(u, axis=1), np.fft.rfft(y, axis=1)


def _excited_bins(U: np.ndarray, rel: float = 1e-3) -> np.ndarray:
    power = np.mean(np.abs(U) ** 2, axis=0)  # (n_bins, 4)
    per_axis_max = power.max(axis=0)
    dead = [AXES[a] for a in range(4) if per_axis_max[a] <= 1e-20]
    if dead:
        raise ExcitationError(
            "too little excitation: the test signal is zero on axis "
            + ", ".join(dead) + "; the responses "
            + ", ".join(f"u_test_{a} -> {o}" for a in dead for o in OUTPUTS[:1] + OUTPUTS[4:5])
            + ", ... (all 8 outputs) cannot be estimated")
    on = power >= rel * per_axis_max  # (n_bins, 4); a zippered multisine: one axis per bin
    on[0] = False
    bins = np.flatnonzero(on.any(axis=1))
    if bins.size < 3:
        raise ExcitationError("too little excitation: fewer than 3 DFT bins are excited; "
                              "no response can be estimated")
    return bins


def _response_mode(f: np.ndarray, U: np.ndarray, Y: np.ndarray) -> Observation:
    n_b = Y.shape[0]
    ybar, ubar = Y.mean(axis=0), U.mean(axis=0)
    var = np.sum(np.abs(Y - ybar) ** 2, axis=0) / (n_b - 1)
    sigma = np.sqrt(var / n_b)
    return Observation(f, ybar, _floor(sigma), ubar, OUTPUTS, "response", n_b)


def _frf_mode(f: np.ndarray, U: np.ndarray, Y: np.ndarray) -> Observation:
    n_b, K = Y.shape[0], Y.shape[1]
    H = np.empty((K, 8, 4), complex)
    sig = np.empty((K, 8, 4))
    for k in range(K):
        Uk, Yk = U[:, k, :], Y[:, k, :]  # (B, 4), (B, 8)
        G, *_ = np.linalg.lstsq(Uk, Yk, rcond=None)  # (4, 8): Y = U G
        res = Yk - Uk @ G
        s2 = np.sum(np.abs(res) ** 2, axis=0) / max(n_b - 4, 1)  # (8,)
        cov = np.real(np.diag(np.linalg.inv(Uk.conj().T @ Uk)))  # (4,)
        H[k], sig[k] = G.T, np.sqrt(np.outer(s2, cov))
    names = tuple(f"{o}<-u_{a}" for o in OUTPUTS for a in AXES)
    return Observation(f, H.reshape(K, 32), _floor(sig.reshape(K, 32)), U.mean(axis=0),
                       names, "frf", n_b)


def _floor(sigma: np.ndarray) -> np.ndarray:
    """Guard against zero spread (noise-free records): floor at 1e-9 of the column max."""
    return np.maximum(sigma, 1e-9 * np.max(sigma, axis=0, keepdims=True) + 1e-300)


def estimate(rec: MeasurementRecord, block: int = 500, skip: int | None = None,
             mode: str = "auto", lines_hz: tuple[float, ...] = ()) -> Observation:
    """Closed-loop responses of a record on its excited bins, with uncertainty.

    Parameters
    ----------
    rec : MeasurementRecord
        Record with test signal [A], displacement [m], current [A].
    block : int
        Block length [samples] (the multisine period; 500 by default).
    skip : int, optional
        Leading blocks dropped (transient of the slow integrator modes) [-]; by default
        ``max(2, n_blocks // 10)``.
    mode : {"auto", "frf", "response"}
        ``"auto"``: ``"frf"`` when the excitation varies between blocks with rank 4 on
        every excited bin, else ``"response"``.
    lines_hz : tuple of float
        Further tonal lines [Hz] (blade pass, mains pickup: :func:`tonal_lines`); an excited
        bin on one is dropped like one on a shaft harmonic (a tone periodic in the block is
        coherent with the test signal there, so it biases the response instead of adding
        spread).

    Returns
    -------
    Observation
        Shaft harmonics (``rec.speed_rpm``) are removed from the outputs first
        (:func:`remove_synchronous`); excited bins on a harmonic are left out.

    Raises
    ------
    ExcitationError
        Too short a record, or a test axis without excitation (names the responses).
    """
    if skip is None:
        skip = max(2, rec.n_samples // block // 10)
    f_h = shaft_harmonics(rec)
    U, Y = _block_spectra(rec, block, skip, f_h)
    bins = _excited_bins(U)
    f = bins * rec.fs / block
    tol = 2.0 * rec.fs / rec.n_samples  # two resolutions of the whole record
    lines = np.concatenate([f_h, np.asarray(lines_hz, dtype=float)])
    clash = np.array([np.any(np.abs(fk - lines) < tol) for fk in f], dtype=bool)
    if clash.any() and (~clash).sum() >= 3:  # harmonic on an excited bin: drop the bin
        bins, f = bins[~clash], f[~clash]
    U, Y = U[:, bins, :], Y[:, bins, :]
    if mode == "auto":
        spread = np.linalg.norm(U - U.mean(axis=0), axis=(0, 2)) / np.linalg.norm(U, axis=(0, 2))
        rank_ok = U.shape[0] >= 8 and all(
            np.linalg.cond(U[:, k, :]) < 1e3 for k in range(U.shape[1]))
        mode = "frf" if (spread.min() > 1e-3 and rank_ok) else "response"
    if mode == "frf":
        return _frf_mode(f, U, Y)
    if mode == "response":
        return _response_mode(f, U, Y)
    raise ValueError(f"mode = {mode!r}; allowed: 'auto', 'frf', 'response'")
