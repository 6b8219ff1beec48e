"""Discrete-time state-space model shared by the detectors.

The detectors never see the plant model; they work with models identified from data
(:mod:`detectors.sysid`) or with synthetic test systems (:mod:`detectors.synthetic`).
This module holds the one container they exchange.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True)
class DiscreteStateSpace:
    """Discrete LTI model ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        State matrix [-].
    B : ndarray, shape (n, n_in)
        Input matrix, in the units of ``y`` per unit of ``u`` (e.g. m/A).
    C : ndarray, shape (n_out, n)
        Output matrix.
    D : ndarray, shape (n_out, n_in)
        Feed-through matrix.
    dt : float
        Sample time [s].

    Examples
    --------
    >>> m = DiscreteStateSpace(np.array([[0.5]]), np.ones((1, 1)), np.ones((1, 1)),
    ...                        np.zeros((1, 1)), 1e-4)
    >>> float(abs(m.frequency_response([0.0])[0, 0, 0]))
    2.0
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    dt: float

    def __post_init__(self) -> None:
        for name in ("A", "B", "C", "D"):
            object.__setattr__(self, name, np.atleast_2d(np.asarray(getattr(self, name), float)))
        n = self.A.shape[0]
        if self.A.shape != (n, n):
            raise ValueError(f"A must be square, got {self.A.shape}")
        if self.B.shape[0] != n or self.C.shape[1] != n:
            raise ValueError(f"B {self.B.shape} / C {self.C.shape} do not match A {self.A.shape}")
        if self.D.shape != (self.C.shape[0], self.B.shape[1]):
            raise ValueError(f"D must have shape {(self.C.shape[0], self.B.shape[1])}")
        if not self.dt > 0:
            raise ValueError(f"dt must be positive, got {self.dt}")

    @property
    def n_states(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of inputs."""
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        """Number of outputs."""
        return self.C.shape[0]

    @property
    def fs(self) -> float:
        """Sample rate [Hz]."""
        return 1.0 / self.dt

    def poles_hz(self) -> tuple[FloatArray, FloatArray]:
        """Natural frequencies [Hz] and damping ratios [-] of the discrete poles.

        Each pole ``z`` is mapped to ``s = log(z)/dt``; one entry per complex-conjugate
        pair (the one with positive imaginary part) and per real pole, sorted by
        frequency.

        Returns
        -------
        fn : ndarray
            Natural frequencies ``|s| / 2π`` [Hz].
        zeta : ndarray
            Damping ratios ``−Re(s)/|s|`` [-].
        """
        z = np.linalg.eigvals(self.A)
        z = z[z.imag >= -1e-12 * np.abs(z).clip(1e-300)]
        s = np.log(z.astype(complex)) / self.dt
        wn = np.abs(s)
        order = np.argsort(wn)
        zeta = np.where(wn > 0, -s.real / np.where(wn > 0, wn, 1.0), 1.0)
        return wn[order] / (2 * np.pi), zeta[order]

    def frequency_response(self, f: ArrayLike) -> ComplexArray:
        """Frequency response ``H(e^{j2πf dt})``.

        Parameters
        ----------
        f : array_like, shape (n_f,)
            Frequencies [Hz].

        Returns
        -------
        H : ndarray, complex, shape (n_f, n_out, n_in)
        """
        f = np.atleast_1d(np.asarray(f, float))
        lam, T = np.linalg.eig(self.A)
        Bm = np.linalg.solve(T, self.B.astype(complex))
        Cm = self.C @ T
        z = np.exp(2j * np.pi * f * self.dt)
        g = 1.0 / (z[:, None] - lam[None, :])  # (n_f, n)
        return np.einsum("oi,fi,ij->foj", Cm, g, Bm) + self.D[None, :, :]

    def simulate(self, u: FloatArray, x0: FloatArray | None = None) -> FloatArray:
        """Simulate from ``x0`` (default zero); reference loop, for tests and training data.

        Parameters
        ----------
        u : ndarray, shape (N, n_in)
        x0 : ndarray, shape (n,), optional

        Returns
        -------
        y : ndarray, shape (N, n_out)
        """
        from scipy.signal import dlsim

        x0 = np.zeros(self.n_states) if x0 is None else x0
        _, y, _ = dlsim((self.A, self.B, self.C, self.D, self.dt), np.asarray(u, float), x0=x0)
        return np.asarray(y).reshape(len(u), self.n_outputs)
