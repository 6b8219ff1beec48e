"""LMS estimation of a transfer factor at one test frequency (the paper's comparison).

For a test tone at ``ω = 2π f / fs`` each channel ``x`` is modelled as
``x̂[k] = a cos(ωk) + b sin(ωk)`` and the weights adapt per sample,

.. math::

    e[k] = x[k] - \\hat x[k], \\qquad
    [a, b] \\leftarrow [a, b] + \\mu\\, e[k]\\, [\\cos \\omega k, \\sin \\omega k].

The regressor has unit norm (``cos² + sin² = 1``), so this is also the normalised LMS.
The complex amplitude is ``X = a − jb``, the same convention and scale as
:mod:`detectors.goertzel`, and the transfer factor is ``Y_a / U_a`` per axis.

Step size: the mean weight error decays like ``(1 − μ/2)^k``, i.e. with a time constant
of ``2/μ`` samples. The default ``μ = 0.005`` gives 400 samples, ≈ 800 samples to come
within 5 % of a step — slower than one 500-sample Goertzel block. It is still noisier
than the block estimate, because the exponential memory does not cancel the other
tones of a multi-sine test signal (they leave a ripple ∝ μ), whereas a block of whole
periods does. This reproduces paper Fig. 10.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from detectors.defaults import BLOCK, FS_HZ

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@numba.njit(cache=True)
def _lms_phasor(x: FloatArray, w: float, mu: float, k0: int) -> ComplexArray:  # pragma: no cover
    n, m = x.shape
    out = np.empty((n, m), np.complex128)
    a = np.zeros(m)
    b = np.zeros(m)
    for k in range(n):
        c = np.cos(w * (k + k0))
        s = np.sin(w * (k + k0))
        for j in range(m):
            e = x[k, j] - a[j] * c - b[j] * s
            a[j] += mu * e * c
            b[j] += mu * e * s
            out[k, j] = a[j] - 1j * b[j]
    return out


@dataclass(frozen=True)
class LmsConfig:
    """Settings of the LMS transfer-factor estimator.

    Parameters
    ----------
    f : float
        Test frequency [Hz].
    fs : float
        Sample rate [Hz].
    mu : float
        Step size [-], ``0 < μ < 2``; time constant ``2/μ`` samples.
    """

    f: float
    fs: float = FS_HZ
    mu: float = 0.005

    def __post_init__(self) -> None:
        if not 0 < self.mu < 2:
            raise ValueError(f"mu must lie in (0, 2), got {self.mu}")
        if not 0 < self.f < self.fs / 2:
            raise ValueError(f"f must lie in (0, fs/2), got {self.f}")


def lms_phasor_trace(x: FloatArray, cfg: LmsConfig, k0: int = 0) -> ComplexArray:
    """Per-sample LMS estimate of the complex amplitude of each channel.

    Parameters
    ----------
    x : ndarray, shape (N, n_ch)
        Signal, any unit.
    cfg : LmsConfig
    k0 : int
        Sample index of ``x[0]`` (phase reference).

    Returns
    -------
    ndarray, complex, shape (N, n_ch)
        Estimate after each sample, in the unit of ``x``.
    """
    x2 = np.ascontiguousarray(np.asarray(x, float).reshape(len(x), -1))
    return _lms_phasor(x2, 2 * np.pi * cfg.f / cfg.fs, float(cfg.mu), int(k0))


def lms_transfer_trace(u: FloatArray, y: FloatArray, cfg: LmsConfig) -> ComplexArray:
    """Per-sample LMS transfer factor ``Y_a / U_a`` per axis.

    Parameters
    ----------
    u : ndarray, shape (N, n_ax)
        Test signal [A].
    y : ndarray, shape (N, n_ax)
        Displacement [m].
    cfg : LmsConfig

    Returns
    -------
    ndarray, complex, shape (N, n_ax)
        [m/A]; ``nan`` while the input estimate is exactly zero.
    """
    X = lms_phasor_trace(np.concatenate([u, y], axis=1), cfg)
    n_ax = u.shape[1]
    U, Y = X[:, :n_ax], X[:, n_ax:]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(U != 0, Y / np.where(U != 0, U, 1.0), np.nan)


def goertzel_hold_trace(
    u: FloatArray, y: FloatArray, f: float, fs: float = FS_HZ, n: int = BLOCK
) -> ComplexArray:
    """Block-wise Goertzel transfer factor held per sample (for comparison with LMS).

    The estimate of block ``b`` becomes available at its last sample and is held until
    the next block ends; samples before the first block ends are ``nan``.

    Parameters
    ----------
    u, y : ndarray, shape (N, n_ax)
        Test signal [A] and displacement [m]; a trailing partial block is ignored.
    f : float
        Frequency [Hz].
    fs : float
        Sample rate [Hz].
    n : int
        Block length [samples].

    Returns
    -------
    ndarray, complex, shape (N, n_ax)
    """
    from detectors.goertzel import GoertzelBank

    nb = len(u) // n
    gb = GoertzelBank((f,), fs, n)
    T = gb.transfer_factors(u[: nb * n].reshape(nb, n, -1), y[: nb * n].reshape(nb, n, -1))
    out = np.full(u.shape, np.nan, complex)
    for b in range(nb):
        out[(b + 1) * n - 1 : (b + 2) * n - 1] = T[b, 0]
    return out


def settling_samples(trace: ComplexArray, final: complex, tol: float = 0.05) -> int:
    """Samples until a trace enters and stays within ``tol·|final|`` of ``final``.

    Parameters
    ----------
    trace : ndarray, shape (N,)
        Estimate per sample (real or complex; ``nan`` counts as outside).
    final : complex
        Target value.
    tol : float
        Relative tolerance [-].

    Returns
    -------
    int
        Index of the first sample from which all later samples are inside; ``N`` if the
        last sample is outside.

    Examples
    --------
    >>> settling_samples(np.array([0.0, 0.5, 0.99, 1.2, 1.01, 1.0]), 1.0)
    4
    """
    inside = np.abs(np.asarray(trace) - final) <= tol * abs(final)
    outside = np.flatnonzero(~inside)
    return 0 if outside.size == 0 else int(outside[-1] + 1)
