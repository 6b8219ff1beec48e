"""Identification experiment and SIPCA identification of one state's process sensitivity.

A rig identifies each state's model from a dedicated experiment: independent
band-limited random-phase noise (:class:`BroadbandNoise`, default 0.25 A RMS, 2–1200 Hz)
on all four axes for a few seconds, under the rig's usual disturbances. One periodic
multisine realization on 50 lines does not determine a 4×4 MIMO response; independent
broadband inputs do.

:func:`identify_experiment` then

1. removes the speed harmonics 1x, 2x, 3x from the displacement (least-squares sines at
   the known speed; the unbalance line is tens of µm and would otherwise be identified
   as a mode and bias the subspace);
2. decimates input and output by ``q`` with the same zero-phase FIR low-pass (the same
   LTI filter on both keeps their relation below the cut-off) and runs SIPCA
   (:mod:`detectors.sysid`, Wang & Qin 2002: PCA of the future data against past
   inputs/outputs and future inputs as instruments) at the lower rate, where the
   horizons span several milliseconds;
3. takes ``A``, ``C`` for each candidate order (around twice the known model's
   relevant states: the lightly damped modes plus the overdamped controller and
   low-frequency states), drops unstable modes and modes above ``f_max`` (the known
   model's relevant modes all lie below; anything above is a noise or decimation
   artefact), brings ``A`` back to ``fs`` by the principal ``q``-th root, and fits
   ``B``, ``D`` (and the initial state) by linear least squares on the full-rate record
   (modal filters: one recursive filter per pole); the order with the smallest output
   error on the held-out second half is kept;
4. designs the balancing filter ``W`` from this model and refits ``B``, ``D`` on the
   *balanced* output error ``W (y - ŷ)`` (:func:`weighted_refit`). The bank's residual
   weighs all bands alike; the plain output error is dominated by the large
   low-frequency response (≈ 400 µm/A at 20 Hz against ≈ 2 µm/A at 900 Hz), which
   leaves tens of percent of relative error at the high tones.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from detectors.balancing import BalancingFilter, design_balancing_filter
from detectors.defaults import FS_HZ
from detectors.statespace import DiscreteStateSpace
from detectors.sysid import SipcaConfig, _hankel_svd, _observability

FloatArray = NDArray[np.float64]


class BroadbandNoise:
    """Independent random-phase noise per axis, flat in ``[f_lo, f_hi]`` (periodic in ``n``).

    Parameters
    ----------
    n : int
        Period [samples] (longer than the experiment: effectively non-periodic).
    rms_a : float
        RMS per axis [A].
    f_lo, f_hi : float
        Band [Hz].
    fs : float
        Sample rate [Hz].
    seed : int
        Seed of the phases.
    """

    def __init__(self, n: int = 65_536, rms_a: float = 0.25, f_lo: float = 2.0,
                 f_hi: float = 1200.0, fs: float = FS_HZ, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        f = np.fft.rfftfreq(n, 1 / fs)
        k = (f >= f_lo) & (f <= f_hi)
        X = np.zeros((f.size, 4), complex)
        X[k] = np.exp(2j * np.pi * rng.uniform(size=(int(k.sum()), 4)))
        x = np.fft.irfft(X, n, axis=0)
        self._period = x * (rms_a / x.std(axis=0))
        self.fs, self.tones_hz = float(fs), f[k]

    @property
    def period_samples(self) -> int:
        """Repetition period [samples]."""
        return len(self._period)

    def generate(self, n_samples: int, start_sample: int = 0) -> FloatArray:
        """Samples ``start_sample ..`` of the signal, shape (n_samples, 4) [A]."""
        return self._period[(start_sample + np.arange(n_samples)) % len(self._period)]


def _modal_setup(A: np.ndarray, C: np.ndarray, u: np.ndarray, skip: int, stride: int):
    """Modal data shared by the regressor builders: eigenvalues, ``V^-1``, ``C V``, the
    representative of each conjugate pair (``keep``) with its weight (2 for a pair), and
    the sampled rows."""
    lam, V = np.linalg.eig(A)
    keep = np.flatnonzero(lam.imag >= -1e-12 * np.abs(lam))
    wt = np.where(np.abs(lam[keep].imag) > 1e-12 * np.abs(lam[keep]), 2.0, 1.0)
    return lam, np.linalg.inv(V), C @ V, keep, wt, np.arange(skip, u.shape[0], stride)


def remove_harmonics(y: FloatArray, f0: float, fs: float, harmonics: Sequence[int] = (1, 2, 3),
                     lines_hz: Sequence[float] = ()) -> FloatArray:
    """Subtract least-squares sines at ``h f0`` and at the fixed ``lines_hz`` [Hz], and the
    mean, from every column of ``y`` (coinciding lines are fitted once)."""
    t = np.arange(len(y)) / fs
    f = np.array([h * f0 for h in harmonics] + [float(x) for x in lines_hz])
    f = np.sort(f[(f > 0) & (f < fs / 2)])
    f = f[np.r_[True, np.diff(f) > 1e-6]] if f.size else f
    R = np.column_stack([g(2 * np.pi * fh * t) for fh in f for g in (np.cos, np.sin)]
                        + [np.ones(len(y))])
    c, *_ = np.linalg.lstsq(R, y, rcond=None)
    return y - R @ c


def _real_modal(A: FloatArray, C: FloatArray, dt: float, f_max: float
                ) -> tuple[FloatArray, FloatArray]:
    """Real block-diagonal modal form of ``(A, C)`` without unstable modes or modes > f_max."""
    lam, V = np.linalg.eig(A)
    fn = np.abs(np.log(lam.astype(complex))) / (2 * np.pi * dt)
    cols, blocks = [], []
    for i in np.argsort(fn):
        li = lam[i]
        if abs(li) >= 1.0 or fn[i] > f_max or li.imag < -1e-12:
            continue
        if abs(li.imag) <= 1e-12:
            cols.append(V[:, i].real)
            blocks.append(np.array([[li.real]]))
        else:
            cols += [V[:, i].real, V[:, i].imag]
            blocks.append(np.array([[li.real, li.imag], [-li.imag, li.real]]))
    T = np.array(cols).T
    n = T.shape[1]
    Am = np.zeros((n, n))
    k = 0
    for blk in blocks:
        Am[k : k + len(blk), k : k + len(blk)] = blk
        k += len(blk)
    return Am, C @ T


def modal_regressors(A: FloatArray, C: FloatArray, u: FloatArray, skip: int = 0,
                     stride: int = 1) -> FloatArray:
    """Regressors of ``y`` linear in ``vec(B)``, ``vec(D)`` and the state at ``skip``.

    Computed in modal coordinates (one first-order recursive filter per pole, from
    sample 0; for a complex pair only the pole with positive imaginary part is filtered
    and its contribution doubled, since ``A`` is real); rows ``skip, skip + stride, ...``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    C : ndarray, shape (l, n)
    u : ndarray, shape (N, m)
    skip, stride : int
        First row and row stride [samples].

    Returns
    -------
    ndarray, shape (n_rows · l, n m + l m + n)
    """
    lam, Vi, CV, keep, wt, rows = _modal_setup(A, C, u, skip, stride)
    m, n, l = u.shape[1], len(lam), C.shape[0]
    W = np.empty((keep.size, rows.size, m), complex)
    for i, k in enumerate(keep):
        W[i] = signal.lfilter([0.0, 1.0], [1.0, -lam[k]], u, axis=0)[rows]
    T = (CV[:, keep, None] * wt[None, :, None] * Vi[None, keep])  # (o, k, j)
    T = T.transpose(0, 2, 1).reshape(l * n, keep.size)  # (o j, k)
    reg = (T @ W.reshape(keep.size, -1)).real.reshape(l, n, rows.size, m).transpose(2, 0, 1, 3)
    regD = np.zeros((rows.size, l, l, m))
    for o in range(l):
        regD[:, o, o] = u[rows]
    Q = (CV[:, :, None] * Vi[None]).transpose(1, 0, 2).reshape(n, l * n)  # (k, o j)
    pw = lam[None, :] ** (rows - skip)[:, None]
    regx = (pw @ Q).real.reshape(rows.size, l, n)
    M = np.concatenate([reg.reshape(rows.size, l, n * m), regD.reshape(rows.size, l, l * m),
                        regx], axis=2)
    return M.reshape(rows.size * l, -1)


def _lstsq(M: FloatArray, y: FloatArray) -> FloatArray:
    sc = np.linalg.norm(M, axis=0) + 1e-300
    Ms = M / sc
    G = Ms.T @ Ms
    return np.linalg.solve(G + 1e-12 * np.trace(G) / len(G) * np.eye(len(G)), Ms.T @ y) / sc


def _identify_core(u: FloatArray, yh: FloatArray, fs: float, q: int, horizon: int,
                   orders: Sequence[int], f_max: float, skip: int, stride: int, need_bd: bool
                   ) -> tuple[DiscreteStateSpace, dict]:
    """SIPCA ``A``, ``C`` per order; with several orders, the one of smallest held-out error.

    The order validation runs at the decimated rate (``B``, ``D`` fitted on the first
    half of the decimated record, output error on the second half), a quarter of the
    full-rate cost. With ``need_bd=False`` the full-rate ``B``, ``D`` least squares is
    skipped (``B = 0``, ``D = 0``: the caller refits them).
    """
    ud = signal.decimate(u[skip:], q, axis=0, ftype="fir", zero_phase=True)
    yd = signal.decimate(yh[skip:], q, axis=0, ftype="fir", zero_phase=True)
    su, sy = ud.std(axis=0), yd.std(axis=0)
    cfg = SipcaConfig(past=horizon, future=horizon)
    Us, S = _hankel_svd((ud - ud.mean(0)) / su, (yd - yd.mean(0)) / sy, cfg)
    l, m = yd.shape[1], ud.shape[1]
    info: dict = {"singular_values": S, "residual": {}}
    yv = yd.reshape(-1)
    first = np.arange(yv.size) < yv.size // 2
    ad: dict[int, tuple[FloatArray, FloatArray]] = {}
    for n in orders:
        G = _observability(Us, n, horizon * m, horizon * l)
        An = cast(FloatArray, np.linalg.lstsq(G[:-l], G[l:], rcond=None)[0])  # numpy stubs: floating[Any]
        ad[n] = (An, sy[:, None] * G[:l])
        if len(orders) > 1:
            Ar, Cr = _real_modal(*ad[n], q / fs, min(f_max, 0.5 * fs / q))
            M = modal_regressors(Ar, Cr, ud)
            th = _lstsq(M[first], yv[first])
            info["residual"][n] = float(np.linalg.norm(yv[~first] - M[~first] @ th)
                                        / np.linalg.norm(yv[~first]))
    n = min(info["residual"], key=info["residual"].get) if len(orders) > 1 else orders[0]
    info["order"] = n
    Ad, Cd = ad[n]
    lam, V = np.linalg.eig(Ad)
    A = ((V * lam.astype(complex) ** (1.0 / q)) @ np.linalg.inv(V)).real
    A, C = _real_modal(A, Cd, 1 / fs, f_max)
    k = A.shape[0]
    if not need_bd:
        return DiscreteStateSpace(A, np.zeros((k, m)), C, np.zeros((l, m)), 1 / fs), info
    rows = np.arange(skip, len(u), stride)
    th = _lstsq(modal_regressors(A, C, u, skip, stride), yh[rows].reshape(-1))
    B, D = th[: k * m].reshape(k, m), th[k * m : k * m + l * m].reshape(l, m)
    return DiscreteStateSpace(A, B, C, D, 1 / fs), info


def identify_experiment(
    u: FloatArray, y: FloatArray, fs: float, speed_rpm: float, *,
    decimate: int = 4, horizon: int = 30, orders: Sequence[int] = (40, 48),
    f_max: float = 1250.0, skip: int = 1000, stride: int = 2,
    band: tuple[float, float] = (20.0, 1000.0), weighted: bool = True,
    balancing: BalancingFilter | None = None, harmonics: Sequence[int] = (1, 2, 3),
    lines_hz: Sequence[float] = (),
) -> tuple[DiscreteStateSpace, dict]:
    """Identify ``test signal → displacement`` from an identification record.

    Parameters
    ----------
    u : ndarray, shape (N, 4)
        Test signal [A] (broadband, independent per axis).
    y : ndarray, shape (N, 4)
        Displacement [m].
    fs : float
        Sample rate [Hz].
    speed_rpm : float
        Shaft speed [rpm] (for the harmonic removal).
    decimate, horizon : int
        Decimation factor and SIPCA past = future horizon at the decimated rate.
    harmonics, lines_hz :
        Speed orders and fixed lines [Hz] removed first (:func:`remove_harmonics`).
    orders : sequence of int
        Candidate orders (around the known model's relevant states); with several, the
        one with the smallest held-out output error is kept (costs one least squares
        per order).
    f_max : float
        Modes above this natural frequency are dropped [Hz].
    skip : int
        Leading samples not fitted (start-up transient) [samples].
    stride : int
        Row stride of the ``B``, ``D`` least squares (the regressors are computed at
        the full rate).
    band : (float, float)
        Balancing band of the weighting pass [Hz].
    weighted : bool
        Second pass on the balanced output (see module docstring).
    balancing : BalancingFilter, optional
        Weighting filter of that pass (e.g. the bank's, designed from the reference
        state's model); by default designed from this record's unweighted model. Given
        one order, the unweighted ``B``, ``D`` fit is then skipped.

    Returns
    -------
    model : DiscreteStateSpace
        At ``1 / fs``.
    info : dict
        ``order``, ``residual`` per order (if several), ``singular_values``,
        ``balancing`` (the weighting filter, or ``None``).
    """
    u, y = np.asarray(u, float), np.asarray(y, float)
    yh = np.vstack([y[:skip], remove_harmonics(y[skip:], speed_rpm / 60.0, fs, harmonics, lines_hz)])
    need_bd = not weighted or balancing is None
    model, info = _identify_core(u, yh, fs, int(decimate), horizon, tuple(orders), f_max, skip,
                                 stride, need_bd)
    info["balancing"] = None
    if not weighted:
        return model, info
    W = balancing
    if W is None:
        fd = np.linspace(5.0, 2000.0, 800)
        W = design_balancing_filter(model.frequency_response(fd), fd, fs, band)
    info["balancing"] = W
    return weighted_refit(model, W, u, yh, skip, stride), info


def weighted_modal_regressors(A: FloatArray, C: FloatArray, u: FloatArray, W: BalancingFilter,
                              skip: int = 0, stride: int = 1) -> FloatArray:
    """:func:`modal_regressors` with output ``o`` filtered by ``W`` (its axis ``o``).

    Same result as filtering every column of the full-rate regressors, but by
    linearity ``W_o`` acts on the four inputs and on the ``n`` free responses instead
    of on all ``l (n m + l m + n)`` columns: ``W_o`` then the modal filters.

    Returns
    -------
    ndarray, shape (n_rows · l, n m + l m + n)
    """
    lam, Vi, CV, keep, wt, rows = _modal_setup(A, C, u, skip, stride)
    (N, m), n, l = u.shape, len(lam), C.shape[0]
    P = np.exp(np.outer(np.arange(N), np.log(lam[keep].astype(complex))))  # free responses
    M = np.zeros((rows.size, l, n * m + l * m + n))
    for o in range(l):
        uw = signal.lfilter(W.b[o], W.a[o], u, axis=0)
        Wk = np.empty((keep.size, rows.size, m), complex)
        for i, k in enumerate(keep):
            Wk[i] = signal.lfilter([0.0, 1.0], [1.0, -lam[k]], uw, axis=0)[rows]
        Pk = (signal.lfilter(W.b[o], W.a[o], P.real, axis=0)[rows]
              + 1j * signal.lfilter(W.b[o], W.a[o], P.imag, axis=0)[rows]).T  # real filter
        T = CV[o, keep, None] * wt[:, None] * Vi[keep]  # (k, j)
        R = (T.T @ Wk.reshape(keep.size, -1)).real.reshape(n, rows.size, m)
        M[:, o, : n * m] = R.transpose(1, 0, 2).reshape(rows.size, n * m)
        M[:, o, n * m + o * m : n * m + (o + 1) * m] = uw[rows]
        M[:, o, n * m + l * m :] = (Pk.T @ T).real
    return M.reshape(rows.size * l, -1)


def weighted_refit(model: DiscreteStateSpace, W: BalancingFilter, u: FloatArray, y: FloatArray,
                   skip: int, stride: int) -> DiscreteStateSpace:
    """Refit ``B``, ``D`` minimising the balanced output error ``W (y − ŷ)``.

    The balanced residual of the bank weighs all bands alike, so the fit should too:
    the plain output error is dominated by the large low-frequency response.
    """
    M = weighted_modal_regressors(model.A, model.C, u, W, skip, stride)
    yw, _ = W.apply(y)
    th = _lstsq(M, yw[np.arange(skip, len(u), stride)].reshape(-1))
    k, m, l = model.A.shape[0], u.shape[1], model.C.shape[0]
    B, D = th[: k * m].reshape(k, m), th[k * m : k * m + l * m].reshape(l, m)
    return DiscreteStateSpace(model.A, B, model.C, D, model.dt)


def n4sid_identify(u: FloatArray, y: FloatArray, fs: float, speed_rpm: float, order: int, *,
                   decimate: int = 4, block_rows: int = 30, skip: int = 1000,
                   n_samples: int | None = None) -> DiscreteStateSpace:
    """Independent N4SID (``nfoursid`` package) on the same preprocessed record.

    Cross-check of :func:`identify_experiment`: the same harmonic removal and zero-phase
    decimation, then :class:`nfoursid.nfoursid.NFourSID` (Van Overschee & De Moor 1994;
    LQ of the block Hankel matrices, state sequence, ``A, B, C, D`` by least squares) on
    the standardized signals; the scaling is undone afterwards.

    Parameters
    ----------
    u, y : ndarray, shape (N, 4)
        Test signal [A] and displacement [m].
    fs : float
        Sample rate [Hz].
    speed_rpm : float
        Shaft speed [rpm] (harmonic removal).
    order : int
        State dimension.
    decimate : int
        Decimation factor; the model is at ``fs / decimate``.
    block_rows : int
        Block rows of the Hankel matrices (at the decimated rate).
    skip : int
        Leading samples dropped [samples].
    n_samples : int, optional
        Use only the first ``n_samples`` decimated samples (faster cross-check).

    Returns
    -------
    DiscreteStateSpace
        At ``decimate / fs``, input [A], output [m].
    """
    import pandas as pd
    from nfoursid.nfoursid import NFourSID

    u, y = np.asarray(u, float)[skip:], np.asarray(y, float)[skip:]
    yh = remove_harmonics(y, speed_rpm / 60.0, fs)
    ud = signal.decimate(u, decimate, axis=0, ftype="fir", zero_phase=True)[:n_samples]
    yd = signal.decimate(yh, decimate, axis=0, ftype="fir", zero_phase=True)[:n_samples]
    su, sy = ud.std(axis=0), yd.std(axis=0)
    l, m = yd.shape[1], ud.shape[1]
    df = pd.DataFrame(np.hstack([(ud - ud.mean(0)) / su, (yd - yd.mean(0)) / sy]),
                      columns=[f"u{i}" for i in range(m)] + [f"y{i}" for i in range(l)])
    n4 = NFourSID(df, output_columns=[f"y{i}" for i in range(l)],
                  input_columns=[f"u{i}" for i in range(m)], num_block_rows=block_rows)
    n4.subspace_identification()
    ss, _ = n4.system_identification(rank=order)
    B, C, D = ss.b / su[None, :], sy[:, None] * ss.c, sy[:, None] * ss.d / su[None, :]
    return DiscreteStateSpace(ss.a, B, C, D, decimate / fs)


__all__ = ["BroadbandNoise", "identify_experiment", "modal_regressors", "n4sid_identify",
           "remove_harmonics", "weighted_modal_regressors", "weighted_refit"]
