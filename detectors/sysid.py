"""Subspace identification via principal component analysis (SIPCA).

After Wang & Qin (2002), "A new subspace identification approach based on principal
component analysis", J. Process Control 12:841–855. The future data obey

.. math::

    Z_f = \\begin{bmatrix} Y_f \\\\ U_f \\end{bmatrix}
        = \\begin{bmatrix} \\Gamma_f & H_f \\\\ 0 & I \\end{bmatrix}
          \\begin{bmatrix} X_f \\\\ U_f \\end{bmatrix} + \\text{noise},

an errors-in-variables model: the columns of ``Z_f`` lie (up to noise) in a subspace of
dimension ``n + f·m``. PCA of ``Z_f`` weighted by instruments ``Ψ`` that are
uncorrelated with the noise (the SVD of ``Z_f Ψᵀ``) separates the principal space from
the residual space ``P̃``, ``P̃ᵀ [Γ_f H_f; 0 I] = 0``. The output part of the residual
loadings, ``P̃_y``, is orthogonal to ``Γ_f``, so ``Γ_f`` spans the orthogonal complement
of ``P̃_y``; then ``C = Γ_f[:l]`` and ``A`` follows from shift invariance. ``B``, ``D``
and the initial state come from a linear least-squares fit of the simulated output.

Instruments: past inputs and outputs ``Z_p`` and, by default, the future *test*
inputs ``U_f`` (valid because the test signal is known exactly and independent of the
noise; without them a white input would leave ``Z_f Z_pᵀ`` rank deficient).

Data are scaled to unit standard deviation per channel before identification and the
model is scaled back, so A and m come out on a common footing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import NDArray

from detectors.statespace import DiscreteStateSpace

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SipcaConfig:
    """Settings of :func:`sipca`.

    Parameters
    ----------
    past : int
        Past horizon ``p`` [samples] (block rows of ``Z_p``).
    future : int
        Future horizon ``f`` [samples]; needs ``f·n_out > order``.
    future_input_instrument : bool
        Use the future test inputs as instruments as well (see module docstring).
    max_order : int
        Largest order considered by the automatic order selection.
    """

    past: int = 15
    future: int = 15
    future_input_instrument: bool = True
    max_order: int = 40

    def __post_init__(self) -> None:
        if self.past < 1 or self.future < 2:
            raise ValueError("need past >= 1 and future >= 2")


@dataclass(frozen=True)
class SipcaResult:
    """Identified model and the singular values used for the order choice.

    Attributes
    ----------
    model : DiscreteStateSpace
    singular_values : ndarray
        Singular values of the normalised ``Z_f Ψᵀ``, descending; the first
        ``future·n_in`` belong to the future inputs, the next ``order`` to the states.
    order : int
        Model order used.
    n_input_directions : int
        ``future·n_in``.
    """

    model: DiscreteStateSpace
    singular_values: FloatArray
    order: int
    n_input_directions: int


def block_hankel(x: FloatArray, start: int, rows: int, cols: int) -> FloatArray:
    """Block Hankel matrix; block row ``i`` is ``x[start+i : start+i+cols].T``.

    Parameters
    ----------
    x : ndarray, shape (N, d)
    start, rows, cols : int

    Returns
    -------
    ndarray, shape (rows·d, cols)
    """
    return np.vstack([x[start + i : start + i + cols].T for i in range(rows)])


def select_order(singular_values: FloatArray, n_input_directions: int, max_order: int) -> int:
    """Order from the largest logarithmic gap of the singular values after the inputs.

    Parameters
    ----------
    singular_values : ndarray
        Descending singular values of ``Z_f Ψᵀ``.
    n_input_directions : int
        Number of leading values that belong to the future inputs.
    max_order : int

    Returns
    -------
    int
        ``n`` maximising ``log σ[m_f+n−1] − log σ[m_f+n]``, ``1 ≤ n ≤ max_order``.
    """
    s = np.log(np.maximum(singular_values, 1e-300))
    lo = n_input_directions
    hi = min(len(s) - 1, lo + max_order)
    gaps = s[lo:hi] - s[lo + 1 : hi + 1]
    return int(np.argmax(gaps) + 1)


def _hankel_svd(un: FloatArray, yn: FloatArray, cfg: SipcaConfig) -> tuple[FloatArray, ...]:
    p, f = cfg.past, cfg.future
    M = len(un) - p - f + 1
    if M < 2 * f * (un.shape[1] + yn.shape[1]):
        raise ValueError(f"too few samples ({len(un)}) for past={p}, future={f}")
    Zf = np.vstack([block_hankel(yn, p, f, M), block_hankel(un, p, f, M)])
    instruments = [block_hankel(yn, 0, p, M), block_hankel(un, 0, p, M)]
    if cfg.future_input_instrument:
        instruments.append(block_hankel(un, p, f, M))
    Psi = np.vstack(instruments)
    lam, V = np.linalg.eigh(Psi @ Psi.T / M)
    ok = lam > 1e-10 * lam[-1]  # pseudo-inverse square root (noise-free data are rank poor)
    R = (Zf @ Psi.T / M) @ (V[:, ok] / np.sqrt(lam[ok]))  # PCA of Z_f projected on Ψ
    U, S, _ = np.linalg.svd(R, full_matrices=True)
    return U, S


def _observability(U: FloatArray, n: int, n_fu: int, fl: int) -> FloatArray:
    residual = U[:, n + n_fu :]  # residual loadings P̃
    Py = residual[:fl]
    Uy, _, _ = np.linalg.svd(Py, full_matrices=True)
    return Uy[:, fl - n :]  # orthogonal complement of span(P̃_y)


def fit_bd(
    A: FloatArray, C: FloatArray, u: FloatArray, y: FloatArray, with_d: bool = True
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Least-squares ``B``, ``D`` and initial state for given ``A``, ``C``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    C : ndarray, shape (l, n)
    u : ndarray, shape (N, m)
    y : ndarray, shape (N, l)
    with_d : bool
        Estimate ``D`` (else ``D = 0``).

    Returns
    -------
    B : ndarray, shape (n, m)
    D : ndarray, shape (l, m)
    x0 : ndarray, shape (n,)
    """
    n, (N, m), l = A.shape[0], u.shape, C.shape[0]
    S = np.zeros((n, n * m))  # state sensitivity to vec(B) (row-major r, c)
    Ak = np.eye(n)
    reg_b = np.empty((N, l, n * m))
    reg_x = np.empty((N, l, n))
    E = np.kron(np.eye(n), np.ones((1, m)))
    for k in range(N):
        reg_b[k] = C @ S
        reg_x[k] = C @ Ak
        S = A @ S + E * np.tile(u[k], n)
        Ak = A @ Ak
    blocks = [reg_b.reshape(N * l, -1), reg_x.reshape(N * l, -1)]
    if with_d:
        blocks.insert(1, np.einsum("oq,kc->koqc", np.eye(l), u).reshape(N * l, l * m))
    theta, *_ = np.linalg.lstsq(np.hstack(blocks), y.reshape(-1), rcond=None)
    B = theta[: n * m].reshape(n, m)
    D = theta[n * m : n * m + l * m].reshape(l, m) if with_d else np.zeros((l, m))
    return B, D, theta[-n:]


