"""Multi-model bank and transfer factors on synchronously averaged blocks.

For a test signal periodic in the block (``N`` samples), the bank models' outputs are
periodic too, and can be computed once, in the frequency domain, per test signal
(DESIGN.md section 5). :class:`SynchronousBank` keeps, per run, the last ``n_avg``
displacement blocks; their average contains the test response coherently while
unbalance, hydraulic forces and noise, which are not synchronous with the test signal,
average down. On it, for every bank model ``i`` and axis ``a``:

* the std of the balanced residual ``W (y - yhat_i)``: ``W`` acts as a circular
  convolution over the block (exact for the periodic test response), so by Parseval
  the std is a weighted sum of ``|W(f) (Y(f) - H_i(f) U(f))|^2`` over the DFT bins.
  Only bins that the test signal excites count (the models predict the test response
  only);
* the Goertzel transfer factors ``Y_a(f) / U_a(f)`` at chosen frequencies (paper eq.
  7-8, :class:`detectors.goertzel.GoertzelBank`).

**Speed harmonics.** The unbalance and runout lines at 1x, 2x, 3x of the shaft speed
are not on the block's DFT grid (e.g. 41.67 Hz at 2500 rpm, 20 Hz grid): their
rectangular-window leakage reaches every test bin, and their phase moves by
``2 pi h f_1 N / fs`` per block (30° at 1x, 2500 rpm), so a 4-block average keeps most
of it. With the speed known (:meth:`SynchronousBank.set_speed`), the averaged spectrum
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
them lowers the multi-model accuracy, docs/paper_reproduction.md); harmonics on the
block grid (periodic in the block, e.g. 2x at 3000 rpm = 100 Hz) cannot be told from
the test response: they are not fitted and the excited bin they fall on is left out.

Fallback (the previous behaviour): speed not set (0), not finite or <= 0, ``n_avg = 1``,
``remove_harmonics=False``, or partial windows whose fit is ill conditioned (one block):
the plain average of the block spectra, and the excited bins within ``guard_hz`` of
1x, 2x, 3x are left out (not finite: no bin left out).

No state is carried between runs, and a run's features do not depend on the others in
the batch. This is the feature path of the environment and of
``scripts/reproduce_paper.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detectors.goertzel import GoertzelBank

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: harmonics of the shaft speed removed by least squares
HARMONICS: tuple[int, ...] = (1, 2, 3)


def harmonic_frequencies(speed_rpm: float, n: int, fs: float,
                         harmonics: Sequence[int] = HARMONICS) -> tuple[FloatArray, FloatArray]:
    """Speed harmonics that can be fitted, and those on the block's DFT grid.

    Parameters
    ----------
    speed_rpm : float
        Shaft speed [rpm].
    n : int
        Block length [samples].
    fs : float
        Sample rate [Hz].
    harmonics : sequence of int
        Harmonic orders.

    Returns
    -------
    fitted : ndarray
        ``h f_1`` strictly between 0 and ``fs/2`` and off the grid ``fs/n`` [Hz].
    on_grid : ndarray
        ``h f_1`` on the grid (periodic in the block: not separable from the test
        response) [Hz].
    """
    f = np.array([h * speed_rpm / 60.0 for h in harmonics], float)
    f = f[(f > 0) & (f < fs / 2)]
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
          goertzel: GoertzelBank, harmonics: Sequence[int], max_inflation: float) -> _LSPlan | None:
    """Window least squares at ``speed_rpm`` for window fills 1..``n_avg``.

    With ``S`` the block-local regressor, ``z_l = S^T y_l``, ``P_E`` the projection on the
    excited bins and ``ybar`` the window mean, the normal equations give
    ``Gram_k θ = sum_l R_l^T z_l - k Rbar^T S^T P_E ybar`` with
    ``Gram_k = sum_l R_l^T S^T S R_l - k Rbar^T S^T P_E S Rbar``, and the periodic part's
    spectrum ``X_avg - Dx Rbar θ``. ``None``: nothing to fit, or the full window is ill
    conditioned (the bank falls back to the plain average).
    """
    fh, on_grid = harmonic_frequencies(speed_rpm, n, fs, harmonics)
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


def harmonic_ls(blocks: FloatArray, u_period: FloatArray, speed_rpm: float, fs: float = 10_000.0,
                harmonics: Sequence[int] = HARMONICS) -> tuple[ComplexArray, FloatArray]:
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
    fh, _ = harmonic_frequencies(speed_rpm, n, fs, harmonics)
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


def remove_speed_harmonics(y: FloatArray, n: int, speed_rpm: float, fs: float = 10_000.0,
                           harmonics: Sequence[int] = HARMONICS) -> FloatArray:
    """Record minus its off-grid speed harmonics, fitted over the whole record.

    Least squares of the record on ``h f_1`` sinusoids (continuous phase) jointly with
    an arbitrary block-periodic part (period ``n``): the residual noise that the bank's
    LS spectra see. (The pipeline designs the noise balancing filter on the raw records:
    on these it did worse, docs/paper_reproduction.md.)

    Parameters
    ----------
    y : ndarray, shape (n_blocks·n, n_ch)
        Record [m], block aligned.
    n : int
        Block length [samples].
    speed_rpm, fs, harmonics :
        As :func:`harmonic_frequencies`.

    Returns
    -------
    ndarray, shape of ``y``
    """
    y = np.asarray(y, float)
    nb = len(y) // n
    fh, _ = harmonic_frequencies(speed_rpm, n, fs, harmonics)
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


class SynchronousBank:
    """Per-run synchronous average plus the multi-model residuals and transfer factors.

    The average is kept as running sums of the block spectra (excited bins only) and of
    the Goertzel outputs, which is the same as transforming the averaged block; with the
    speed set, the harmonic least squares of the module docstring corrects both.

    Parameters
    ----------
    models : sequence
        Bank models with ``frequency_response(f) -> (n_f, n_out, n_in)`` at sample time
        ``1 / fs`` (e.g. :class:`detectors.statespace.DiscreteStateSpace`).
    balancing : object or None
        Balancing filter with ``response(f) -> (n_f, n_axes)``; ``None``: no filter.
    u_period : ndarray, shape (N, 4)
        One period of the test signal [A].
    freqs : sequence of float
        Transfer-factor frequencies [Hz] (DFT grid of the block).
    n_runs : int
        Runs kept in parallel.
    n_avg : int
        Blocks in the synchronous average.
    fs : float
        Sample rate [Hz].
    guard_hz : float
        Half width of the excluded band around each speed harmonic 1x, 2x, 3x [Hz].
        Kept with the least squares too (default ``ls_guard_hz``): measured, the bins
        next to the harmonics hurt the multi-model classifiers even without leakage
        (docs/paper_reproduction.md).
    remove_harmonics : bool
        Fit and remove the speed harmonics (module docstring); ``False``: the plain
        average with the ``guard_hz`` band.
    harmonics : sequence of int
        Harmonic orders fitted.
    max_inflation : float
        Excited bins whose LS variance exceeds ``max_inflation`` times the plain
        average's (white noise, full window) are left out [-].
    ls_guard_hz : float or None
        Half width of the band around 1x, 2x, 3x left out with the least squares [Hz]
        (``None``: ``guard_hz``; 0: only the ``max_inflation`` criterion).
    """

    def __init__(self, models: Sequence, balancing, u_period: FloatArray, freqs: Sequence[float],
                 n_runs: int = 1, n_avg: int = 4, fs: float = 10_000.0, guard_hz: float = 25.0,
                 remove_harmonics: bool = True, harmonics: Sequence[int] = HARMONICS,
                 max_inflation: float = 1.5, ls_guard_hz: float | None = None) -> None:
        self.n, self.fs, self.guard_hz, self.n_avg = len(u_period), float(fs), float(guard_hz), int(n_avg)
        self.remove_harmonics = bool(remove_harmonics)
        self.harmonics = tuple(int(h) for h in harmonics)
        self.max_inflation = float(max_inflation)
        self.ls_guard_hz = self.guard_hz if ls_guard_hz is None else float(ls_guard_hz)
        self.f = np.fft.rfftfreq(self.n, 1 / self.fs)
        self.W = np.ones((self.f.size, 4)) if balancing is None else balancing.response(self.f)[:, :4]
        self.models = list(models)
        self._H = [m.frequency_response(self.f)[:, :4, :4] for m in self.models]
        w = np.full(self.f.size, 2.0)
        w[0], w[-1] = 0.0, 1.0
        self._parseval = w / self.n**2
        self.n_runs = int(n_runs)
        self._count = np.zeros(n_runs, dtype=np.int64)
        self._speed = np.zeros(n_runs)
        self.set_test_signal(u_period, freqs)

    def set_test_signal(self, u_period: FloatArray, freqs: Sequence[float]) -> None:
        """Precompute ``W H_i U`` on the excited bins and the Goertzel bank."""
        self.u_period = np.asarray(u_period, float)
        U = np.fft.rfft(self.u_period, axis=0)
        self.excited = np.abs(U).min(axis=1) > 1e-9 * np.abs(U).max()
        self.bins = np.flatnonzero(self.excited)
        Ub = U[self.bins]
        Wb = self.W[self.bins]
        self.W_bins = Wb
        self.WYhat = np.stack([Wb * np.einsum("foi,fi->fo", H[self.bins], Ub) for H in self._H])
        self.freqs = tuple(float(f) for f in freqs)
        self.goertzel = GoertzelBank(self.freqs, self.fs, self.n)
        self.U_sig = self.goertzel.spectrum(self.u_period)  # (n_freq, 4)
        self._sum_X = np.zeros((self.n_runs, self.bins.size, 4), complex)
        self._sum_G = np.zeros((self.n_runs, len(self.freqs), 4), complex)
        self._hist_X = np.zeros((self.n_runs, self.n_avg, self.bins.size, 4), complex)
        self._hist_G = np.zeros((self.n_runs, self.n_avg, len(self.freqs), 4), complex)
        self._plans: dict[float, _LSPlan | None] = {}
        self._plan_of: list[_LSPlan | None] = [None] * self.n_runs
        self._hist_Z = np.zeros((self.n_runs, self.n_avg, 2 * len(self.harmonics), 4))
        self._count[:] = 0
        self._weights = np.zeros((self.n_runs, self.bins.size))
        self.set_speed(np.arange(self.n_runs), self._speed.copy())

    def _get_plan(self, speed_rpm: float) -> _LSPlan | None:
        if not (self.remove_harmonics and np.isfinite(speed_rpm) and speed_rpm > 0):
            return None
        key = float(speed_rpm)
        if key not in self._plans:
            shared = (key, self.n, self.fs, self.bins.tobytes(), self.n_avg, self.freqs,
                      self.harmonics, self.max_inflation)
            if shared not in _PLAN_CACHE:
                if len(_PLAN_CACHE) >= 256:
                    _PLAN_CACHE.clear()
                _PLAN_CACHE[shared] = _plan(key, self.n, self.fs, self.bins, self.n_avg,
                                            self.goertzel, self.harmonics, self.max_inflation)
            self._plans[key] = _PLAN_CACHE[shared]
        return self._plans[key]

    def ls_plan(self, run: int) -> _LSPlan | None:
        """Harmonic least-squares plan of ``run`` (``None``: plain average, fallback)."""
        return self._plan_of[int(run)]

    def set_speed(self, runs: np.ndarray, speed_rpm: np.ndarray) -> None:
        """Shaft speed of ``runs`` [rpm]: harmonic LS plan and bin weights.

        Unknown speed (``0``, not finite or ``<= 0``): plain average (module docstring).
        Takes effect from the next block; call :meth:`reset` too when the speed changes
        within a run (the window's harmonic phases assume one speed).
        """
        fb = self.f[self.bins]
        for r, n in zip(np.atleast_1d(runs), np.atleast_1d(speed_rpm), strict=True):
            n = float(n)
            self._speed[r] = n
            plan = self._get_plan(n)
            self._plan_of[int(r)] = plan
            if plan is not None:
                keep = plan.keep.copy()
                for h in (1, 2, 3):
                    keep &= np.abs(fb - h * n / 60.0) > self.ls_guard_hz
            else:
                keep = np.ones(fb.size, bool)
                if np.isfinite(n):
                    for h in (1, 2, 3):
                        keep &= np.abs(fb - h * n / 60.0) > self.guard_hz
            self._weights[r] = np.where(keep, self._parseval[self.bins], 0.0)
        self._stack(np.atleast_1d(runs))

    def _stack(self, runs: np.ndarray) -> None:
        """Per-run operators of the plans of ``runs``, zero-padded to
        ``2 len(harmonics)`` (runs without a plan: zeros, i.e. no correction)."""
        m, K = 2 * len(self.harmonics), self.n_avg
        nb, nf = self.bins.size, len(self.freqs)
        fg = getattr(self, "_Fg", None)
        if fg is None or fg.shape != (self.n_runs, K, nf, m) or self._F.shape[2] != nb:
            self._ST = np.zeros((self.n_runs, m, self.n))
            self._A = np.zeros((self.n_runs, K, K, m, m))
            self._Bre = np.zeros((self.n_runs, K, m, nb))
            self._Bim = np.zeros((self.n_runs, K, m, nb))
            self._F = np.zeros((self.n_runs, K, nb, m), complex)
            self._Fg = np.zeros((self.n_runs, K, nf, m), complex)
        self._ls_run = np.array([p is not None for p in self._plan_of])
        runs = np.unique(runs)
        arrays = (self._ST, self._A, self._Bre, self._Bim, self._F, self._Fg)
        for p in {id(self._plan_of[int(r)]): self._plan_of[int(r)] for r in runs}.values():
            rr = runs[[self._plan_of[int(r)] is p for r in runs]]
            for arr, padded in zip(arrays, self._padded(p), strict=True):
                arr[rr] = padded
        # real forms: q = Bc @ [Re X; Im X], [Re; Im] correction = Fc @ theta
        self._Bc = np.concatenate([self._Bre, -self._Bim], axis=3)
        self._Fc = np.concatenate([self._F.real, self._F.imag], axis=2)
        self._Fgc = np.concatenate([self._Fg.real, self._Fg.imag], axis=2)
        self._BcK = np.ascontiguousarray(self._Bc[:, K - 1])   # full window (steady state)
        self._FcK = np.ascontiguousarray(self._Fc[:, K - 1])
        self._FgcK = np.ascontiguousarray(self._Fgc[:, K - 1])

    def _padded(self, plan: _LSPlan | None) -> tuple[np.ndarray, ...]:
        """One run's ``(ST, A, Re B, Im B, F, Fg)`` of ``plan``, zero-padded to
        ``2 len(harmonics)`` columns (all zeros without a plan: no correction); cached."""
        arrays = (self._ST, self._A, self._Bre, self._Bim, self._F, self._Fg)
        key = (id(plan), tuple(a.shape for a in arrays))
        cache = self.__dict__.setdefault("_padded_cache", {})
        if key in cache and cache[key][0] is plan:
            return cache[key][1]
        m, K = 2 * len(self.harmonics), self.n_avg
        out = tuple(np.zeros(a.shape[1:], a.dtype) for a in arrays)
        if plan is not None:
            ST, A, Bre, Bim, F, Fg = out
            h = plan.ST.shape[0] // 2
            cols = np.r_[np.arange(h), m // 2 + np.arange(h)]   # cos block, then sin block
            ST[cols] = plan.ST
            A[np.ix_(range(K), range(K), cols, cols)] = plan.A
            Bre[:, cols], Bim[:, cols] = plan.B.real, plan.B.imag
            F[:, :, cols] = plan.F
            Fg[:, :, cols] = plan.Fg
        cache[key] = (plan, out)
        return out

    def reset(self, runs: np.ndarray) -> None:
        """Restart the average of ``runs``."""
        for arr in (self._sum_X, self._sum_G, self._hist_X, self._hist_G, self._hist_Z):
            arr[runs] = 0.0
        self._count[runs] = 0

    def push(self, y_block: FloatArray, runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add one block per run to the averages of its spectrum on the excited bins and
        of its Goertzel outputs (both linear, so averaging them = transforming the average);
        runs with a harmonic LS plan get the LS estimate of the module docstring.

        Returns
        -------
        X_avg : ndarray, shape (runs, n_bins, 4), complex
            Block spectrum [m] (``numpy.fft.rfft`` scaling).
        G_avg : ndarray, shape (runs, n_freq, 4), complex
            Goertzel spectrum [m].
        """
        X = np.fft.rfft(y_block, axis=1)[:, self.bins]
        G = self.goertzel.spectrum(y_block)
        slot = self._count[runs] % self.n_avg
        self._sum_X[runs] += X - self._hist_X[runs, slot]
        self._sum_G[runs] += G - self._hist_G[runs, slot]
        self._hist_X[runs, slot] = X
        self._hist_G[runs, slot] = G
        self._count[runs] += 1
        k = np.minimum(self._count[runs], self.n_avg)
        X_avg = self._sum_X[runs] / k[:, None, None]
        G_avg = self._sum_G[runs] / k[:, None, None]
        if self._ls_run.any():
            self._correct(y_block, runs, slot, k, X_avg, G_avg)
        return X_avg, G_avg

    def _correct(self, y_block: FloatArray, runs: np.ndarray, slot: np.ndarray, k: np.ndarray,
                 X_avg: np.ndarray, G_avg: np.ndarray) -> None:
        """Harmonic LS correction of ``X_avg``, ``G_avg`` in place (module docstring)."""
        full = runs.size == self.n_runs and np.array_equal(runs, np.arange(self.n_runs))
        sel = slice(None) if full else runs
        ST = self._ST[sel]
        self._hist_Z[runs, slot] = ST @ y_block                             # (R, 2H, 4)
        n, K, m = runs.size, self.n_avg, ST.shape[1]
        # lag of each history slot (newest: 0), operators of the window fill k
        lags = (self._count[runs][:, None] - 1 - np.arange(K)[None]) % K     # (R, K)
        A = self._A[runs[:, None], (k - 1)[:, None], lags]                   # (R, K, 2H, 2H)
        Z = self._hist_Z[sel]                                                # (R, K, 2H, 4)
        theta = np.swapaxes(A, 1, 2).reshape(n, m, K * m) @ Z.reshape(n, K * m, 4)
        if full and np.all(k == K):
            Bc, Fc, Fgc = self._BcK, self._FcK, self._FgcK
        else:
            kk = k - 1
            Bc, Fc, Fgc = self._Bc[runs, kk], self._Fc[runs, kk], self._Fgc[runs, kk]
        theta += Bc @ np.concatenate([X_avg.real, X_avg.imag], axis=1)
        nb, nf = X_avg.shape[1], G_avg.shape[1]
        c = Fc @ theta
        X_avg.real -= c[:, :nb]
        X_avg.imag -= c[:, nb:]
        c = Fgc @ theta
        G_avg.real -= c[:, :nf]
        G_avg.imag -= c[:, nf:]

    def residual_std(self, X_avg: np.ndarray, runs: np.ndarray) -> FloatArray:
        """Balanced residual std per model and axis [m], shape (runs, n_models, 4)."""
        D = self.W_bins[None, None] * X_avg[:, None] - self.WYhat[None]
        power = D.real**2 + D.imag**2
        return np.sqrt(np.einsum("rmfa,rf->rma", power, self._weights[runs]))

    def step(self, y_block: FloatArray, runs: np.ndarray | None = None) -> tuple[FloatArray, np.ndarray]:
        """Push one block per run; return ``(residual_std (runs, models, 4) [m],
        transfer_factors (runs, n_freq, 4) [m/A])``."""
        runs = np.arange(self.n_runs) if runs is None else np.asarray(runs)
        X_avg, G_avg = self.push(np.asarray(y_block, float), runs)
        return self.residual_std(X_avg, runs), G_avg / self.U_sig
