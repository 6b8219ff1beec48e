"""Balancing filter for the multi-model residuals (paper Fig. 9, our design).

Two designs share the IIR machinery below:

* :func:`design_noise_balancing_filter` (the bank's filter, from monitoring records):
  ``|W_a(f)| ∝ 1/σ_a(f)`` with ``σ_a(f)`` the block-to-block scatter of the block
  spectrum of axis ``a`` at the test tones, so that the *noise* in the balanced residual
  is equally strong in every band. Why: the residual of model ``i`` is
  ``W (d_i + n)`` with ``d_i = (H − H_i) U``; with white balanced noise, the residual
  power difference of two models, ``Σ_f |W d_i|² − |W d_j|²`` plus a term linear in the
  noise, weights every bin by its own signal-to-noise ratio (it is the Gaussian
  log-likelihood ratio of the two models, the matched filter). A band with much noise
  and little model difference no longer swamps the feature. On the simulated rigs the
  noise at the test tones is mostly leakage of the 1x/2x speed lines (unbalance,
  runout: not on the block's DFT grid, so the synchronous average of 4 blocks hardly
  reduces it), strong near the harmonics and not shaped like ``|H_ref|``.
* :func:`design_balancing_filter` (model based, the paper's description; used as the
  weighting of the identification's output-error refit, :mod:`detectors.identification`),
  explained next.

Why: the process sensitivity of an AMB rotor is low-pass, so a given relative change of
the transfer behaviour produces a much larger residual at low frequencies than at high
ones, and the standard-deviation feature is dominated by the lowest modes. Faults that
move a high mode then hardly change the feature. The balancing filter ``W`` weights the
residual so that every part of the band (default 20–1000 Hz) counts alike:
``|W(f)·H_ref(f)|`` is about constant over the band.

Design (from data or from the identified reference model):

1. Magnitude per output axis ``m_a(f) = sqrt(Σ_j |H_aj(f)|²)`` (the response of axis
   ``a`` to unit white test signals on all axes).
2. Smoothing over ``smooth_octaves`` (RMS, default 1/3 octave) so that the filter
   balances *bands*; it must not notch single resonances, which carry the information.
3. Target ``T_a(f) = 1 / m̄_a(f)`` inside the band, held at the band-edge value below
   it and rolling off as ``(f_hi/f)^rolloff`` above it (sensor noise beyond the band
   must not be amplified: it would swamp the residual), normalised to ``T_a(f_lo) = 1``.
4. Minimum phase via the real cepstrum (homomorphic folding) on a dense FFT grid.
5. An IIR of order ``order`` fitted to that minimum-phase response by iterated
   equation-error least squares (Steiglitz–McBride, weighted by ``1/|T|`` for a relative
   fit). Poles and zeros outside the unit circle are reflected (``z → 1/z̄``), which
   keeps the magnitude shape: the filter is stable and minimum phase by construction,
   so it has a stable inverse and adds the least delay. The gain is fixed afterwards.

Because ``W`` is linear and time invariant, ``W(y − ŷ) = W(y) − W(ŷ)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import freqz, lfilter, lfilter_zi

from detectors.defaults import FS_HZ

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True)
class BalancingFilter:
    """Per-axis IIR filters ``W_a(z) = b_a(z)/a_a(z)``.

    Parameters
    ----------
    b : ndarray, shape (n_ax, order+1)
        Numerator coefficients per axis.
    a : ndarray, shape (n_ax, order+1)
        Denominator coefficients per axis, ``a[:, 0] = 1``.
    fs : float
        Sample rate [Hz].
    """

    b: FloatArray
    a: FloatArray
    fs: float = FS_HZ
    _zi_unit: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        b, a = np.atleast_2d(self.b).astype(float), np.atleast_2d(self.a).astype(float)
        if b.shape != a.shape or not np.allclose(a[:, 0], 1.0):
            raise ValueError("b and a must have equal shapes and a[:, 0] == 1")
        if np.any([np.max(np.abs(np.roots(ai))) >= 1 for ai in a]):
            raise ValueError("balancing filter must be stable")
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "a", a)
        zi = np.array([lfilter_zi(bi, ai) for bi, ai in zip(b, a, strict=True)])
        object.__setattr__(self, "_zi_unit", zi)

    @property
    def n_axes(self) -> int:
        """Number of axes."""
        return self.b.shape[0]

    def response(self, f: ArrayLike) -> ComplexArray:
        """Frequency response ``W_a(f)``, shape (n_f, n_ax)."""
        f = np.atleast_1d(np.asarray(f, float))
        w = 2 * np.pi * f / self.fs
        return np.stack(
            [freqz(bi, ai, worN=w)[1] for bi, ai in zip(self.b, self.a, strict=True)], axis=1
        )

    def initial_state(self, lead_shape: tuple[int, ...] = ()) -> FloatArray:
        """Zero filter state, shape (n_ax, *lead_shape, order)."""
        return np.zeros((self.n_axes, *lead_shape, self.b.shape[1] - 1))

    def apply(self, x: FloatArray, zi: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Filter along the sample axis with carried state.

        Parameters
        ----------
        x : ndarray, shape (..., N, n_ax)
        zi : ndarray, shape (n_ax, ..., order), optional
            State from the previous call (zero if omitted).

        Returns
        -------
        y : ndarray, same shape as ``x``
        zf : ndarray, shape (n_ax, ..., order)
        """
        lead = x.shape[:-2]
        zi = self.initial_state(lead) if zi is None else zi
        out = np.empty_like(x)
        zf = np.empty_like(zi)
        for i in range(self.n_axes):
            out[..., i], zf[i] = lfilter(self.b[i], self.a[i], x[..., i], axis=-1, zi=zi[i])
        return out, zf


