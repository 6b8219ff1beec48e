"""Test oracles and synthetic models (not used by the package itself).

* :func:`simulate_reference`: the per-sample numpy loop of a modal model;
* :func:`simulate_dlsim`: the same through ``scipy.signal.dlsim`` (independent code);
* :func:`modal_from_physical`, :func:`random_modal_model`: modal models from physical
  state-space matrices, and random stable ones, for the simulator's tests and benchmarks.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.signal

from amb_env.model.modal import DiscreteModalModel

__all__ = ["modal_from_physical", "random_modal_model", "simulate_dlsim", "simulate_reference"]


def simulate_reference(
    model: DiscreteModalModel, u: np.ndarray, xi0: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Plain numpy per-sample simulation of one run (the test oracle).

    Parameters
    ----------
    model : DiscreteModalModel
        Plant.
    u : ndarray, shape (N, n_in), float
        Inputs.
    xi0 : ndarray, shape (n,), complex, optional
        Initial modal state; zero by default.

    Returns
    -------
    y : ndarray, shape (N, n_out), float64
        Outputs.
    xi : ndarray, shape (n,), complex128
        Modal state after the last sample.
    """
    u = np.asarray(u, dtype=float)
    xi = np.zeros(model.lam.size, complex) if xi0 is None else np.array(xi0, dtype=complex)
    y = np.empty((u.shape[0], model.Cm.shape[0]))
    for k in range(u.shape[0]):
        y[k] = (model.Cm @ xi).real + model.D @ u[k]
        xi = model.lam * xi + model.Bm @ u[k]
    return y, xi


def simulate_dlsim(
    model: DiscreteModalModel, u: np.ndarray, xi0: np.ndarray | None = None
) -> np.ndarray:
    """Cross-check: :func:`simulate_reference` through ``to_real_ss()`` and ``dlsim``.

    Same parameters as :func:`simulate_reference`; returns only ``y``, shape (N, n_out).
    """
    A, B, C, D = model.to_real_ss()
    x0 = None  # real state of to_real_ss: [Re, Im] per pair, [Re] per real mode
    if xi0 is not None:
        xi0 = np.asarray(xi0, dtype=complex)
        x0 = np.column_stack([xi0.real, xi0.imag])[
            np.column_stack([np.ones_like(model.is_pair), model.is_pair])
        ]
    _, y, _ = scipy.signal.dlsim((A, B, C, D, model.dt), np.asarray(u, dtype=float), x0=x0)
    return np.asarray(y).reshape(len(u), -1)


def modal_from_physical(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    dt: float,
    n_keep: int | None = None,
) -> DiscreteModalModel:
    """Fold a real discrete system into :class:`DiscreteModalModel` form.

    Keeps the ``n_keep`` slowest (largest ``|lam|``) stored modes, one per real mode or
    conjugate pair; ``D`` is taken as is (no residual correction of truncated modes).

    Parameters
    ----------
    A, B, C, D : ndarray
        Real discrete system, ``A`` shape (n_phys, n_phys), ``x_phys`` as state.
    dt : float
        Sample time [s].
    n_keep : int, optional
        Number of stored modes to keep; all by default.
    """
    lam, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    tol = 1e-12 * max(1.0, float(np.max(np.abs(lam))))
    stored = np.flatnonzero(lam.imag >= -tol)
    stored = stored[np.argsort(-np.abs(lam[stored]), kind="stable")][:n_keep]
    pair = lam[stored].imag > tol
    lam_m = np.where(pair, lam[stored], lam[stored].real + 0j)
    Vm = V[:, stored] * np.where(pair, 2.0, 1.0)
    Vm[:, ~pair] = Vm[:, ~pair].real
    Wm = W[stored]
    Wm[~pair] = Wm[~pair].real
    meta = {"source": "modal_from_physical", "A_phys": A, "B_phys": B, "C_phys": C}
    return DiscreteModalModel(lam_m, Wm @ B, C @ Vm, np.asarray(D, float), Vm, Wm, dt, meta=meta)


def random_modal_model(
    rng: np.random.Generator,
    n_pairs: int = 22,
    n_real: int = 0,
    n_in: int = 10,
    n_out: int = 8,
    n_extra: int = 0,
    dt: float = 1e-4,
) -> DiscreteModalModel:
    """Random stable :class:`DiscreteModalModel` for tests and benchmarks.

    ``n_pairs`` lightly damped pairs (``|lam|`` in 0.95..0.9999, 1 Hz..4 kHz at
    ``dt = 1e-4`` s), ``n_real`` real modes in 0.5..0.99 and ``n_extra`` fast real modes
    (``|lam| < 0.3``), mixed by a random well-conditioned real basis of
    ``2 n_pairs + n_real + n_extra`` physical states. The fast modes are truncated; the
    physical ``A, B, C`` are kept in ``meta`` (``A_phys``, ...) for building variants.
    """
    rad = rng.uniform(0.95, 0.9999, n_pairs)
    ang = 2 * np.pi * dt * np.exp(rng.uniform(0.0, np.log(4000.0), n_pairs))
    cs, sn = rad * np.cos(ang), rad * np.sin(ang)
    blocks = [np.array([[c, -s], [s, c]]) for c, s in zip(cs, sn, strict=True)]
    diag = np.concatenate([rng.uniform(0.5, 0.99, n_real), rng.uniform(-0.3, 0.3, n_extra)])
    n_phys = 2 * n_pairs + diag.size
    S = np.eye(n_phys) + rng.standard_normal((n_phys, n_phys)) / (2.0 * np.sqrt(n_phys))
    A = S @ scipy.linalg.block_diag(*blocks, np.diag(diag)) @ np.linalg.inv(S)
    B = rng.standard_normal((n_phys, n_in))
    C = rng.standard_normal((n_out, n_phys))
    D = 0.1 * rng.standard_normal((n_out, n_in))
    return modal_from_physical(A, B, C, D, dt, n_keep=n_pairs + n_real)
