"""numba kernel of :meth:`detectors.synchronous.SynchronousBank.step` after the transforms.

Given one block's spectrum on the excited bins ``X``, its Goertzel spectrum ``G`` and its
harmonic projections ``Z = S^T y`` (computed by numpy's FFT and BLAS), the kernel does,
run by run, what :meth:`~detectors.synchronous.SynchronousBank.push` and
:meth:`~detectors.synchronous.SynchronousBank.residual_std` do with some thirty small
numpy operations per batch: the ring buffer of the synchronous average, the harmonic
least-squares correction, the balanced residual std of every bank model and the transfer
factors. Same formulas, in a different summation order: the two agree to rounding
(``tests/test_detectors_synchronous.py`` checks 1e-12 relative against the numpy path).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def bank_step(runs, X, G, Z, count, sum_X, sum_G, hist_X, hist_G, hist_Z, ls_run, A, Bc, Fc, Fgc,
              W_bins, WYhat, weights, U_sig, std_out, tf_out):
    """One block of ``runs``; writes ``std_out`` (runs, models, 4) [m] and ``tf_out``
    (runs, n_freq, 4) [m/A] and advances the per-run state in place.

    Shapes (``R`` bank runs, ``n`` = len(runs), ``K`` window, ``m`` = 2 x harmonics,
    ``nb`` bins, ``nf`` Goertzel frequencies): ``X`` (n, nb, 4) c, ``G`` (n, nf, 4) c,
    ``Z`` (n, m, 4) f; ``sum_X`` (R, nb, 4) c, ``hist_X`` (R, K, nb, 4) c, likewise
    ``_G``; ``hist_Z`` (R, K, m, 4); ``A`` (R, K, K, m, m); ``Bc`` (R, K, m, 2 nb);
    ``Fc`` (R, K, 2 nb, m); ``Fgc`` (R, K, 2 nf, m); ``W_bins`` (nb, 4); ``WYhat``
    (models, nb, 4) c; ``weights`` (R, nb); ``U_sig`` (nf, 4) c.
    """
    K = hist_X.shape[1]
    nb, nf, m = X.shape[1], G.shape[1], hist_Z.shape[2]
    n_models = WYhat.shape[0]
    xa = np.empty((nb, 4), np.complex128)
    ga = np.empty((nf, 4), np.complex128)
    theta = np.empty((m, 4))
    for j in range(runs.size):
        r = runs[j]
        slot = count[r] % K
        sum_X[r] += X[j] - hist_X[r, slot]
        sum_G[r] += G[j] - hist_G[r, slot]
        hist_X[r, slot] = X[j]
        hist_G[r, slot] = G[j]
        count[r] += 1
        k = min(count[r], K)
        xa[:] = sum_X[r] / k
        ga[:] = sum_G[r] / k
        if ls_run[r]:
            hist_Z[r, slot] = Z[j]
            _correct_run(r, k, count[r], K, nb, m, hist_Z, A, Bc, Fc, Fgc, xa, ga, theta)
        for i in range(n_models):
            for a in range(4):
                acc = 0.0
                for f in range(nb):
                    d = W_bins[f, a] * xa[f, a] - WYhat[i, f, a]
                    acc += (d.real * d.real + d.imag * d.imag) * weights[r, f]
                std_out[j, i, a] = np.sqrt(acc)
        for f in range(nf):
            for a in range(4):
                tf_out[j, f, a] = ga[f, a] / U_sig[f, a]


@numba.njit(cache=True, nogil=True)
def _correct_run(r, k, count, K, nb, m, hist_Z, A, Bc, Fc, Fgc, xa, ga, theta):
    """Harmonic LS correction of one run's averages ``xa``, ``ga`` in place
    (:meth:`detectors.synchronous.SynchronousBank._correct`): the fit ``theta`` of the
    window fill ``k``, then the fitted harmonics' spectra are subtracted."""
    theta[:] = 0.0
    for slot in range(K):
        Ak = A[r, k - 1, (count - 1 - slot) % K]  # lag of the slot: newest block 0
        for p in range(m):
            for q in range(m):
                if Ak[p, q] != 0.0:
                    for a in range(4):
                        theta[p, a] += Ak[p, q] * hist_Z[r, slot, q, a]
    B = Bc[r, k - 1]
    for p in range(m):
        for f in range(nb):
            for a in range(4):
                theta[p, a] += B[p, f] * xa[f, a].real + B[p, nb + f] * xa[f, a].imag
    _subtract(xa, Fc[r, k - 1], theta)
    _subtract(ga, Fgc[r, k - 1], theta)


@numba.njit(cache=True, nogil=True)
def _subtract(spec, F, theta):
    """``spec[f] -= (F[f] + j F[n + f]) @ theta`` for the ``n`` rows of ``spec``."""
    n, m = spec.shape[0], theta.shape[0]
    for f in range(n):
        for a in range(4):
            cr, ci = 0.0, 0.0
            for p in range(m):
                cr += F[f, p] * theta[p, a]
                ci += F[n + f, p] * theta[p, a]
            spec[f, a] -= complex(cr, ci)
