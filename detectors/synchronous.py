"""Multi-model bank and transfer factors on synchronously averaged blocks.

For a test signal periodic in the block (``N`` samples), the bank models' outputs are
periodic too, and can be computed once, in the frequency domain, per test signal.
:class:`SynchronousBank` keeps, per run, the last ``n_avg`` displacement blocks; their
average contains the test response coherently while unbalance, hydraulic forces and
noise, which are not synchronous with the test signal, average down. On it, for every
bank model ``i`` and axis ``a``:

* the std of the balanced residual ``W (y - yhat_i)``: ``W`` acts as a circular
  convolution over the block (exact for the periodic test response), so by Parseval
  the std is a weighted sum of ``|W(f) (Y(f) - H_i(f) U(f))|^2`` over the DFT bins.
  Only bins that the test signal excites count (the models predict the test response
  only);
* the Goertzel transfer factors ``Y_a(f) / U_a(f)`` at chosen frequencies (paper eq.
  7-8, :class:`detectors.goertzel.GoertzelBank`).

**Speed harmonics.** The unbalance and runout lines at 1x, 2x, 3x of the shaft speed are
not on the block's DFT grid; with the speed known (:meth:`SynchronousBank.set_speed`),
the averaged spectrum is replaced by the least-squares estimate of the periodic test
response over the window, which removes them (:mod:`detectors.harmonics`). Bins whose
variance inflation exceeds ``max_inflation`` are left out, and so, by default, are the
bins within ``guard_hz`` of a harmonic.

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

import numpy as np
import scipy.fft
from numpy.typing import NDArray

from detectors._bank_kernel import bank_step
from detectors.defaults import FS_HZ
from detectors.goertzel import GoertzelBank
from detectors.harmonics import (
    _PLAN_CACHE,
    HARMONICS,
    _LSPlan,
    _plan,
    harmonic_frequencies,
    harmonic_ls,
    remove_speed_harmonics,
)

__all__ = ["HARMONICS", "SynchronousBank", "harmonic_frequencies", "harmonic_ls", "remove_speed_harmonics"]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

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
        when the balancing filter is a smooth IIR; with per-bin noise weights
        (:mod:`detectors.bin_weights`) they help, and the rigs' pipeline sets
        ``ls_guard_hz = 0`` (docs/paper_reproduction.md).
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
    lines_hz : sequence of float
        Lines at fixed frequencies fitted with the speed harmonics [Hz] (e.g. mains
        pickup 50, 100, ..., 300 Hz; :func:`detectors.harmonics.harmonic_frequencies`).
        Off-grid lines are fitted, the excited bins of on-grid ones left out; the
        further orders in ``harmonics`` (e.g. the blade pass) and these lines get no
        ``guard_hz`` band (only the ``max_inflation`` criterion).
    """

    def __init__(self, models: Sequence, balancing, u_period: FloatArray, freqs: Sequence[float] | FloatArray,
                 n_runs: int = 1, n_avg: int = 4, fs: float = FS_HZ, guard_hz: float = 25.0,
                 remove_harmonics: bool = True, harmonics: Sequence[int] = HARMONICS,
                 max_inflation: float = 1.5, ls_guard_hz: float | None = None,
                 lines_hz: Sequence[float] = ()) -> None:
        self.n, self.fs, self.guard_hz, self.n_avg = len(u_period), float(fs), float(guard_hz), int(n_avg)
        self.remove_harmonics = bool(remove_harmonics)
        self.harmonics = tuple(int(h) for h in harmonics)
        self.lines_hz = tuple(float(f) for f in lines_hz)
        self._n_lines = len(self.harmonics) + len(self.lines_hz)  # most fitted lines of any speed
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
        self._padded_cache: dict[tuple, tuple] = {}  # (plan id, shapes) -> (plan, padded operators)
        self.set_test_signal(u_period, freqs)

    def set_test_signal(self, u_period: FloatArray, freqs: Sequence[float] | FloatArray) -> None:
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
        self._hist_Z = np.zeros((self.n_runs, self.n_avg, 2 * self._n_lines, 4))
        self._count[:] = 0
        self._weights = np.zeros((self.n_runs, self.bins.size))
        self.set_speed(np.arange(self.n_runs), self._speed.copy())

    def _get_plan(self, speed_rpm: float) -> _LSPlan | None:
        if not (self.remove_harmonics and np.isfinite(speed_rpm) and speed_rpm > 0):
            return None
        key = float(speed_rpm)
        if key not in self._plans:
            shared = (key, self.n, self.fs, self.bins.tobytes(), self.n_avg, self.freqs,
                      self.harmonics, self.max_inflation, self.lines_hz)
            if shared not in _PLAN_CACHE:
                if len(_PLAN_CACHE) >= 256:
                    _PLAN_CACHE.clear()
                _PLAN_CACHE[shared] = _plan(key, self.n, self.fs, self.bins, self.n_avg,
                                            self.goertzel, self.harmonics, self.max_inflation, self.lines_hz)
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
        ``2 (len(harmonics) + len(lines_hz))`` (runs without a plan: zeros, i.e. no correction)."""
        m, K = 2 * self._n_lines, self.n_avg
        nb, nf = self.bins.size, len(self.freqs)
        fg = getattr(self, "_Fg", None)
        if fg is None or fg.shape != (self.n_runs, K, nf, m) or self._F.shape[2] != nb:
            self._ST = np.zeros((self.n_runs, m, self.n))
            self._A = np.zeros((self.n_runs, K, K, m, m))
            self._Bre = np.zeros((self.n_runs, K, m, nb))
            self._Bim = np.zeros((self.n_runs, K, m, nb))
            self._F: ComplexArray = np.zeros((self.n_runs, K, nb, m), complex)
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
        ``2 (len(harmonics) + len(lines_hz))`` columns (all zeros without a plan: no correction); cached."""
        arrays = (self._ST, self._A, self._Bre, self._Bim, self._F, self._Fg)
        key = (id(plan), tuple(a.shape for a in arrays))
        cache = self._padded_cache
        if key in cache and cache[key][0] is plan:
            return cache[key][1]
        m, K = 2 * self._n_lines, self.n_avg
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
        X, G = self._transforms(y_block)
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

    def _transforms(self, y_block: FloatArray) -> tuple[np.ndarray, np.ndarray]:
        """One block per run: spectrum on the excited bins (scipy's rfft: numpy's values,
        faster, ``docs/benchmarks.md``) and the Goertzel spectrum."""
        return scipy.fft.rfft(y_block, axis=1)[:, self.bins], self.goertzel.spectrum(y_block)

    def _rows(self, runs: np.ndarray) -> tuple[bool, slice | np.ndarray]:
        """``(all runs in order?, index of their rows)``: a slice avoids a gather."""
        full = runs.size == self.n_runs and np.array_equal(runs, np.arange(self.n_runs))
        return full, slice(None) if full else runs

    def _correct(self, y_block: FloatArray, runs: np.ndarray, slot: np.ndarray, k: np.ndarray,
                 X_avg: np.ndarray, G_avg: np.ndarray) -> None:
        """Harmonic LS correction of ``X_avg``, ``G_avg`` in place (module docstring)."""
        full, sel = self._rows(runs)
        self._hist_Z[runs, slot] = self._ST[sel] @ y_block                  # (R, 2H, 4)
        n, K, m = runs.size, self.n_avg, self._ST.shape[1]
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
        transfer_factors (runs, n_freq, 4) [m/A])``.

        :meth:`push` and :meth:`residual_std` in one numba kernel after the transforms
        (:mod:`detectors._bank_kernel`); equal to them to rounding.
        """
        runs = np.arange(self.n_runs, dtype=np.int64) if runs is None else np.asarray(runs, dtype=np.int64)
        y_block = np.asarray(y_block, float)
        X, G = self._transforms(y_block)
        if self._ls_run.any():
            Z = self._ST[self._rows(runs)[1]] @ y_block
        else:
            Z = np.zeros((runs.size, self._ST.shape[1], 4))
        std = np.empty((runs.size, len(self.models), 4))
        tf = np.empty((runs.size, len(self.freqs), 4), complex)
        bank_step(runs, X, G, Z, self._count, self._sum_X, self._sum_G, self._hist_X, self._hist_G,
                  self._hist_Z, self._ls_run, self._A, self._Bc, self._Fc, self._Fgc, self.W_bins,
                  self.WYhat, self._weights, self.U_sig, std, tf)
        return std, tf
