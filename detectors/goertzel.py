"""Generalised Goertzel algorithm and transfer factors (paper eq. 7–8).

The paper computes the spectrum of a 500-sample block at a few "significant"
frequencies only, with the Goertzel recursion

.. math::

    v[k] = x[k] + 2\\cos(\\omega) v[k-1] - v[k-2], \\qquad
    X = \\tfrac{2}{N}\\,\\bigl(v[N-1] - e^{-j\\omega} v[N-2]\\bigr)\\,e^{-j\\omega (N-1)}

with ``ω = 2π f / fs``. The final phase factor ``e^{−jω(N−1)}`` is the generalisation of
Sysel & Rajmic (2012, EURASIP J. Adv. Signal Process. 2012:56): for ``f`` on the DFT grid
it equals ``e^{jω}`` and the classic formula results; off the grid it keeps the result
equal to the scaled DTFT ``X(f) = (2/N) Σ_n x[n] e^{−jωn}``. The scale ``2/N`` makes
``|X|`` the amplitude of a sinusoid at ``f``.

Two implementations:

* :func:`goertzel_reference` — the per-sample recursion, readable, the test oracle.
* :class:`GoertzelBank` — a precomputed real projection matrix ``P = (2/N)[cos; −sin]``
  of shape ``(2 n_f, N)``; ``P @ block`` evaluates every chosen frequency for every
  channel of a block in one matrix product, also batched over runs.

Transfer factors here are **per axis** (diagonal): ``T[f, a] = Y_a(f) / U_a(f)``, the
test signal on axis ``a`` to the displacement on axis ``a``. When several axes carry the
same frequency, ``Y_a/U_a = Σ_j H_aj(f) U_j(f) / U_a(f)``: a fixed feature for a fixed
test signal, equal to ``H_aa(f)`` only if the other axes carry no power at ``f``. A full
matrix needs several blocks with independent inputs; see :func:`transfer_matrix`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from detectors.defaults import BLOCK, FS_HZ

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def goertzel_reference(x: ArrayLike, f: float, fs: float) -> complex:
    """Generalised Goertzel of one channel by the per-sample recursion (eq. 7–8).

    Parameters
    ----------
    x : array_like, shape (N,)
        One block of one channel, any unit.
    f : float
        Frequency [Hz]; need not lie on the DFT grid ``fs/N``.
    fs : float
        Sample rate [Hz].

    Returns
    -------
    complex
        ``(2/N) Σ_n x[n] e^{−j2πfn/fs}``, in the unit of ``x``.

    Examples
    --------
    >>> n = np.arange(500)
    >>> X = goertzel_reference(np.cos(2 * np.pi * 100 * n / 1e4 + 0.3), 100.0, 1e4)
    >>> round(abs(X), 12), round(float(np.angle(X)), 12)
    (1.0, 0.3)
    """
    x = np.asarray(x, float)
    n = len(x)
    w = 2.0 * np.pi * f / fs
    coeff = 2.0 * np.cos(w)
    v1 = v2 = 0.0
    for xk in x:
        v1, v2 = xk + coeff * v1 - v2, v1
    y = v1 - np.exp(-1j * w) * v2
    return complex(2.0 / n * y * np.exp(-1j * w * (n - 1)))


def dtft(x: ArrayLike, freqs: ArrayLike, fs: float) -> ComplexArray:
    """Direct scaled DTFT sum ``(2/N) Σ_n x[n] e^{−j2πfn/fs}`` (for cross-checks).

    Parameters
    ----------
    x : array_like, shape (N, ...)
    freqs : array_like, shape (n_f,)
        Frequencies [Hz].
    fs : float
        Sample rate [Hz].

    Returns
    -------
    ndarray, complex, shape (n_f, ...)
    """
    x = np.asarray(x, float)
    n = np.arange(x.shape[0])
    E = np.exp(-2j * np.pi * np.outer(np.atleast_1d(freqs), n) / fs)
    return 2.0 / x.shape[0] * np.tensordot(E, x, axes=(1, 0))


@dataclass(frozen=True)
class GoertzelBank:
    """Precomputed generalised Goertzel at fixed frequencies for blocks of ``n`` samples.

    Parameters
    ----------
    freqs : tuple of float
        Frequencies [Hz], any (on or off the DFT grid), ``0 ≤ f < fs/2``.
    fs : float
        Sample rate [Hz].
    n : int
        Block length [samples].

    Examples
    --------
    >>> gb = GoertzelBank((100.0, 240.0), fs=1e4, n=500)
    >>> x = np.cos(2 * np.pi * 240.0 * np.arange(500) / 1e4)[:, None]
    >>> np.round(np.abs(gb.spectrum(x)[:, 0]), 12)
    array([0., 1.])
    """

    freqs: tuple[float, ...]
    fs: float = FS_HZ
    n: int = BLOCK
    _P: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        f = np.atleast_1d(np.asarray(self.freqs, float))
        object.__setattr__(self, "freqs", tuple(float(v) for v in f))
        if self.n < 2 or self.fs <= 0:
            raise ValueError("need n >= 2 and fs > 0")
        if f.size == 0 or np.any(f < 0) or np.any(f >= self.fs / 2):
            raise ValueError(f"frequencies must lie in [0, fs/2), got {f}")
        phase = 2 * np.pi * np.outer(f, np.arange(self.n)) / self.fs
        P = (2.0 / self.n) * np.vstack([np.cos(phase), -np.sin(phase)])
        object.__setattr__(self, "_P", np.ascontiguousarray(P))

    @property
    def n_freq(self) -> int:
        """Number of frequencies."""
        return len(self.freqs)

    @property
    def projection(self) -> FloatArray:
        """Real projection matrix ``(2/N)[cos; −sin]``, shape (2 n_f, N) (read-only copy)."""
        return self._P.copy()

    def project(self, block: FloatArray) -> FloatArray:
        """Real and imaginary parts stacked: ``P @ block``.

        Parameters
        ----------
        block : ndarray, shape (N, n_ch) or (runs, N, n_ch)

        Returns
        -------
        ndarray, shape (2 n_f, n_ch) or (runs, 2 n_f, n_ch)
            Rows ``[Re X(f_0..), Im X(f_0..)]``.
        """
        if block.shape[-2] != self.n:
            raise ValueError(f"block must have {self.n} samples, got shape {block.shape}")
        return self._P @ block

    def spectrum(self, block: FloatArray) -> ComplexArray:
        """Complex spectrum ``X(f)`` of each channel.

        Parameters
        ----------
        block : ndarray, shape (N, n_ch) or (runs, N, n_ch)

        Returns
        -------
        ndarray, complex, shape (n_f, n_ch) or (runs, n_f, n_ch)
        """
        r = self.project(block)
        k = self.n_freq
        return r[..., :k, :] + 1j * r[..., k:, :]

    def transfer_factors(self, u_block: FloatArray, y_block: FloatArray) -> ComplexArray:
        """Per-axis transfer factors ``Y_a(f) / U_a(f)``.

        Both blocks are stacked side by side and projected in one product.

        Parameters
        ----------
        u_block : ndarray, shape (N, n_ax) or (runs, N, n_ax)
            Test signal [A].
        y_block : ndarray, same shape
            Displacement [m].

        Returns
        -------
        ndarray, complex, shape (n_f, n_ax) or (runs, n_f, n_ax)
            Transfer factors [m/A]; ``nan`` where ``U_a(f) = 0``.
        """
        if u_block.shape != y_block.shape:
            raise ValueError(f"u {u_block.shape} and y {y_block.shape} differ")
        X = self.spectrum(np.concatenate([u_block, y_block], axis=-1))
        n_ax = u_block.shape[-1]
        U, Y = X[..., :n_ax], X[..., n_ax:]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(U != 0, Y / np.where(U != 0, U, 1.0), np.nan)


def transfer_factors(
    u_block: FloatArray, y_block: FloatArray, freqs: ArrayLike, fs: float = FS_HZ
) -> ComplexArray:
    """Per-axis transfer factors ``Y_a(f)/U_a(f)`` of one block (convenience wrapper).

    Parameters
    ----------
    u_block, y_block : ndarray, shape (N, n_ax) or (runs, N, n_ax)
        Test signal [A] and displacement [m].
    freqs : array_like
        Frequencies [Hz].
    fs : float
        Sample rate [Hz].

    Returns
    -------
    ndarray, complex, shape (n_f, n_ax) or (runs, n_f, n_ax)
        [m/A]. Precompute a :class:`GoertzelBank` for repeated use.
    """
    return GoertzelBank(tuple(np.atleast_1d(freqs)), fs, u_block.shape[-2]).transfer_factors(
        u_block, y_block
    )


def transfer_matrix(
    u_blocks: FloatArray, y_blocks: FloatArray, freqs: ArrayLike, fs: float = FS_HZ
) -> ComplexArray:
    """Full transfer matrix by least squares over several blocks.

    ``H(f) = Y(f) U(f)^+`` with ``U(f)`` (n_in, n_blocks) and ``Y(f)`` (n_out, n_blocks);
    needs at least ``n_in`` blocks whose inputs are linearly independent at each ``f``.

    Parameters
    ----------
    u_blocks : ndarray, shape (n_blocks, N, n_in)
        Test signals [A].
    y_blocks : ndarray, shape (n_blocks, N, n_out)
        Displacements [m].
    freqs : array_like, shape (n_f,)
        Frequencies [Hz].
    fs : float
        Sample rate [Hz].

    Returns
    -------
    ndarray, complex, shape (n_f, n_out, n_in)
        [m/A].
    """
    gb = GoertzelBank(tuple(np.atleast_1d(freqs)), fs, u_blocks.shape[-2])
    U = gb.spectrum(u_blocks).transpose(1, 2, 0)  # (n_f, n_in, n_blocks)
    Y = gb.spectrum(y_blocks).transpose(1, 2, 0)
    if U.shape[2] < U.shape[1]:
        raise ValueError(f"need at least {U.shape[1]} blocks, got {U.shape[2]}")
    return Y @ np.linalg.pinv(U)
