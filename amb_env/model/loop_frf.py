"""Frequency response of a dense discrete state-space model through its Hessenberg form.

``H(z) = C (z I - A)^{-1} B + D`` on many frequencies costs one dense LU per frequency
(``n^3 / 3`` complex operations) when solved directly. With the orthogonal similarity
``A = Q H_A Q^T``, ``H_A`` upper Hessenberg (one LAPACK ``gehrd``, once),

.. math::

    H(z) = (C Q)\\,(z I - H_A)^{-1} (Q^T B) + D,

and ``z I - H_A`` is again upper Hessenberg: Gaussian elimination with partial pivoting
only ever compares and combines two adjacent rows, so each frequency costs ``O(n^2)``
(Laub 1981, "Efficient multivariable frequency response computations", IEEE TAC 26(2)).
The elimination is backward stable like a dense LU with partial pivoting; the result
agrees with a direct solve to rounding (``tests/test_loop_frf.py``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numba import njit

__all__ = ["state_space_frf"]


@njit(cache=True, nogil=True)
def _eliminate(M: np.ndarray, X: np.ndarray) -> None:
    """Reduce the upper Hessenberg ``M`` to upper triangular in place, applying the same row
    operations to ``X`` (Gaussian elimination, partial pivoting between adjacent rows)."""
    n, m = X.shape
    for k in range(n - 1):  # the one subdiagonal entry of column k
        if abs(M[k + 1, k]) > abs(M[k, k]):
            for j in range(k, n):
                M[k, j], M[k + 1, j] = M[k + 1, j], M[k, j]
            for j in range(m):
                X[k, j], X[k + 1, j] = X[k + 1, j], X[k, j]
        if M[k, k] == 0:
            continue  # a singular pencil: the back substitution yields inf / nan
        g = M[k + 1, k] / M[k, k]
        for j in range(k + 1, n):
            M[k + 1, j] -= g * M[k, j]
        for j in range(m):
            X[k + 1, j] -= g * X[k, j]


@njit(cache=True, nogil=True)
def _back_substitute(M: np.ndarray, X: np.ndarray) -> None:
    """``X <- M^-1 X`` for upper triangular ``M``, in place."""
    n, m = X.shape
    for i in range(n - 1, -1, -1):  # row i from the rows below it (contiguous in the right-hand sides)
        for c in range(i + 1, n):
            mic = M[i, c]
            for j in range(m):
                X[i, j] -= mic * X[c, j]
        d = M[i, i]
        for j in range(m):
            X[i, j] /= d


@njit(cache=True, nogil=True)
def _hessenberg_solve(Hs: np.ndarray, R: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``X[k] = (z[k] I - Hs)^{-1} R`` for upper Hessenberg ``Hs`` (n, n) and ``R`` (n, m)."""
    n, m = R.shape
    out = np.empty((z.size, n, m), dtype=np.complex128)
    for f in range(z.size):
        M = (-Hs).astype(np.complex128)
        for i in range(n):
            M[i, i] += z[f]
        X = R.copy()
        _eliminate(M, X)
        _back_substitute(M, X)
        out[f] = X
    return out


def state_space_frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``C (z I - A)^{-1} B + D`` at every complex ``z``, shape (len(z), n_out, n_in).

    Parameters
    ----------
    A, B, C, D : ndarray, shapes (n, n), (n, n_in), (n_out, n), (n_out, n_in), float
        A real state-space model.
    z : ndarray, shape (n_f,), complex
        Evaluation points, e.g. ``exp(j 2 pi f dt)`` for a discrete model.
    """
    A, B, C, D = (np.asarray(x, dtype=float) for x in (A, B, C, D))
    Hs, Q = scipy.linalg.hessenberg(A, calc_q=True)
    X = _hessenberg_solve(np.ascontiguousarray(Hs), np.ascontiguousarray(Q.T @ B, dtype=np.complex128),
                          np.ascontiguousarray(np.asarray(z, dtype=np.complex128).ravel()))
    return (C @ Q) @ X + D
