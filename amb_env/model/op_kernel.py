"""numba assembly of a first-order operating-point model with one re-diagonalised cluster.

:meth:`OperatingSensitivity.at <amb_env.model.op_linear.OperatingSensitivity.at>` adds the
first-order step to the kept modes outside the cluster (:func:`assemble`) and puts the
cluster's modes beside them (:func:`cluster_modes`). The cluster's block ``M = A + sum_j d_j
P_j`` is block diagonal (its near-degenerate groups of 2-6 modes), so each diagonal block is
diagonalised on its own by LAPACK's real solver ``dgeev``, taken from scipy's Cython LAPACK
and passed to the kernel as an argument (a function pointer compiled into the kernel would
keep numba from caching it). In numpy the same is some thirty small array operations per
model, each with its own call overhead, for a few microseconds of arithmetic; here it is two
compiled calls. :meth:`ModeCluster.at <amb_env.model.op_clusters.ModeCluster.at>` and
``OperatingSensitivity._modes`` are the numpy reference, block for block and operation for
operation (``tests/test_op_sensitivity.py`` compares the two).

LAPACK's real form stores a pair as ``R[:, j] +- 1j R[:, j + 1]`` (the member with ``Im > 0``
first, exact conjugates; a real mode has ``wi = 0`` exactly), so the pair's kept row of
``T^-1`` is ``(Rinv[j] - 1j Rinv[j + 1]) / 2`` and its kept column of ``T``, doubled for the
folded storage, ``2 (R[:, j] + 1j R[:, j + 1])``; a real mode's are ``Rinv[j]`` and ``R[:, j]``.
"""

from __future__ import annotations

import ctypes

import numpy as np
from numba import njit
from numba.extending import get_cython_function_address

_P = ctypes.c_void_p
#: LAPACK's ``dgeev`` (scipy's Cython LAPACK), passed to the kernels as an argument so that they stay cacheable.
DGEEV = ctypes.CFUNCTYPE(None, *([_P] * 14))(get_cython_function_address("scipy.linalg.cython_lapack", "dgeev"))


@njit(cache=True, nogil=True)
def _geev(geev, a: np.ndarray):
    """Real eigen-decomposition of the square ``a``: ``wr, wi, R`` as scipy's ``dgeev`` returns them."""
    n = a.shape[0]
    at = np.asfortranarray(a.copy())
    jobvl, jobvr = np.array([ord("N")], np.int8), np.array([ord("V")], np.int8)
    nn, one = np.array([n], np.int32), np.array([1], np.int32)
    wr, wi, vl = np.empty(n), np.empty(n), np.empty(1)
    vr = np.asfortranarray(np.empty((n, n)))
    lwork = np.array([max(1, 8 * n)], np.int32)
    work, info = np.empty(max(1, 8 * n)), np.zeros(1, np.int32)
    geev(jobvl.ctypes, jobvr.ctypes, nn.ctypes, at.ctypes, nn.ctypes, wr.ctypes, wi.ctypes, vl.ctypes, one.ctypes,
         vr.ctypes, nn.ctypes, work.ctypes, lwork.ctypes, info.ctypes)
    return wr, wi, vr, info[0]


@njit(cache=True, nogil=True)
def cluster_modes(geev, M: np.ndarray, BW: np.ndarray, CV: np.ndarray, bidx: np.ndarray, bptr: np.ndarray,
                  n_in: int, n_out: int):
    """The kept modes of a block-diagonal cluster, block by block (see the module docstring).

    ``M`` (m, m) is block diagonal with blocks ``bidx[bptr[b]:bptr[b + 1]]``; ``BW`` (m, q) and
    ``CV`` (p, m) are ``[Bt | W]`` and ``[Ct ; V]``. Returns ``lam`` (k,), the kept rows of
    ``T^-1 [Bt | W]`` (k, q) and the kept, doubled columns of ``[Ct ; V] T`` (p, k), or
    ``info > 0`` of the first block LAPACK did not converge on (then the arrays are empty).
    """
    q, p = BW.shape[1], CV.shape[0]
    lam = np.empty(M.shape[0], np.complex128)
    left = np.empty((M.shape[0], q), np.complex128)
    right = np.empty((p, M.shape[0]), np.complex128)
    k = 0
    for b in range(bptr.size - 1):
        idx = bidx[bptr[b] : bptr[b + 1]]
        s = idx.size
        blk = np.empty((s, s))
        for i in range(s):
            for j in range(s):
                blk[i, j] = M[idx[i], idx[j]]
        wr, wi, R, info = _geev(geev, blk)
        if info != 0:
            return lam[:0], left[:0], right[:, :0], info
        rows, cols = np.empty((s, q)), np.empty((p, s))
        for i in range(s):
            rows[i] = BW[idx[i]]
            cols[:, i] = CV[:, idx[i]]
        Lb = np.linalg.solve(np.ascontiguousarray(R), rows)  # R^-1 [Bt | W] on the block's rows
        Rb = cols @ np.ascontiguousarray(R)  # [Ct ; V] R on its columns
        for j in range(s):
            if wi[j] < 0:
                continue
            nxt = min(j + 1, s - 1)
            pair = wi[j] > 0
            lam[k] = complex(wr[j], wi[j] if pair else 0.0)
            for c in range(q):
                left[k, c] = complex(Lb[j, c], -Lb[nxt, c]) * 0.5 if pair else complex(Lb[j, c], 0.0)
            for r in range(p):
                right[r, k] = complex(Rb[r, j], Rb[r, nxt]) * 2.0 if pair else complex(Rb[r, j], 0.0)
            k += 1
    return lam[:k], left[:k], right[:, :k], 0


@njit(cache=True, nogil=True)
def assemble(lam0: np.ndarray, Bm0: np.ndarray, Cm0: np.ndarray, Vm0: np.ndarray, Wm0: np.ndarray,
             step: np.ndarray, offsets: np.ndarray, rest: np.ndarray, lam_c: np.ndarray, left_c: np.ndarray,
             right_c: np.ndarray, n_in: int, n_out: int):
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
    lam_c, left_c, right_c : ndarray, complex
        The cluster's kept modes (:func:`cluster_modes`): eigenvalues (k,), rows ``[Bm | Wm]``
        (k, n_in + n_phys) and columns ``[Cm ; Vm]`` (n_out + n_phys, k).
    n_in, n_out : int
        Inputs and outputs.
    """
    n_phys = Vm0.shape[0]
    size = rest.size + lam_c.size
    lam = np.empty(size, np.complex128)
    Bm = np.empty((size, n_in), np.complex128)
    Cm = np.empty((n_out, size), np.complex128)
    Vm = np.empty((n_phys, size), np.complex128)
    Wm = np.empty((size, n_phys), np.complex128)
    _rest_modes(lam0, Bm0, Cm0, Vm0, Wm0, step, offsets, rest, lam, Bm, Cm, Vm, Wm)
    r0 = rest.size
    for j in range(lam_c.size):
        lam[r0 + j] = lam_c[j]
        Bm[r0 + j] = left_c[j, :n_in]
        Wm[r0 + j] = left_c[j, n_in:]
        Cm[:, r0 + j] = right_c[:n_out, j]
        Vm[:, r0 + j] = right_c[n_out:, j]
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
