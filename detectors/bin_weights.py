"""Per-bin noise weights of the synchronous bank: the balancing filter on the test grid.

The synchronous bank (:class:`detectors.synchronous.SynchronousBank`) evaluates its
balancing filter only at the excited DFT bins of the block-periodic test signal, so the
filter acts there as one weight per bin and axis. :func:`design_bank_noise_weights` sets
that weight to ``1 / σ_a(f)``, with ``σ_a(f)`` the scatter of the bank's *own* estimate
of the periodic response (the ``n_avg``-block synchronous average after the harmonic
least squares, :meth:`~detectors.synchronous.SynchronousBank.push`) over monitoring
records. The noise in the balanced residual is then white over the bins, exactly, and
the residual power difference of two models is the matched filter of their difference
(``detectors/balancing.py``, module docstring).

Why not the IIR noise filter (:func:`detectors.balancing.design_noise_balancing_filter`):
an 8th-order filter fitted to a 1/6-octave smoothed noise spectrum cannot follow the
noise from bin to bin near the speed harmonics, where the least squares inflates it by
up to 1.5x and the leakage of the hydraulic and unbalance response is strongest; those
bins then had to be left out altogether (a ±25 Hz guard band around 1x–3x, i.e. every
bin from 20 to 140 Hz at 2500 rpm). With per-bin weights a noisy bin counts by its own
signal-to-noise ratio, and the guard band is not needed. Measured on rig B (wear lowers
the seal's direct stiffness, which shows at 20–140 Hz): the ideal reference–wear
separation on the bank's 4-block estimate (diagonal Mahalanobis distance squared) is
29 on the guard band's bins and 164 with them (``docs/paper_reproduction.md``).

Weights hold at the training speed; at another speed the bins next to its harmonics are
left out by the bank's guard band (``SynchronousBank(ls_guard_hz=...)``) if one is set.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from detectors.balancing import BalancingFilter, design_balancing_filter, design_noise_balancing_filter
from detectors.defaults import FS_HZ
from detectors.harmonics import remove_speed_harmonics
from detectors.synchronous import SynchronousBank

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

__all__ = ["BinWeights", "bank_balancing", "design_bank_noise_weights"]


@dataclass(frozen=True)
class BinWeights:
    """Real, positive weight per frequency and axis (``response`` like a filter's).

    Parameters
    ----------
    f : ndarray, shape (n_f,)
        Grid frequencies [Hz], strictly increasing.
    w : ndarray, shape (n_f, n_ax)
        Weight per frequency and axis [-], finite and > 0.
    fs : float
        Sample rate [Hz] (as the bank's models').
    """

    f: FloatArray
    w: FloatArray
    fs: float = FS_HZ

    def __post_init__(self) -> None:
        f = np.asarray(self.f, float).ravel()
        w = np.asarray(self.w, float)
        if w.ndim != 2 or w.shape[0] != f.size or f.size == 0:
            raise ValueError(f"BinWeights: w must have shape (len(f), n_axes) = ({f.size}, n), got {w.shape}")
        if not (np.all(np.isfinite(f)) and np.all(np.diff(f) > 0)):
            raise ValueError("BinWeights.f must be finite and strictly increasing [Hz]")
        if not (np.all(np.isfinite(w)) and np.all(w > 0)):
            raise ValueError("BinWeights.w must be finite and > 0; a bin without noise estimate cannot be weighted")
        object.__setattr__(self, "f", f)
        object.__setattr__(self, "w", w)

    @property
    def n_axes(self) -> int:
        """Number of axes."""
        return self.w.shape[1]

    def response(self, f: ArrayLike) -> ComplexArray:
        """Weights at ``f`` [Hz], shape (n_f, n_ax): exact on the grid, log-linear in
        between, the edge value outside (real, as complex for the bank's filter interface)."""
        f = np.atleast_1d(np.asarray(f, float))
        lw = np.log(self.w)
        out = np.stack([np.interp(f, self.f, lw[:, a]) for a in range(self.n_axes)], axis=1)
        return np.exp(out).astype(complex)


class _ZeroModel:
    """A bank model that predicts nothing (the bank's estimate of the response is wanted)."""

    def frequency_response(self, f: ArrayLike) -> ComplexArray:
        return np.zeros((np.size(f), 4, 4), complex)


def design_bank_noise_weights(
    records: Sequence[FloatArray], u_period: FloatArray, speed_rpm: float, n_avg: int,
    fs: float = FS_HZ, harmonics: Sequence[int] = (1, 2, 3), lines_hz: Sequence[float] = (),
    skip: int = 4,
) -> BinWeights:
    """Per-bin weights ``median_f σ_a / σ_a(f)`` from the bank's own estimate (module docstring).

    Parameters
    ----------
    records : sequence of ndarray, shape (n_blocks·N, 4)
        Displacement records [m], block aligned with ``u_period``, of one state each (the
        per-record mean is the periodic response; pool the states so the weights do not
        depend on one), at least ``skip + n_avg + 1`` blocks each.
    u_period : ndarray, shape (N, 4)
        One period of the test signal [A].
    speed_rpm : float
        Shaft speed of the records [rpm].
    n_avg : int
        Blocks in the bank's synchronous average.
    fs : float
        Sample rate [Hz].
    harmonics, lines_hz :
        Speed orders and fixed lines the bank fits and removes.
    skip : int
        Leading blocks dropped (start-up transient).

    Returns
    -------
    BinWeights
        On the excited bins of ``u_period``.

    Raises
    ------
    ValueError
        No record long enough, or a bin without any scatter.
    """
    n = len(u_period)
    amp = np.abs(np.fft.rfft(np.asarray(u_period, float), axis=0)).min(axis=1)
    f_tf = [float(np.argmax(amp)) * fs / n]  # one excited bin for the (unused) Goertzel part
    bank = SynchronousBank([_ZeroModel()], None, u_period, f_tf, n_runs=1, n_avg=n_avg, fs=fs,
                           harmonics=harmonics, lines_hz=lines_hz)
    dev2, count = np.zeros((bank.bins.size, 4)), 0
    for y in records:
        nb = len(y) // n
        if nb < skip + n_avg + 1:
            continue
        bank.reset(np.array([0]))
        bank.set_speed(np.array([0]), np.array([float(speed_rpm)]))
        yb = np.asarray(y, float)[: nb * n].reshape(nb, n, -1)[skip:]
        est = np.array([bank.push(b[None], np.array([0]))[0][0] for b in yb])[n_avg - 1:]
        dev2 += np.sum(np.abs(est - est.mean(axis=0)) ** 2, axis=0)
        count += len(est) - 1
    if count == 0:
        raise ValueError(f"design_bank_noise_weights: no record has the {skip + n_avg + 1} blocks needed "
                         f"(skip {skip} + n_avg {n_avg} + 1)")
    sigma = np.sqrt(dev2 / count)
    if not np.all(sigma > 0):
        raise ValueError("design_bank_noise_weights: a test bin has no scatter over the records "
                         "(noise-free records cannot set noise weights); use balancing='noise' or 'model'")
    return BinWeights(np.asarray(bank.f[bank.bins], float), np.asarray(np.median(sigma, axis=0) / sigma, float), fs)


def bank_balancing(config, models: Mapping[str, object], W_ident: BalancingFilter | None,
                   monitoring: Mapping[str, list[tuple[FloatArray, FloatArray]]],
                   u_period: FloatArray) -> BalancingFilter | BinWeights:
    """The bank's balancing filter of ``config.balancing`` (a :class:`~detectors.pipeline.PipelineConfig`).

    ``"bins"``: :func:`design_bank_noise_weights` on the monitoring records; ``"noise"``:
    :func:`detectors.balancing.design_noise_balancing_filter` on them (harmonic-free or
    raw, ``config.noise_records``); ``"model"``: the identification's weighting filter
    ``W_ident``, or one designed from the reference model (the first of ``models``).

    Raises
    ------
    ValueError
        Unknown ``config.balancing`` or ``config.noise_records``.
    """
    c = config
    recs = [y for rs in monitoring.values() for _, y in rs]
    if c.balancing == "bins":
        return design_bank_noise_weights(recs, u_period, c.speed_rpm, c.n_avg, c.fs, c.harmonics, c.lines_hz)
    if c.balancing == "noise":  # the identification keeps its model-based weighting
        if c.noise_records == "harmonic_free":  # what the bank's residual keeps
            recs = [remove_speed_harmonics(y, c.block, c.speed_rpm, c.fs, c.harmonics, c.lines_hz)
                    for y in recs]
        elif c.noise_records != "raw":
            raise ValueError(f"PipelineConfig.noise_records must be 'harmonic_free' or 'raw', "
                             f"got {c.noise_records!r}")
        return design_noise_balancing_filter(recs, u_period, c.speed_rpm, c.fs, c.band)
    if c.balancing != "model":
        raise ValueError(f"PipelineConfig.balancing must be 'bins', 'noise' or 'model', got {c.balancing!r}")
    if W_ident is not None:
        return W_ident
    ref = next(iter(models.values()))
    fd = np.linspace(5.0, 2000.0, 800)
    return design_balancing_filter(ref.frequency_response(fd), fd, c.fs, c.band)  # type: ignore[attr-defined]