def sipca(
    u: FloatArray,
    y: FloatArray,
    dt: float,
    order: int | None = None,
    cfg: SipcaConfig | None = None,
    with_d: bool = True,
) -> SipcaResult:
    """Identify a discrete state-space model from input/output data by SIPCA.

    Parameters
    ----------
    u : ndarray, shape (N, m)
        Test signal [A].
    y : ndarray, shape (N, l)
        Measured output (e.g. displacement [m]).
    dt : float
        Sample time [s].
    order : int, optional
        Model order; chosen by :func:`select_order` when omitted.
    cfg : SipcaConfig, optional
    with_d : bool
        Estimate a feed-through ``D``.

    Returns
    -------
    SipcaResult
    """
    cfg = SipcaConfig() if cfg is None else cfg
    u, y = np.asarray(u, float), np.asarray(y, float)
    su, sy = u.std(axis=0), y.std(axis=0)
    if np.any(su == 0) or np.any(sy == 0):
        raise ValueError("every input and output channel must vary")
    un, yn = (u - u.mean(0)) / su, (y - y.mean(0)) / sy
    l, m = y.shape[1], u.shape[1]
    U, S = _hankel_svd(un, yn, cfg)
    n_fu = cfg.future * m
    n = select_order(S, n_fu, min(cfg.max_order, cfg.future * l - 1)) if order is None else order
    if not 0 < n < cfg.future * l:
        raise ValueError(f"order must lie in [1, {cfg.future * l - 1}], got {n}")
    G = _observability(U, n, n_fu, cfg.future * l)
    A = cast(FloatArray, np.linalg.lstsq(G[:-l], G[l:], rcond=None)[0])  # numpy stubs: floating[Any]
    C = G[:l]
    B, D, _ = fit_bd(A, C, un, yn, with_d)
    model = DiscreteStateSpace(A, B / su, sy[:, None] * C, sy[:, None] * D / su, dt)
    return SipcaResult(model, S, n, n_fu)


