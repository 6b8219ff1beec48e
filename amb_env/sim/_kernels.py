"""numba kernels for the modal simulator (:mod:`amb_env.sim.simulator`).

The kernels work on a split real layout: a complex modal quantity of ``n`` modes is
stored as ``n`` real parts followed by ``n`` imaginary parts, so that the input
projection ``u @ [Re(Bm).T | Im(Bm).T]`` is one real BLAS call and the recursion is a
contiguous, vectorisable loop over modes.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def modal_scan_inplace(
    w: np.ndarray,
    lam_re: np.ndarray,
    lam_im: np.ndarray,
    n_act: np.ndarray,
    x_re: np.ndarray,
    x_im: np.ndarray,
) -> None:
    """Run the diagonal recursion over one block, in place.

    For every run ``r`` and mode ``m < n_act[r]``, with ``b[k] = w[r, k, m] + j w[r, k,
    n + m]`` on entry, computes ``xi[k+1] = lam[m] xi[k] + b[k]`` and overwrites ``w``
    with the state *before* the update, ``xi[k]``, so that on exit ``w`` holds the state
    trajectory that the output projection needs. Modes ``m >= n_act[r]`` are padding and
    are left untouched (their ``b`` must be zero).

    Parameters
    ----------
    w : ndarray, shape (runs, N, 2 n + extra), float64
        On entry the projected input ``Bm u[k]`` in split layout, on exit ``xi[k]``.
        Trailing ``extra`` columns (the simulator keeps ``u`` there) are not touched.
    lam_re, lam_im : ndarray, shape (runs, n), float64
        Real and imaginary parts of each run's discrete eigenvalues [-].
    n_act : ndarray, shape (runs,), int64
        Number of active (non-padding) modes per run.
    x_re, x_im : ndarray, shape (runs, n), float64
        Modal state at the start of the block, updated to the state after the block.
    """
    runs, n_samp = w.shape[:2]
    n = lam_re.shape[1]
    for r in range(runs):
        na = n_act[r]
        lr = lam_re[r, :na].copy()
        li = lam_im[r, :na].copy()
        xr = x_re[r, :na].copy()
        xi = x_im[r, :na].copy()
        for k in range(n_samp):
            wr = w[r, k, :na]
            wi = w[r, k, n : n + na]
            for m in range(na):
                br = wr[m]
                bi = wi[m]
                a = xr[m]
                b = xi[m]
                wr[m] = a
                wi[m] = b
                xr[m] = lr[m] * a - li[m] * b + br
                xi[m] = lr[m] * b + li[m] * a + bi
        x_re[r, :na] = xr
        x_im[r, :na] = xi
