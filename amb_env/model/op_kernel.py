"""numba assembly of a first-order operating-point model with one re-diagonalised cluster.

:meth:`OperatingSensitivity.at <amb_env.model.op_linear.OperatingSensitivity.at>` adds the
first-order step to the kept modes outside the cluster and puts the cluster's modes, from
the real eigen-decomposition ``M R = R diag(wr + j wi)`` of its block (LAPACK ``dgeev``),
beside them. In numpy that is some thirty small array operations per model, each with its
own call overhead, for a few microseconds of arithmetic; here it is one compiled call. The
arithmetic is the numpy path's, operation by operation (``tests/test_op_sensitivity.py``
compares the two).

The cluster's kept modes follow :meth:`ModeCluster.at <amb_env.model.op_clusters.ModeCluster.at>`:
LAPACK's real form stores a pair as ``R[:, j] +- 1j R[:, j + 1]`` (the member with
``Im > 0`` first), so its kept row of ``T^-1`` is ``(Rinv[j] - 1j Rinv[j + 1]) / 2`` and its
kept column of ``T``, doubled for the folded storage, ``2 (R[:, j] + 1j R[:, j + 1])``; a
real mode's are ``Rinv[j]`` and ``R[:, j]``.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def assemble(lam0: np.ndarray, Bm0: np.ndarray, Cm0: np.ndarray, Vm0: np.ndarray, Wm0: np.ndarray,
             step: np.ndarray, offsets: np.ndarray, rest: np.ndarray, wr: np.ndarray, wi: np.ndarray,
             left: np.ndarray, right: np.ndarray, n_in: int, n_out: int):
    """The model's ``lam, Bm, Cm, Vm, Wm`` (folded storage) at one operating point.

    Parameters
    ----------
    lam0, Bm0, Cm0, Vm0, Wm0 : ndarray, complex
        The base model's modal data, shapes (n,), (n, n_in), (n_out, n), (n_phys, n), (n, n_phys).
    step : ndarray, shape (K,), complex
        ``d @ fused``: the first-order change of all five, flattened side by side.
    offsets : ndarray, shape (5,), int64
        Start of each of the five in ``step``.
    rest : ndarray of int64
        Kept modes of the base outside the cluster.
    wr, wi : ndarray, shape (m,), float
        The cluster block's eigenvalues (LAPACK's real form).
    left : ndarray, shape (m, n_in + n_phys), float
        ``R^-1 [Bt | W]``.
    right : ndarray, shape (n_out + n_phys, m), float
        ``[Ct ; V] R``.
    n_in, n_out : int
        Inputs and outputs.
    """
    n_phys, m = Vm0.shape[0], wr.size
    size = rest.size + int(np.sum(wi >= 0))
    lam = np.empty(size, np.complex128)
    Bm = np.empty((size, n_in), np.complex128)
    Cm = np.empty((n_out, size), np.complex128)
    Vm = np.empty((n_phys, size), np.complex128)
    Wm = np.empty((size, n_phys), np.complex128)
    _rest_modes(lam0, Bm0, Cm0, Vm0, Wm0, step, offsets, rest, lam, Bm, Cm, Vm, Wm)
    a = rest.size
    for j in range(m):
        if wi[j] >= 0:
            _cluster_mode(j, min(j + 1, m - 1), wr, wi, left, right, n_in, n_out, a, lam, Bm, Cm, Vm, Wm)
            a += 1
    return lam, Bm, Cm, Vm, Wm


@njit(cache=True, nogil=True)
def _rest_modes(lam0, Bm0, Cm0, Vm0, Wm0, step, offsets, rest, lam, Bm, Cm, Vm, Wm) -> None:
    """The first-order kept modes outside the cluster into the first ``rest.size`` modes."""
    n, n_in, n_out, n_phys = lam0.size, Bm0.shape[1], Cm0.shape[0], Vm0.shape[0]
    o_lam, o_B, o_C, o_V, o_W = offsets[0], offsets[1], offsets[2], offsets[3], offsets[4]
    for a in range(rest.size):
        i = rest[a]
        z = lam0[i] + step[o_lam + i]
        lam[a] = z if lam0[i].imag != 0 else complex(z.real, 0.0)  # a real mode stays real
        for c in range(n_in):
            Bm[a, c] = Bm0[i, c] + step[o_B + i * n_in + c]
        for r in range(n_out):
            Cm[r, a] = Cm0[r, i] + step[o_C + r * n + i]
        for p in range(n_phys):
            Vm[p, a] = Vm0[p, i] + step[o_V + p * n + i]
            Wm[a, p] = Wm0[i, p] + step[o_W + i * n_phys + p]


@njit(cache=True, nogil=True)
def _cluster_mode(j, nxt, wr, wi, left, right, n_in, n_out, a, lam, Bm, Cm, Vm, Wm) -> None:
    """Cluster mode ``j`` (a pair's member with ``Im > 0``, partner ``nxt``, or a real mode) into mode ``a``."""
    n_phys = Vm.shape[0]
    if wi[j] > 0:
        lam[a] = complex(wr[j], wi[j])
        for c in range(n_in + n_phys):
            z = complex(left[j, c], -left[nxt, c]) * 0.5
            if c < n_in:
                Bm[a, c] = z
            else:
                Wm[a, c - n_in] = z
        for r in range(n_out + n_phys):
            z = complex(right[r, j], right[r, nxt]) * 2.0
            if r < n_out:
                Cm[r, a] = z
            else:
                Vm[r - n_out, a] = z
    else:
        lam[a] = complex(wr[j], 0.0)
        for c in range(n_in + n_phys):
            if c < n_in:
                Bm[a, c] = left[j, c]
            else:
                Wm[a, c - n_in] = left[j, c]
        for r in range(n_out + n_phys):
            if r < n_out:
                Cm[r, a] = right[r, j]
            else:
                Vm[r - n_out, a] = right[r, j]
