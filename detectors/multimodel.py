"""Multi-model bank (paper Fig. 8): one model per system state, run beside the plant.

Each model ``i`` (reference, dry_run, wear, loose_nut, ...) is driven by the known test
signal ``u`` only; its residual is ``e_i = W(y − ŷ_i)`` with the optional balancing
filter ``W`` (:mod:`detectors.balancing`), and the feature is the standard deviation of
``e_i`` over a window. The model that matches the plant gives the smallest feature.

Simulation: every model is put in complex diagonal (modal) form once; per block the
input projection ``u @ B̃ᵀ`` and the output ``Re(Z C̃)`` are matrix products and only the
first-order recursion ``z[k+1] = λ z[k] + (B̃u)[k]`` runs per sample, in numba. One of
each conjugate pair is kept (its output doubled), so the cost is ``n/2`` complex
multiply-adds per sample and model. States are carried across blocks.

Fast path (:class:`PeriodicBank`): if the test signal is periodic with the block
length ``N`` and every block starts at the same phase, the models' steady-state outputs
are periodic as well and, by linearity, ``W(y − ŷ_i) = W(y) − W(ŷ_i)``. ``W(ŷ_i)`` is
computed once, exactly, on the DFT grid (``Ŷ[k] = W(f_k) H_i(f_k) U[k]``), so a block
costs one 4-channel filter of ``y`` and a subtraction. Assumptions: exact periodicity,
stable models whose own transients have decayed; the plant's transients are not
assumed away and show up in the residual, as they should.
"""

from __future__ import annotations

from collections.abc import Mapping

import numba
import numpy as np
from numpy.typing import NDArray

from detectors.balancing import BalancingFilter
from detectors.defaults import BLOCK
from detectors.statespace import DiscreteStateSpace

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@numba.njit(cache=True)
def _modal_recursion(lam, drive, z0):  # pragma: no cover
    runs, n, m = drive.shape
    out = np.empty_like(drive)
    z = z0.copy()
    for r in range(runs):
        for k in range(n):
            for i in range(m):
                out[r, k, i] = z[r, i]
                z[r, i] = lam[i] * z[r, i] + drive[r, k, i]
    return out, z


def _complex_modal(model: DiscreteStateSpace) -> tuple[ComplexArray, ComplexArray, ComplexArray]:
    lam, T = np.linalg.eig(model.A)
    keep = lam.imag >= -1e-12 * np.abs(lam)
    Bm = np.linalg.solve(T, model.B.astype(complex))[keep]
    Cm = (model.C @ T)[:, keep] * np.where(np.abs(lam[keep].imag) > 1e-12 * np.abs(lam[keep]), 2, 1)
    if np.any(np.abs(lam) >= 1):
        raise ValueError("bank models must be stable")
    return lam[keep], Bm, Cm


def window_std(residual: FloatArray, window: int) -> FloatArray:
    """Standard deviation over the last ``window`` samples.

    Parameters
    ----------
    residual : ndarray, shape (..., N, n_ax)
    window : int
        Window length [samples], ``≤ N``.

    Returns
    -------
    ndarray, shape (..., n_ax)
        In the unit of the residual.
    """
    return residual[..., -window:, :].std(axis=-2)


def residual_power(log_std: FloatArray, n_models: int, scale_m: float = 1e-6) -> FloatArray:
    """Balanced residual power per model, summed over the axes, from ``log`` std features.

    The classifier feature of the multi-model method. Why power and not ``log`` std: the
    residual of model ``i`` is ``e_i = d_i + n`` with the model's deterministic
    difference to the plant ``d_i = W (H − H_i) U`` and the same noise ``n`` for every
    model, so ``‖e_i‖² = ‖d_i‖² + 2 Re⟨d_i, n⟩ + ‖n‖²``: the noise power ``‖n‖²`` is one
    common term and the model differences are *linear* in the noise (``‖e_i‖² − ‖e_j‖²``
    is, for white ``n``, the log-likelihood ratio of models ``i`` and ``j``). A
    covariance ellipsoid captures such a common term exactly; on the ``log`` scale
    ``log‖e_i‖ − log‖e_j‖`` depends on ``‖n‖²`` non-linearly and the common noise
    leaks into every model difference (measured separations: ``docs/benchmarks.md``).
    Summing over the axes gives one feature per model, so the confidence regions are 4-
    instead of 16-dimensional and smaller at the same level.

    Parameters
    ----------
    log_std : ndarray, shape (n_blocks, n_models · n_ax)
        ``log`` of the balanced residual std per model and axis, model-major (as
        :func:`detectors.training.synchronous_features`) [log m].
    n_models : int
        Number of bank models.
    scale_m : float
        Unit of the std [m]; the result is in ``scale_m²`` (default µm²).

    Returns
    -------
    ndarray, shape (n_blocks, n_models)
        ``Σ_a std_{i,a}²`` per block and model [scale_m²] (balanced units).
    """
    x = np.atleast_2d(np.asarray(log_std, float))
    if x.shape[1] % n_models:
        raise ValueError(f"{x.shape[1]} features are not a multiple of {n_models} models")
    p = np.exp(2.0 * (x - np.log(scale_m)))
    return p.reshape(len(x), n_models, -1).sum(axis=2)