def _smooth_octave(f: FloatArray, mag2: FloatArray, octaves: float) -> FloatArray:
    out = np.empty_like(mag2)
    h = 2 ** (octaves / 2)
    for i, fi in enumerate(f):
        sel = (f >= fi / h) & (f <= fi * h)
        out[i] = mag2[sel].mean(axis=0)
    return out


def _min_phase(logmag_full: FloatArray) -> ComplexArray:
    nfft = len(logmag_full)
    c = np.fft.ifft(logmag_full).real
    fold = np.zeros(nfft)
    fold[0] = c[0]
    fold[1 : nfft // 2] = 2 * c[1 : nfft // 2]
    fold[nfft // 2] = c[nfft // 2]
    return np.exp(np.fft.fft(fold))


def _reflect(r: NDArray[np.inexact]) -> NDArray[np.inexact]:  # roots: complex, or real when all are
    return np.where(np.abs(r) > 0.999, 0.999 / np.conj(r), r)


def fit_min_phase_iir(
    w: NDArray[np.floating], target: ComplexArray, order: int, weight: FloatArray, n_iter: int = 5
) -> tuple[FloatArray, FloatArray]:
    """Stable, minimum-phase IIR ``b/a`` fitted to a complex response.

    Parameters
    ----------
    w : ndarray
        Normalised angular frequencies [rad/sample].
    target : ndarray, complex
        Desired response at ``w``.
    order : int
        Numerator and denominator order.
    weight : ndarray
        Least-squares weights.
    n_iter : int
        Steiglitz–McBride iterations.

    Returns
    -------
    b, a : ndarray, shape (order+1,)
    """
    E = np.exp(-1j * np.outer(w, np.arange(order + 1)))
    a = np.r_[1.0, np.zeros(order)]
    for _ in range(n_iter):
        wt = weight / np.abs(E @ a)
        M = np.hstack([E, -target[:, None] * E[:, 1:]]) * wt[:, None]
        rhs = target * wt
        theta = np.linalg.lstsq(np.vstack([M.real, M.imag]), np.r_[rhs.real, rhs.imag], rcond=None)[
            0
        ]
        b, a = theta[: order + 1], np.r_[1.0, theta[order + 1 :]]
        a = np.real(np.poly(_reflect(np.roots(a))))
    zb = _reflect(np.roots(b))
    b = np.real(np.poly(zb)) * b[0] if len(zb) else b
    return b, a


def design_balancing_filter(
    H: ComplexArray,
    f: FloatArray,
    fs: float = FS_HZ,
    band: tuple[float, float] = (20.0, 1000.0),
    order: int = 8,
    smooth_octaves: float = 1.0 / 3.0,
    rolloff: float = 1.0,
) -> BalancingFilter:
    """Design the balancing filter from a reference response (see module docstring).

    Parameters
    ----------
    H : ndarray, complex, shape (n_f, n_out, n_in) or (n_f, n_out)
        Reference response [m/A] (model or measured), on a dense grid ``f``.
    f : ndarray, shape (n_f,)
        Frequencies [Hz], ascending, covering ``band``.
    fs : float
        Sample rate [Hz].
    band : (float, float)
        Band to balance [Hz].
    order : int
        IIR order.
    smooth_octaves : float
        Smoothing width [octaves].
    rolloff : float
        Slope of the target above the band, ``(f_hi/f)^rolloff``, so that sensor noise
        beyond the band is not amplified.

    Returns
    -------
    BalancingFilter
    """
    f = np.asarray(f, float)
    H = H.reshape(len(f), H.shape[1], -1)
    mag2 = _smooth_octave(f, np.sum(np.abs(H) ** 2, axis=2), smooth_octaves)
    nfft = 4096
    fg = np.fft.fftfreq(nfft, 1 / fs)
    fb = np.clip(np.abs(fg), *band)
    bs, as_ = [], []
    for ax in range(H.shape[1]):
        logm = -0.5 * np.interp(np.log(fb), np.log(f), np.log(mag2[:, ax]))
        logm -= -0.5 * np.log(np.interp(band[0], f, mag2[:, ax]))
        logm -= rolloff * np.log(np.maximum(np.abs(fg), band[1]) / band[1])
        Tmp = _min_phase(logm)
        wg = 2 * np.pi * fg[: nfft // 2] / fs
        inband = (fg[: nfft // 2] >= band[0] / 2) & (fg[: nfft // 2] <= min(2 * band[1], fs / 2))
        b, a = fit_min_phase_iir(
            wg[inband], Tmp[: nfft // 2][inband], order, 1 / np.abs(Tmp[: nfft // 2][inband])
        )
        g = np.abs(freqz(b, a, worN=[2 * np.pi * band[0] / fs])[1][0])
        bs.append(b / g)
        as_.append(a)
    return BalancingFilter(np.array(bs), np.array(as_), fs)


def band_flatness_db(
    W: BalancingFilter,
    H: ComplexArray,
    f: FloatArray,
    band: tuple[float, float],
    smooth_octaves: float = 1.0 / 3.0,
) -> tuple[float, float]:
    """Spread [dB] (max − min) of the smoothed ``|H|`` and ``|W·H|`` over the band.

    Returns
    -------
    before, after : float
        Worst axis, in dB.
    """
    H = H.reshape(len(f), H.shape[1], -1)
    m2 = np.sum(np.abs(H) ** 2, axis=2)
    mw2 = m2 * np.abs(W.response(f)) ** 2
    sel = (f >= band[0]) & (f <= band[1])
    spread = []
    for x in (m2, mw2):
        s = 10 * np.log10(_smooth_octave(f, x, smooth_octaves)[sel])
        spread.append(float(np.max(s.max(0) - s.min(0))))
    return spread[0], spread[1]


def block_noise_spectrum(
    records: Sequence[FloatArray], u_period: FloatArray, speed_rpm: float,
    fs: float = FS_HZ, skip: int = 4, guard_hz: float = 25.0,
) -> tuple[FloatArray, FloatArray]:
    """Noise amplitude of the block spectrum at the test tones, from monitoring records.

    Per record, the DFTs of its blocks on the tones excited by ``u_period`` minus their
    mean over the record (the periodic test response, and anything else fixed in the
    block), RMS over blocks and records. Tones within ``guard_hz`` of the speed
    harmonics 1x–3x are left out (the bank's features leave them out too).

    Parameters
    ----------
    records : sequence of ndarray, shape (n_blocks·N, n_ax)
        Displacement records [m], block aligned with ``u_period``, several blocks each
        (pool the states: the filter must not depend on the state).
    u_period : ndarray, shape (N, n_in)
        One period of the test signal [A].
    speed_rpm : float
        Shaft speed [rpm].
    fs : float
        Sample rate [Hz].
    skip : int
        Leading blocks dropped (start-up transient).
    guard_hz : float
        Half width of the band left out around each speed harmonic [Hz].

    Returns
    -------
    f : ndarray, shape (n_f,)
        Tone frequencies [Hz].
    amp : ndarray, shape (n_f, n_ax)
        RMS deviation of the block DFT [m] (DFT scaling of ``numpy.fft.rfft``).
    """
    n = len(u_period)
    f = np.fft.rfftfreq(n, 1 / fs)
    U = np.abs(np.fft.rfft(u_period, axis=0)).min(axis=1)
    keep = (U > 1e-6 * U.max()) & (f > 0)
    for h in (1, 2, 3):
        keep &= np.abs(f - h * speed_rpm / 60.0) > guard_hz
    dev2, count = 0.0, 0
    for y in records:
        nb = len(y) // n
        X = np.fft.rfft(np.asarray(y, float)[: nb * n].reshape(nb, n, -1)[skip:], axis=1)[:, keep]
        if len(X) < 2:
            raise ValueError(f"a record needs at least {skip + 2} blocks")
        dev2 = dev2 + np.sum(np.abs(X - X.mean(axis=0)) ** 2, axis=0)
        count += len(X) - 1
    if count == 0:
        raise ValueError("no records")
    return f[keep], np.sqrt(dev2 / count)


def design_noise_balancing_filter(
    records: Sequence[FloatArray], u_period: FloatArray, speed_rpm: float,
    fs: float = FS_HZ, band: tuple[float, float] = (20.0, 1000.0), order: int = 8,
    smooth_octaves: float = 1.0 / 6.0, rolloff: float = 1.0,
) -> BalancingFilter:
    """Balancing filter that whitens the residual noise over the band (module docstring).

    :func:`block_noise_spectrum` of ``records``, then :func:`design_balancing_filter`
    with that amplitude in place of ``|H|``: ``|W_a(f)| σ_a(f)`` is about constant over
    the band. 1/6-octave smoothing (default): the noise spectrum has narrow features
    (leakage near the speed harmonics, the housing and shaft modes); the measured
    separation at 1/6 and 1/3 octave is in ``docs/benchmarks.md``.

    Parameters
    ----------
    records, u_period, speed_rpm, fs :
        As :func:`block_noise_spectrum`.
    band, order, smooth_octaves, rolloff :
        As :func:`design_balancing_filter`.

    Returns
    -------
    BalancingFilter
    """
    f, amp = block_noise_spectrum(records, u_period, speed_rpm, fs)
    return design_balancing_filter(amp.astype(complex), f, fs, band, order, smooth_octaves,
                                   rolloff)
