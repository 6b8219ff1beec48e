"""Discrete-time closed-loop model in diagonal (modal) form.

This is the hand-over format between the model builder (:mod:`amb_env.model.closed_loop`,
:mod:`amb_env.model.reduction`) and the simulator. Complex-conjugate mode pairs are folded:
only the member with positive imaginary part is stored, and its output and basis
columns carry the factor 2, so that every quantity below is exact for real inputs:

.. math::

    \\xi[k+1] = \\lambda \\odot \\xi[k] + B_m u[k], \\qquad
    y[k] = \\operatorname{Re}(C_m \\xi[k]) + D u[k],

    x_{phys}[k] = \\operatorname{Re}(V_m \\xi[k]), \\qquad \\xi = W_m x_{phys}.

``x_phys`` is the state of the full (unreduced) discrete closed loop, which is the same
set of physical states for every fault variant of a rig. Mapping the modal state of one
variant into another, ``W_new @ Re(V_old @ xi)``, therefore keeps displacements
continuous when the plant changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from amb_env.channels import INPUTS, OUTPUTS


@dataclass(frozen=True, eq=False)
class DiscreteModalModel:
    """Reduced discrete closed loop in folded complex-diagonal form.

    Parameters
    ----------
    lam : ndarray, shape (n,), complex
        Discrete eigenvalues (one per real mode or conjugate pair).
    Bm : ndarray, shape (n, n_in), complex
        Modal input matrix.
    Cm : ndarray, shape (n_out, n), complex
        Modal output matrix (pairs already doubled).
    D : ndarray, shape (n_out, n_in), float
        Feedthrough, including the static (DC-matched) residual of the truncated modes.
    Vm : ndarray, shape (n_phys, n), complex
        Right eigenvectors (pairs doubled): ``x_phys = Re(Vm @ xi)``.
    Wm : ndarray, shape (n, n_phys), complex
        Left eigenvectors, normalised so that ``Wm @ V = I`` on the kept modes.
    dt : float
        Sample time [s].
    inputs, outputs : tuple of str
        Signal names, see :mod:`amb_env.channels`.
    meta : dict
        Free description (rig, state, severity, speed_rpm, ...).
    """

    lam: np.ndarray
    Bm: np.ndarray
    Cm: np.ndarray
    D: np.ndarray
    Vm: np.ndarray
    Wm: np.ndarray
    dt: float
    inputs: tuple[str, ...] = INPUTS
    outputs: tuple[str, ...] = OUTPUTS
    meta: dict = field(default_factory=dict)

    @property
    def n_states(self) -> int:
        """Number of real states this model represents (2 per complex pair)."""
        return int(np.sum(np.where(np.abs(self.lam.imag) > 0, 2, 1)))

    @property
    def is_pair(self) -> np.ndarray:
        """Boolean mask of the stored modes that stand for a conjugate pair."""
        return np.abs(self.lam.imag) > 0

    def to_real_ss(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Equivalent real state-space ``(A, B, C, D)`` with 2x2 blocks per pair.

        For a pair with state ``xi = a + j b`` the real state is ``[a, b]``.
        """
        blocks, rows_b, cols_c = [], [], []
        for k, lam in enumerate(self.lam):
            if self.is_pair[k]:
                blocks.append(np.array([[lam.real, -lam.imag], [lam.imag, lam.real]]))
                rows_b += [self.Bm[k].real, self.Bm[k].imag]
                cols_c += [self.Cm[:, k].real, -self.Cm[:, k].imag]
            else:
                blocks.append(np.array([[lam.real]]))
                rows_b.append(self.Bm[k].real)
                cols_c.append(self.Cm[:, k].real)
        from scipy.linalg import block_diag

        A = block_diag(*blocks)
        B = np.vstack(rows_b)
        C = np.column_stack(cols_c)
        return A, B, C, np.asarray(self.D, dtype=float)

    def frequency_response(self, f_hz: np.ndarray) -> np.ndarray:
        """Frequency response ``H(e^{j 2 pi f dt})``, shape (len(f), n_out, n_in).

        Because pairs are folded, the response of the stored complex modes alone is not
        the real system's; this evaluates the equivalent real system.
        """
        A, B, C, D = self.to_real_ss()
        z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) * self.dt)
        n = A.shape[0]
        out = np.empty((z.size, C.shape[0], B.shape[1]), dtype=complex)
        for k, zk in enumerate(z):
            out[k] = C @ np.linalg.solve(zk * np.eye(n) - A, B) + D
        return out

    def diagonal_response(self, f_hz: np.ndarray) -> np.ndarray:
        """:meth:`frequency_response` straight from the diagonal form, shape (len(f), n_out, n_in).

        A stored pair ``(lam, b, c)`` (``c`` doubled) stands for the modes ``lam`` and
        ``conj(lam)`` with the residues ``c b / 2`` and their conjugate, a real mode for
        ``c b``; so ``H(z) = sum_m r_m / (z - lam_m) + D`` costs ``n x n_out x n_in`` per
        frequency instead of a dense solve. Equal to :meth:`frequency_response` to
        rounding (``tests/test_loop_frf.py``).
        """
        z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) * self.dt)
        half = np.where(self.is_pair, 0.5, 1.0)
        Cb = self.Cm * half  # (n_out, n)
        G = 1.0 / (z[:, None] - self.lam[None, :])  # (n_f, n)
        H = np.einsum("om,fm,mi->foi", Cb, G, self.Bm)
        pair = self.is_pair
        if pair.any():
            Gc = 1.0 / (z[:, None] - np.conj(self.lam[pair])[None, :])
            H = H + np.einsum("om,fm,mi->foi", np.conj(Cb[:, pair]), Gc, np.conj(self.Bm[pair]))
        return H + np.asarray(self.D, dtype=float)[None]