class ModelBank:
    """Bank of discrete models simulated block by block beside the plant.

    Parameters
    ----------
    models : mapping str → DiscreteStateSpace
        One model per state, all with the same inputs (test signal [A]) and outputs
        (displacement [m]) and sample time.
    balancing : BalancingFilter, optional
        Filter applied to the residuals.
    window : int
        Feature window [samples]; default one block (500).
    n_runs : int
        Number of parallel runs (batched input ``(runs, N, n_ax)``).
    """

    def __init__(
        self,
        models: Mapping[str, DiscreteStateSpace],
        balancing: BalancingFilter | None = None,
        window: int = BLOCK,
        n_runs: int = 1,
    ) -> None:
        if not models:
            raise ValueError("need at least one model")
        self.names = tuple(models)
        parts = [_complex_modal(m) for m in models.values()]
        self._lam = np.concatenate([p[0] for p in parts])
        self._B = np.vstack([p[1] for p in parts])  # (n_tot, n_in)
        n_out = parts[0][2].shape[0]
        self._C = np.zeros((len(self._lam), len(parts) * n_out), complex)
        k = 0
        for i, p in enumerate(parts):
            self._C[k : k + len(p[0]), i * n_out : (i + 1) * n_out] = p[2].T
            k += len(p[0])
        self._D = np.hstack([m.D.T for m in models.values()])  # (n_in, n_models*n_out)
        self.n_out, self.window, self.n_runs, self.balancing = n_out, window, n_runs, balancing
        self.reset()

    @property
    def n_models(self) -> int:
        """Number of models."""
        return len(self.names)

    def reset(self) -> None:
        """Zero all model and filter states and the feature buffer."""
        self._z = np.zeros((self.n_runs, len(self._lam)), complex)
        self._zi: FloatArray | None = None
        self._buf = np.zeros((self.n_runs, self.n_models, 0, self.n_out))

    def predict(self, u_block: FloatArray) -> FloatArray:
        """Advance the models by one block; outputs ``ŷ`` (runs, N, n_models, n_out) [m]."""
        drive = np.ascontiguousarray(u_block @ self._B.T)
        Z, self._z = _modal_recursion(self._lam, drive, self._z)
        y = (Z @ self._C).real + u_block @ self._D
        return y.reshape(*u_block.shape[:2], self.n_models, self.n_out)

    def step(self, u_block: FloatArray, y_block: FloatArray) -> FloatArray:
        """Residuals of one block.

        Parameters
        ----------
        u_block : ndarray, shape (N, n_in) or (runs, N, n_in)
            Test signal [A].
        y_block : ndarray, shape (N, n_out) or (runs, N, n_out)
            Plant displacement [m].

        Returns
        -------
        ndarray, shape (n_models, N, n_out) or (runs, n_models, N, n_out)
            ``W(y − ŷ_i)`` [m] (unfiltered without a balancing filter).
        """
        single = u_block.ndim == 2
        u3 = u_block[None] if single else u_block
        y3 = y_block[None] if single else y_block
        if u3.shape[0] != self.n_runs:
            raise ValueError(f"bank built for {self.n_runs} runs, got {u3.shape[0]}")
        res = np.moveaxis(y3[:, :, None, :] - self.predict(u3), 2, 1)
        if self.balancing is not None:
            res, self._zi = self.balancing.apply(res, self._zi)
        self._buf = np.concatenate([self._buf, res], axis=2)[:, :, -self.window :]
        return res[0] if single else res

    def features(self, per_axis: bool = True) -> FloatArray:
        """Standard deviation of each model's residual over the last ``window`` samples.

        Returns
        -------
        ndarray
            ``(n_models, n_out)`` per axis, or ``(n_models,)`` as the RMS over axes;
            a leading ``runs`` axis when ``n_runs > 1``. In [m].
        """
        s = window_std(self._buf, min(self.window, self._buf.shape[2]))
        s = s if per_axis else np.sqrt(np.mean(s**2, axis=-1))
        return s[0] if self.n_runs == 1 else s


class PeriodicBank:
    """Fast path of :class:`ModelBank` for a test signal periodic in the block.

    Parameters
    ----------
    models : mapping str → DiscreteStateSpace
    u_period : ndarray, shape (N, n_in)
        One period of the test signal [A]; every block must start at this phase.
    balancing : BalancingFilter, optional
    """

    def __init__(
        self,
        models: Mapping[str, DiscreteStateSpace],
        u_period: FloatArray,
        balancing: BalancingFilter | None = None,
    ) -> None:
        self.names = tuple(models)
        self.balancing = balancing
        n = len(u_period)
        dt = next(iter(models.values())).dt
        f = np.fft.rfftfreq(n, dt)
        U = np.fft.rfft(u_period, axis=0)  # (n_f, n_in)
        W = np.ones((len(f), u_period.shape[1])) if balancing is None else balancing.response(f)
        yhat = []
        for m in models.values():
            Y = np.einsum("foi,fi->fo", m.frequency_response(f), U)
            Wy = W[:, : Y.shape[1]] * Y if balancing is not None else Y
            yhat.append(np.fft.irfft(Wy, n=n, axis=0))
        self.w_yhat = np.stack(yhat)  # (n_models, N, n_out): W(ŷ_i), periodic steady state
        self.reset()

    def reset(self) -> None:
        """Zero the filter state."""
        self._zi: FloatArray | None = None

    def step(self, y_block: FloatArray) -> FloatArray:
        """Residuals ``W(y) − W(ŷ_i)`` of one block, shape (n_models, N, n_out) or with runs."""
        wy = y_block
        if self.balancing is not None:
            wy, self._zi = self.balancing.apply(y_block, self._zi)
        return wy[..., None, :, :] - self.w_yhat

    def features(self, y_block: FloatArray, window: int | None = None) -> FloatArray:
        """Step and return the per-axis std over the block's last ``window`` samples."""
        res = self.step(y_block)
        return window_std(res, res.shape[-2] if window is None else window)