def _real_modal_basis(A: FloatArray) -> tuple[FloatArray, list[slice], NDArray]:
    lam, V = np.linalg.eig(A)
    cols: list[FloatArray] = []
    slices: list[slice] = []
    poles: list[complex] = []
    for i in np.argsort(np.abs(np.log(lam.astype(complex)))):
        if lam[i].imag < -1e-12:
            continue
        start = len(cols)
        if abs(lam[i].imag) <= 1e-12:
            cols.append(V[:, i].real)
        else:
            cols += [V[:, i].real, V[:, i].imag]
        slices.append(slice(start, len(cols)))
        poles.append(lam[i])
    return np.array(cols).T, slices, np.array(poles)


def mode_contributions(model: DiscreteStateSpace) -> tuple[NDArray, FloatArray, list]:
    """Per mode: pole, peak gain of its modal term, and state slice in the real modal form.

    The peak gain is ``σ_max`` of the mode's own transfer matrix at its damped
    frequency, an estimate of its H∞ contribution.

    Returns
    -------
    poles : ndarray, complex, shape (n_modes,)
        One discrete pole per mode (upper half plane).
    gains : ndarray, shape (n_modes,)
        In the unit of ``y`` per unit of ``u``.
    blocks : list of (slice, Ar, Br, Cr)
        Real modal blocks of the model.
    """
    T, slices, poles = _real_modal_basis(model.A)
    Ti = np.linalg.inv(T)
    Ar, Br, Cr = Ti @ model.A @ T, Ti @ model.B, model.C @ T
    gains, blocks = [], []
    for sl, lam in zip(slices, poles, strict=True):
        a, b, c = Ar[sl, sl], Br[sl], Cr[:, sl]
        z = np.exp(1j * np.angle(lam)) if abs(lam.imag) > 1e-12 else 1.0
        H = c @ np.linalg.solve(z * np.eye(a.shape[0]) - a, b)
        gains.append(np.linalg.norm(H, 2))
        blocks.append((sl, a, b, c))
    return poles, np.array(gains), blocks


def _pick_modes(
    fn: FloatArray,
    gains: FloatArray,
    band: tuple[float, float] | None,
    n_modes: int | None,
    known_modes_hz: Sequence[float] | None,
) -> list[int]:
    idx = np.arange(len(fn))
    if band is not None:
        idx = idx[(fn[idx] >= band[0]) & (fn[idx] <= band[1])]
    if known_modes_hz is not None:
        picked: list[int] = []
        for fk in known_modes_hz:
            free = [i for i in idx if i not in picked]
            if free:
                picked.append(int(min(free, key=lambda i: abs(fn[i] - fk))))
        idx = np.array(sorted(picked), int)
    if n_modes is not None:
        idx = np.sort(idx[np.argsort(gains[idx])[::-1][:n_modes]])
    return [int(i) for i in idx]


def reduce_to_modes(
    model: DiscreteStateSpace,
    band: tuple[float, float] | None = None,
    n_modes: int | None = None,
    known_modes_hz: Sequence[float] | None = None,
    residualize: bool = True,
) -> DiscreteStateSpace:
    """Modal truncation of an identified model to the relevant modes.

    Filters apply in order: modes with natural frequency inside ``band`` [Hz]; then, if
    ``known_modes_hz`` is given (the mode list of a physical model), the identified mode
    nearest to each known frequency; then the ``n_modes`` with the largest peak gain
    (see :func:`mode_contributions`).

    Parameters
    ----------
    model : DiscreteStateSpace
    band : (float, float), optional
        Frequency band [Hz].
    n_modes : int, optional
        Number of dominant modes to keep.
    known_modes_hz : sequence of float, optional
        Natural frequencies of a known model [Hz].
    residualize : bool
        Add the static gain of the removed modes to ``D`` so the low-frequency response
        is kept.

    Returns
    -------
    DiscreteStateSpace
        Real block-diagonal modal form of the kept modes.
    """
    poles, gains, blocks = mode_contributions(model)
    fn = np.abs(np.log(poles.astype(complex))) / (2 * np.pi * model.dt)
    keep = _pick_modes(fn, gains, band, n_modes, known_modes_hz)
    if not keep:
        raise ValueError("no mode selected")
    D = model.D.copy()
    if residualize:
        for i in set(range(len(blocks))) - set(keep):
            _, a, b, c = blocks[i]
            D += c @ np.linalg.solve(np.eye(a.shape[0]) - a, b)
    n = sum(blocks[i][1].shape[0] for i in keep)
    A = np.zeros((n, n))
    k = 0
    for i in keep:
        a = blocks[i][1]
        A[k : k + a.shape[0], k : k + a.shape[0]] = a
        k += a.shape[0]
    B = np.vstack([blocks[i][2] for i in keep])
    C = np.hstack([blocks[i][3] for i in keep])
    return DiscreteStateSpace(A, B, C, D, model.dt)
