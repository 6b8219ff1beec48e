"""Speed harmonics (1x, 2x, 3x of the shaft speed) in block records: least-squares fit.

**Other lines.** The same fit takes further speed orders (the blade-pass order ``z``,
through ``harmonics``) and lines at fixed frequencies (the mains pickup at 50 Hz and its
harmonics, ``lines_hz``): each off-grid line is one more sinusoid pair with a phase
continuous over the window (50 and 150 Hz change sign from one 50 ms block to the next,
so they are well separated from the block-periodic part); on-grid lines (100, 200, 300 Hz
on the 20 Hz grid) are periodic in the block, so their excited bins are left out, like
an on-grid speed harmonic. Coinciding lines are fitted once.

The unbalance and runout lines at 1x, 2x, 3x of the shaft speed
are not on the block's DFT grid (e.g. 41.67 Hz at 2500 rpm, 20 Hz grid): their
rectangular-window leakage reaches every test bin, and their phase moves by
``2 pi h f_1 N / fs`` per block (30° at 1x, 2500 rpm), so a 4-block average keeps most
of it. With the speed known (:meth:`detectors.synchronous.SynchronousBank.set_speed`), the averaged spectrum
is replaced by the least-squares estimate of the periodic test response over the
window: the ``k`` blocks of the window (``k = min(count, n_avg)``) are fitted jointly by
one block-periodic component on the excited bins (the same in every block) plus the
``h f_1`` sinusoids with a phase continuous over the window (:func:`harmonic_ls`). The
estimate is ``X_avg - D R θ`` with ``θ`` the six harmonic coefficients from a 6x6
system; per block this costs one ``(6, N)`` projection per run, per speed the matrices
are computed once. A fit on one block alone (joint with the test tones) does not work
here: the multisine excites every bin 20-1000 Hz, and over 50 ms a 41.67 Hz sinusoid is
almost a combination of the 20/40/60/80 Hz tones (variance inflation ~1e13 at every
bin). Over 4 blocks the fit is well conditioned (rig A test signal: inflation of the
bin variance <= 1.006 except one bin next to a harmonic, 3.3 at 40 Hz / 2500 rpm).
Bins whose inflation exceeds ``max_inflation`` are left out, and so, by default, are
the bins within ``guard_hz`` of a harmonic, as without the fit (measured: including
them lowers the multi-model accuracy with a smooth IIR balancing filter, and raises it
with per-bin noise weights, :mod:`detectors.bin_weights`; docs/paper_reproduction.md); harmonics on the
block grid (periodic in the block, e.g. 2x at 3000 rpm = 100 Hz) cannot be told from
the test response: they are not fitted and the excited bin they fall on is left out.

:func:`harmonic_ls` is the per-window estimate; :func:`_plan` precomputes its operators
per speed for :class:`detectors.synchronous.SynchronousBank`; :func:`remove_speed_harmonics`
removes the harmonics from a long record (the monitoring records of the balancing filter).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detectors.defaults import FS_HZ
from detectors.goertzel import GoertzelBank

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: harmonics of the shaft speed removed by least squares
HARMONICS: tuple[int, ...] = (1, 2, 3)


def harmonic_frequencies(speed_rpm: float, n: int, fs: float, harmonics: Sequence[int] = HARMONICS,
                         lines_hz: Sequence[float] = ()) -> tuple[FloatArray, FloatArray]:
    """Speed harmonics and fixed lines that can be fitted, and those on the block's DFT grid.

    Parameters
    ----------
    speed_rpm : float
        Shaft speed [rpm].
    n : int
        Block length [samples].
    fs : float
        Sample rate [Hz].
    harmonics : sequence of int
        Harmonic orders (e.g. 1, 2, 3 and the blade-pass order ``z``).
    lines_hz : sequence of float
        Lines at fixed frequencies [Hz], independent of the speed (e.g. the mains
        pickup at 50 Hz and its harmonics).

    Returns
    -------
    fitted : ndarray
        Frequencies strictly between 0 and ``fs/2`` and off the grid ``fs/n`` [Hz],
        sorted; a line that coincides with another (within 1e-6 Hz, e.g. 1x at 3000 rpm
        and the 50 Hz mains) is fitted once.
    on_grid : ndarray
        Those on the grid (periodic in the block: not separable from the test
        response; the bank leaves their excited bins out) [Hz].
    """
    f = np.array([h * speed_rpm / 60.0 for h in harmonics] + [float(x) for x in lines_hz], float)
    f = np.sort(f[(f > 0) & (f < fs / 2)])
    if f.size:
        f = f[np.r_[True, np.diff(f) > 1e-6]]
    frac = f * n / fs
    grid = np.abs(frac - np.round(frac)) < 1e-6
    return f[~grid], f[grid]


def _rotations(freqs: FloatArray, n: int, fs: float, k: int) -> FloatArray:
    """``R_l``, shape (k, 2H, 2H): block ``l`` back from the newest of a window.

    The harmonic part of block ``l`` is ``S R_l θ`` with ``S`` the block-local regressor
    ``[cos(w n), sin(w n)]`` (columns ``[cos_1..cos_H, sin_1..sin_H]``) and ``θ`` the
    coefficients referred to the newest block.
    """
    H = freqs.size
    R = np.zeros((k, 2 * H, 2 * H))
    for lag in range(k):
        a = -2 * np.pi * freqs * lag * n / fs
        c, s = np.cos(a), np.sin(a)
        i = np.arange(H)
        R[lag, i, i], R[lag, i, H + i] = c, s
        R[lag, H + i, i], R[lag, H + i, H + i] = -s, c
    return R


@dataclass(frozen=True)
class _LSPlan:
    """Precomputed window least squares for one speed (see :func:`harmonic_ls`)."""

    ST: FloatArray                 # (2H, N) block-local regressor, transposed
    R: FloatArray                  # (n_avg, 2H, 2H) rotations by lag
    Ginv: FloatArray               # (n_avg, 2H, 2H) inverse reduced Gram per window fill
    Rbar: FloatArray               # (n_avg, 2H, 2H) mean rotation per window fill
    C: ComplexArray                # (2H, n_bins): q = Re(C @ X_avg) = S^T P_E ybar
    Dx: ComplexArray               # (n_bins, 2H) rfft of S at the excited bins
    Dg: ComplexArray               # (n_freq, 2H) Goertzel of S
    A: FloatArray                  # (n_avg, n_avg, 2H, 2H) Ginv_k R_l^T (0 for lag >= k)
    B: ComplexArray                # (n_avg, 2H, n_bins) -k Ginv_k Rbar_k^T C
    F: ComplexArray                # (n_avg, n_bins, 2H) Dx Rbar_k
    Fg: ComplexArray               # (n_avg, n_freq, 2H) Dg Rbar_k
    use: NDArray[np.bool_]         # (n_avg,) window fill k = i + 1 is fitted
    keep: NDArray[np.bool_]        # (n_bins,) excited bins used by the residual
    inflation: FloatArray          # (n_bins,) LS/plain variance ratio at the full window


def _plan(speed_rpm: float, n: int, fs: float, bins: np.ndarray, n_avg: int,
          goertzel: GoertzelBank, harmonics: Sequence[int], max_inflation: float,
          lines_hz: Sequence[float] = ()) -> _LSPlan | None:
    """Window least squares at ``speed_rpm`` for window fills 1..``n_avg``.

    With ``S`` the block-local regressor, ``z_l = S^T y_l``, ``P_E`` the projection on the
    excited bins and ``ybar`` the window mean, the normal equations give
    ``Gram_k θ = sum_l R_l^T z_l - k Rbar^T S^T P_E ybar`` with
    ``Gram_k = sum_l R_l^T S^T S R_l - k Rbar^T S^T P_E S Rbar``, and the periodic part's
    spectrum ``X_avg - Dx Rbar θ``. ``None``: nothing to fit, or the full window is ill
    conditioned (the bank falls back to the plain average).
    """
    fh, on_grid = harmonic_frequencies(speed_rpm, n, fs, harmonics, lines_hz)
    if fh.size == 0 or n_avg < 2:
        return None
    t = np.arange(n)
    ph = 2 * np.pi * np.outer(t, fh) / fs
    S = np.hstack([np.cos(ph), np.sin(ph)])                        # (N, 2H)
    Sf = np.fft.rfft(S, axis=0)
    nf = Sf.shape[0]
    w = np.full(nf, 2.0)
    w[0] = 1.0
    if n % 2 == 0:
        w[-1] = 1.0
    mask = np.zeros(nf)
    mask[bins] = 1.0
    PS = np.fft.irfft(Sf * mask[:, None], n=n, axis=0)              # P_E S
    StS, Q = S.T @ S, S.T @ PS
    Dx = Sf[bins]
    C = (w[bins, None] * Dx.conj()).T / n
    Dg = goertzel.spectrum(S)
    R = _rotations(fh, n, fs, n_avg)
    Eb = np.exp(-2j * np.pi * np.outer(bins, t) / n)                 # (n_bins, N) DFT rows
    CE = np.real(C @ Eb)                                             # (2H, N): q = CE @ ybar
    EC, SCE, CEC = Eb @ CE.T, S.T @ CE.T, CE @ CE.T
    m = 2 * fh.size
    Ginv = np.zeros((n_avg, m, m))
    Rbar = np.zeros((n_avg, m, m))
    infl = np.full((n_avg, bins.size), np.inf)
    for k in range(1, n_avg + 1):
        Rb = R[:k].mean(axis=0)
        G = np.einsum("lji,jk,lkm->im", R[:k], StS, R[:k]) - k * Rb.T @ Q @ Rb
        Rbar[k - 1] = Rb
        if np.linalg.cond(G) > 1e8:
            continue
        Ginv[k - 1] = np.linalg.inv(G)
        # white-noise variance of X_ls at each bin relative to the plain average (N/k):
        # X_ls = sum_l rows_l @ y_l, rows_l = E/k - A M_l, M_l = R_l^T S^T - Rb^T CE
        A = Dx @ Rb @ Ginv[k - 1]                                    # (n_bins, 2H) complex
        var_ls = np.zeros(bins.size)
        for lag in range(k):
            Rl = R[lag]
            MM = (Rl.T @ StS @ Rl - Rl.T @ SCE @ Rb - Rb.T @ SCE.T @ Rl
                  + Rb.T @ CEC @ Rb)                                 # M_l M_l^T
            MEh = Rl.T @ Dx.conj().T - Rb.T @ EC.conj().T            # M_l E^H
            quad = np.einsum("bj,jk,bk->b", A, MM, A.conj()).real
            cross = np.einsum("bj,jb->b", A, MEh).real
            var_ls += n / k**2 - 2 / k * cross + quad
        var_plain = n / k
        infl[k - 1] = var_ls / var_plain
    use = np.isfinite(infl).all(axis=1)
    use &= np.array([np.max(infl[k - 1]) < 1e3 if u else False for k, u in enumerate(use, 1)])
    fb = bins * fs / n
    keep = infl[-1] <= max_inflation
    for f0 in on_grid:
        keep &= np.abs(fb - f0) > 1e-6
    if not use[-1]:
        return None
    Ginv[~use] = 0.0  # fills without a fit: theta = 0, the plain average
    A = np.zeros((n_avg, n_avg, m, m))
    B = np.zeros((n_avg, m, bins.size), complex)
    for k in range(1, n_avg + 1):
        A[k - 1, :k] = Ginv[k - 1] @ np.swapaxes(R[:k], 1, 2)
        B[k - 1] = -k * Ginv[k - 1] @ Rbar[k - 1].T @ C
    F, Fg = Dx @ Rbar, Dg @ Rbar
    return _LSPlan(np.ascontiguousarray(S.T), R, Ginv, Rbar, C, Dx, Dg, A, B, F, Fg, use, keep,
                   infl[-1])


#: plans shared by banks with the same block, test signal bins, speed and settings
_PLAN_CACHE: dict[tuple, _LSPlan | None] = {}


def harmonic_ls(blocks: FloatArray, u_period: FloatArray, speed_rpm: float, fs: float = FS_HZ,
                harmonics: Sequence[int] = HARMONICS, lines_hz: Sequence[float] = ()
                ) -> tuple[ComplexArray, FloatArray]:
    """Reference window least squares with :func:`numpy.linalg.lstsq` (tests, checks).

    Fits the ``k`` consecutive blocks by a block-periodic part on the excited bins plus
    the off-grid speed harmonics with a phase continuous over the window.

    Parameters
    ----------
    blocks : ndarray, shape (k, N) or (k, N, n_ch)
        Consecutive blocks, oldest first [m].
    u_period : ndarray, shape (N, n_in)
        One period of the test signal [A] (defines the excited bins).
    speed_rpm : float
        Shaft speed [rpm].
    fs : float
        Sample rate [Hz].
    harmonics : sequence of int
        Harmonic orders.
    lines_hz : sequence of float
        Fixed lines [Hz] (:func:`harmonic_frequencies`).

    Returns
    -------
    X : ndarray, complex, shape (n_bins,) or (n_bins, n_ch)
        LS estimate of the periodic part's ``numpy.fft.rfft`` at the excited bins [m].
    theta : ndarray, shape (2H,) or (2H, n_ch)
        Harmonic coefficients ``[cos.., sin..]`` at the newest block's local time [m].
    """
    y = np.asarray(blocks, float)
    k, n = y.shape[:2]
    U = np.fft.rfft(np.asarray(u_period, float), axis=0)
    bins = np.flatnonzero(np.abs(U).min(axis=1) > 1e-9 * np.abs(U).max())
    f = bins * fs / n
    t = np.arange(n)
    cols = []
    for fb in f:
        cols.append(np.cos(2 * np.pi * fb * t / fs))
        if 0 < fb < fs / 2:
            cols.append(np.sin(2 * np.pi * fb * t / fs))
    E = np.tile(np.array(cols).T, (k, 1))
    fh, _ = harmonic_frequencies(speed_rpm, n, fs, harmonics, lines_hz)
    tw = np.arange(k * n) - (k - 1) * n                                  # newest block: 0..N-1
    S = np.hstack([np.cos(2 * np.pi * np.outer(tw, fh) / fs), np.sin(2 * np.pi * np.outer(tw, fh) / fs)])
    A = np.hstack([E, S])
    coef = np.linalg.lstsq(A, y.reshape(k * n, -1), rcond=None)[0]
    p = E[:n] @ coef[: E.shape[1]]
    X = np.fft.rfft(p, axis=0)[bins]
    th = coef[E.shape[1]:]
    if y.ndim == 2:
        return X[:, 0], th[:, 0]
    return X, th


def remove_speed_harmonics(y: FloatArray, n: int, speed_rpm: float, fs: float = FS_HZ,
                           harmonics: Sequence[int] = HARMONICS, lines_hz: Sequence[float] = ()) -> FloatArray:
    """Record minus its off-grid speed harmonics, fitted over the whole record.

    Least squares of the record on ``h f_1`` sinusoids (continuous phase) jointly with
    an arbitrary block-periodic part (period ``n``): the residual noise that the bank's
    LS spectra see. The pipeline designs its noise balancing filter on such records by
    default (``PipelineConfig.noise_records``, ``docs/benchmarks.md``).

    Parameters
    ----------
    y : ndarray, shape (n_blocks·n, n_ch)
        Record [m], block aligned.
    n : int
        Block length [samples].
    speed_rpm, fs, harmonics, lines_hz :
        As :func:`harmonic_frequencies`.

    Returns
    -------
    ndarray, shape of ``y``
    """
    y = np.asarray(y, float)
    nb = len(y) // n
    fh, _ = harmonic_frequencies(speed_rpm, n, fs, harmonics, lines_hz)
    if fh.size == 0 or nb < 2 or not np.isfinite(speed_rpm):
        return y.copy()
    t = np.arange(nb * n)
    S = np.hstack([np.cos(2 * np.pi * np.outer(t, fh) / fs), np.sin(2 * np.pi * np.outer(t, fh) / fs)])

    def periodic_free(a: FloatArray) -> FloatArray:
        b = a.reshape(nb, n, -1)
        return (b - b.mean(axis=0)).reshape(nb * n, -1)

    yb = y[: nb * n]
    theta = np.linalg.lstsq(periodic_free(S), periodic_free(yb), rcond=None)[0]
    out = y.copy()
    out[: nb * n] -= S @ theta
    return out
