"""Periodic steady state of a modal closed loop under a periodic input (superposition).

The test signal is periodic in the block (one period, ``N`` = 500 samples). For a stable
linear model, the response to it is its *periodic steady state* plus a decaying
transient, and the response to everything else (disturbances, noise) adds on top. So
the environment simulates only the *deviation* from the steady state, driven by the
disturbances, and adds the steady-state output, which is the same in every block:

.. math::

    \\xi = \\xi_{ss} + \\delta, \\qquad
    \\delta[k+1] = \\lambda \\odot \\delta[k] + B_{m,d}\\, d[k], \\qquad
    y = y_{ss} + \\operatorname{Re}(C_m \\delta) + D_d\\, d.

This drops the test-signal columns from the simulator's input projection. The steady
state itself comes from the input's DFT (:class:`PeriodicResponse`), exact for any
periodic input, cheap for a multisine (few excited bins). Where the
plant switches (a fault onset, a ramp step) at sample ``k`` of a block, the physical
state stays continuous. The deviation of the new model is then the mapped full state
minus the new steady state at the same phase, ``T (\\delta + \\xi_{ss,a}[k]) -
\\xi_{ss,b}[k]``: an affine switch (:meth:`amb_env.sim.simulator.BlockSimulator.set_model`
with ``shift``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from amb_env.model.modal import DiscreteModalModel


def restrict_inputs(model: DiscreteModalModel, inputs: np.ndarray) -> DiscreteModalModel:
    """The same model driven by the input channels ``inputs`` only (indices)."""
    cols = np.asarray(inputs, dtype=np.int64)
    return dataclasses.replace(model, Bm=model.Bm[:, cols], D=np.asarray(model.D)[:, cols],
                               inputs=tuple(model.inputs[c] for c in cols))


class PeriodicInput:
    """One period of a periodic input and its DFT on the bins where it has energy.

    Parameters
    ----------
    u_period : ndarray, shape (N, n_in)
        One period, in the model's input units.
    """

    def __init__(self, u_period: np.ndarray) -> None:
        self.u = np.asarray(u_period, dtype=float)
        n = self.u.shape[0]
        U = np.fft.fft(self.u, axis=0)  # (N, n_in)
        mag = np.abs(U).max(axis=1)
        self.bins = np.flatnonzero(mag > 1e-12 * max(mag.max(), 1e-300))
        self.theta = 2.0 * np.pi * self.bins / n  # [rad/sample]
        self.U = U[self.bins]  # (n_bins, n_in)
        self.phasors = np.exp(1j * np.outer(np.arange(n), self.theta))  # (N, n_bins)
        self.z = np.exp(1j * self.theta)  # e^{j theta_f} [-]
        # the half spectrum of a real output: bin f <= N/2 (``half``) and the position in ``bins`` of
        # its mirror N - f (``mirror``; the input is real, so its bins come in mirrored pairs)
        pos = {int(b): i for i, b in enumerate(self.bins)}
        keep = [i for i, b in enumerate(self.bins) if 2 * b <= n and (n - b) % n in pos]
        self.half_pos = np.array(keep, dtype=np.int64)
        self.half = self.bins[self.half_pos]
        self.mirror = np.array([pos[(n - int(self.bins[i])) % n] for i in keep], dtype=np.int64)


@dataclass(frozen=True)
class PeriodicResponse:
    """Periodic steady state of one model under one periodic input, from its DFT.

    With ``b[k] = Bm u[k]`` periodic in ``N``, the recursion ``xi[k+1] = lam xi[k] +
    b[k]`` has the unique periodic solution ``xi[k] = sum_f Xi_f e^{j theta_f k}``,
    ``theta_f = 2 pi f / N``, ``Xi_f = B_f / (N (e^{j theta_f} - lam))`` with ``B_f``
    the DFT of ``b`` (``|lam| < 1``). Only the bins where the input has energy enter, so
    the state at any sample costs ``n_bins x n_modes`` operations.

    Attributes
    ----------
    theta : ndarray, shape (n_bins,)
        Bin frequencies [rad/sample].
    Xi : ndarray, shape (n_bins, n_modes), complex
        Modal phasors per bin (``1/N`` included).
    x0 : ndarray, shape (n_modes,), complex
        Modal state at the start of the period.
    y : ndarray, shape (N, n_out), float
        Outputs over one period (the chosen output rows), in the model's output units.
    """

    theta: np.ndarray
    Xi: np.ndarray
    x0: np.ndarray
    y: np.ndarray

    @classmethod
    def of(cls, model: DiscreteModalModel, u: PeriodicInput, outputs: np.ndarray,
           fast: bool = False) -> PeriodicResponse:
        """Steady state of ``model`` under the periodic input ``u``, outputs ``outputs``.

        ``fast``: the outputs over the period by one real inverse FFT of their half spectrum,
        the feedthrough ``D u`` included there (the input has energy on ``bins`` only),
        instead of the sum over the bins' phasors (``N log N`` instead of ``N x n_bins`` per
        output; equal to rounding, ``tests/test_periodic.py``). The ideal world keeps the
        phasor sum, bit for bit.
        """
        n = u.u.shape[0]
        C, D = model.Cm[outputs], np.asarray(model.D, dtype=float)[outputs]
        Xi = (u.U @ model.Bm.T) / (n * (u.z[:, None] - model.lam[None, :]))
        if fast:
            S = Xi @ C.T + u.U @ (D.T / n)  # output spectrum on the bins, 1/N of the DFT's
            # y = Re(sum_f S_f e^{j theta_f k}) = N irfft of the Hermitian part (S_f + conj(S_{N-f})) / 2
            H = np.zeros((n // 2 + 1, len(outputs)), dtype=complex)
            H[u.half] = (S[u.half_pos] + S[u.mirror].conj()) * (n / 2)
            y = np.fft.irfft(H, n, axis=0)
        else:
            y = (u.phasors @ (Xi @ C.T)).real + u.u @ D.T
        return cls(u.theta, Xi, Xi.sum(axis=0), np.ascontiguousarray(y))

    def state(self, k: int) -> np.ndarray:
        """Modal state at sample ``k`` of the period, shape (n_modes,), complex."""
        return np.exp(1j * self.theta * k) @ self.Xi
