"""Test signals for AMB excitation, added to each axis's current reference [A].

Every signal is a frozen dataclass with the same interface (:class:`ExcitationSignal`):

* ``generate(n_samples, start_sample=0)`` returns an ``(n_samples, 4)`` array [A], one
  column per axis in the order of :data:`amb_env.channels.AXES`. The output depends only
  on the parameters (including ``seed``) and on the absolute sample index, so
  ``generate(1000)`` equals ``generate(500)`` followed by ``generate(500, start_sample=500)``.
* ``amplitude_a`` is the per-axis amplitude [A] (4-tuple; a scalar is broadcast).
* ``tones_hz`` are the excited frequencies [Hz] of the periodic signals.
* ``period_samples`` is the repetition period [samples].

Signals: :class:`Multisine` (random or Schroeder phases, tones on the DFT grid
``fs / block``; ``zipper=True`` / ``"zippered"``: disjoint lines per axis, the
identification signal of the calibration), :class:`Prbs` (maximum-length sequence), :class:`Chirp` (linear sweep,
repeated) and :class:`Sines` (one or two tones on the DFT grid). :func:`make_test_signal`
builds one from the CLI syntax ``multisine``, ``prbs``, ``chirp`` or ``sine:F1[,F2]``.

The default amplitude is 0.25 A peak per axis (about 7 % of a 3.5 A bias current).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from amb_env.channels import N_AXES
from amb_env.constants import BLOCK as DEFAULT_BLOCK
from amb_env.constants import FS_HZ as DEFAULT_FS_HZ

DEFAULT_AMPLITUDE_A = 0.25
_GRID_TOL = 1e-9  # relative tolerance [bins] for "frequency is on the DFT grid"
SPEC_SYNTAX = ("multisine", "zippered", "prbs", "chirp", "sine:F1[,F2]")

AmplitudeLike = float | Sequence[float]


@runtime_checkable
class ExcitationSignal(Protocol):
    """Common interface of all test signals."""

    @property
    def fs(self) -> float:
        """Sample rate [Hz]."""

    @property
    def amplitude_a(self) -> AmplitudeLike:
        """Per-axis amplitude [A] (the built-in signals hold a tuple of 4 after construction)."""

    @property
    def tones_hz(self) -> np.ndarray: ...

    def generate(self, n_samples: int, start_sample: int = 0) -> np.ndarray: ...


def _fail(cls: object, name: str, value: object, rule: str) -> ValueError:
    return ValueError(f"{type(cls).__name__}.{name} = {value!r}: {rule}")


def _amplitudes(owner: object, value: AmplitudeLike) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise _fail(owner, "amplitude_a", value, "must be numeric [A]") from None
    if arr.ndim == 0:
        arr = np.full(N_AXES, float(arr))
    if arr.shape != (N_AXES,):
        raise _fail(owner, "amplitude_a", value, f"must be a scalar or {N_AXES} values [A]")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise _fail(owner, "amplitude_a", value, "must be finite and >= 0 [A]")
    return tuple(float(a) for a in arr)


def _check_fs(owner: object, fs: float) -> None:
    if not (isinstance(fs, int | float) and math.isfinite(fs) and fs > 0):
        raise _fail(owner, "fs", fs, "must be a finite sample rate > 0 [Hz]")


def _check_int(owner: object, name: str, value: object, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise _fail(owner, name, value, f"must be an integer >= {minimum}")


def _check_freq(owner: object, name: str, value: float, fs: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and 0 < value < fs / 2):
        raise _fail(owner, name, value, f"must be in (0, fs/2) = (0, {fs / 2:g}) Hz")


def _tone_period(bins: np.ndarray, phases: np.ndarray, block: int,
                 mask: np.ndarray | None = None) -> np.ndarray:
    """Unit-amplitude cosines ``cos(2 pi k n / N + phi)`` over one period, shape (N, 4);
    ``mask`` (4, K) selects the tones of each axis (all by default)."""
    n = np.arange(block)
    # (k * n) mod N keeps the argument small, so the tones are exact on the grid.
    arg = 2 * np.pi * ((bins[:, None] * n[None, :]) % block) / block  # (K, N)
    out = np.empty((block, N_AXES))
    for a in range(N_AXES):
        sel = slice(None) if mask is None else mask[a]
        out[:, a] = np.cos(arg[sel] + phases[a][sel][:, None]).sum(axis=0)
    return out


def _scale(period: np.ndarray, amps: AmplitudeLike, kind: str) -> np.ndarray:
    ref = np.max(np.abs(period), axis=0) if kind == "peak" else np.sqrt(np.mean(period**2, 0))
    return period * (np.asarray(amps) / ref)[None, :]


class _Periodic:
    """Shared ``generate`` for signals defined by one period of samples."""

    @cached_property
    def _period(self) -> np.ndarray:  # (P, 4) [A]
        raise NotImplementedError

    @property
    def period_samples(self) -> int:
        """Repetition period [samples]."""
        return int(self._period.shape[0])

    def generate(self, n_samples: int, start_sample: int = 0) -> np.ndarray:
        """Samples ``start_sample .. start_sample + n_samples - 1`` of the signal.

        Parameters
        ----------
        n_samples : int
            Number of samples, >= 1.
        start_sample : int
            Absolute index of the first sample, >= 0.

        Returns
        -------
        ndarray, shape (n_samples, 4)
            Current-reference excitation [A] per axis ``x1, y1, x2, y2``.
        """
        _check_int(self, "generate(n_samples)", n_samples, 1)
        _check_int(self, "generate(start_sample)", start_sample, 0)
        idx = (int(start_sample) + np.arange(int(n_samples))) % self.period_samples
        return self._period[idx]


def _grid_bins(owner: object, name: str, freqs: Sequence[float], fs: float, block: int,
               snap: bool) -> np.ndarray:
    df = fs / block
    bins = []
    for f in freqs:
        _check_freq(owner, name, f, fs)
        k = f / df
        if abs(k - round(k)) > _GRID_TOL and not snap:
            lo, hi = math.floor(k) * df, math.ceil(k) * df
            raise _fail(owner, name, tuple(freqs),
                        f"{f:g} Hz is not on the DFT grid fs/block = {df:g} Hz; nearest grid "
                        f"frequencies are {lo:g} Hz and {hi:g} Hz (or pass snap=True)")
        kk = max(1, round(k))
        if kk >= block / 2:
            raise _fail(owner, name, f, f"snaps to bin {kk}, at or above Nyquist")
        bins.append(kk)
    if len(set(bins)) != len(bins):
        raise _fail(owner, name, tuple(freqs), "frequencies must fall on distinct grid bins")
    return np.asarray(bins, dtype=np.int64)


@dataclass(frozen=True)
class Multisine(_Periodic):
    """Multisine with equal-amplitude tones on the DFT grid, periodic in ``block`` samples.

    Parameters
    ----------
    amplitude_a : float or sequence of 4 float
        Per-axis amplitude [A], peak or RMS according to ``amplitude_kind``.
    f_lo, f_hi : float
        Band edges [Hz]; every ``bin_step``-th grid line ``k * fs / block`` inside is excited.
    fs : float
        Sample rate [Hz].
    block : int
        Period N [samples]; the grid spacing is ``fs / block`` [Hz].
    seed : int or None
        Seed of the ``numpy.random.Generator`` for the random phases.
    phases : {"random", "schroeder"}
        Random phases, independent per axis; or Schroeder phases (low crest factor),
        with axis ``a`` circularly shifted by ``a * block // 4`` samples.
    amplitude_kind : {"peak", "rms"}
        Whether ``amplitude_a`` is the peak over one period or the RMS [A].
    bin_step : int
        Excite every ``bin_step``-th grid line (e.g. 2 for odd-only on an odd start).
    zipper : bool
        Identification signal: the lines are dealt to the axes in turn (line ``j`` on axis
        ``j mod 4``), so every excited bin carries exactly one axis and one periodic record
        determines every column of the 4 x 4 MIMO response, each on its own quarter of the
        lines (:func:`amb_env.discrepancy.frf.estimate`, ``"response"`` mode). The default
        (``False``) puts every line on all four axes: per bin only the response to one
        excitation direction is seen.
    """

    amplitude_a: AmplitudeLike = DEFAULT_AMPLITUDE_A
    f_lo: float = 20.0
    f_hi: float = 1000.0
    fs: float = DEFAULT_FS_HZ
    block: int = DEFAULT_BLOCK
    seed: int | None = 0
    phases: Literal["random", "schroeder"] = "random"
    amplitude_kind: Literal["peak", "rms"] = "peak"
    bin_step: int = 1
    zipper: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude_a", _amplitudes(self, self.amplitude_a))
        if not isinstance(self.zipper, bool):
            raise _fail(self, "zipper", self.zipper, "must be True or False")
        _check_fs(self, self.fs)
        _check_int(self, "block", self.block, 4)
        _check_int(self, "bin_step", self.bin_step, 1)
        _check_freq(self, "f_lo", self.f_lo, self.fs)
        _check_freq(self, "f_hi", self.f_hi, self.fs)
        if self.f_hi < self.f_lo:
            raise _fail(self, "f_hi", self.f_hi, f"must be >= f_lo = {self.f_lo:g} Hz")
        if self.phases not in ("random", "schroeder"):
            raise _fail(self, "phases", self.phases, "allowed: 'random', 'schroeder'")
        if self.amplitude_kind not in ("peak", "rms"):
            raise _fail(self, "amplitude_kind", self.amplitude_kind, "allowed: 'peak', 'rms'")
        if self._bins.size == 0:
            raise _fail(self, "f_lo", self.f_lo, f"no grid line of spacing "
                        f"{self.fs / self.block:g} Hz lies in [{self.f_lo:g}, {self.f_hi:g}] Hz")
        if self.zipper and self._bins.size < N_AXES:
            raise _fail(self, "f_lo", self.f_lo, f"{self._bins.size} grid lines of spacing "
                        f"{self.fs / self.block:g} Hz lie in [{self.f_lo:g}, {self.f_hi:g}] Hz; zipper=True needs "
                        f"at least {N_AXES} (one per axis)")

    @cached_property
    def _bins(self) -> np.ndarray:
        df = self.fs / self.block
        k_lo = max(1, math.ceil(self.f_lo / df - _GRID_TOL))
        k_hi = min(math.floor(self.f_hi / df + _GRID_TOL), (self.block - 1) // 2)
        return np.arange(k_lo, k_hi + 1, self.bin_step, dtype=np.int64)

    @property
    def tones_hz(self) -> np.ndarray:
        """Excited frequencies [Hz], on the grid ``fs / block``."""
        return self._bins * (self.fs / self.block)

    @cached_property
    def _period(self) -> np.ndarray:
        bins, n_tones = self._bins, self._bins.size
        if self.phases == "random":
            phi = np.random.default_rng(self.seed).uniform(0, 2 * np.pi, (N_AXES, n_tones))
        else:
            j = np.arange(1, n_tones + 1)
            base = -np.pi * j * (j - 1) / n_tones
            shift = np.arange(N_AXES)[:, None] * (self.block // 4)
            phi = base[None, :] - 2 * np.pi * ((bins[None, :] * shift) % self.block) / self.block
        mask = (np.arange(n_tones)[None, :] % N_AXES == np.arange(N_AXES)[:, None]) if self.zipper else None
        return _scale(_tone_period(bins, phi, self.block, mask), self.amplitude_a, self.amplitude_kind)

    def axis_tones_hz(self, axis: int) -> np.ndarray:
        """Frequencies [Hz] excited on axis ``axis`` (0..3): all tones, or every fourth
        with ``zipper=True``."""
        return self.tones_hz[axis::N_AXES] if self.zipper else self.tones_hz


@dataclass(frozen=True)
class Sines(_Periodic):
    """One or two sines on the DFT grid ``fs / block``, random phase per axis.

    Parameters
    ----------
    freqs_hz : sequence of 1 or 2 float
        Tone frequencies [Hz]. Off-grid values raise ``ValueError`` naming the nearest
        grid frequencies unless ``snap`` is true.
    amplitude_a : float or sequence of 4 float
        Per-axis amplitude [A] of the sum, peak or RMS according to ``amplitude_kind``.
    fs : float
        Sample rate [Hz].
    block : int
        Period [samples] defining the grid.
    seed : int or None
        Seed for the per-axis phases.
    snap : bool
        Round off-grid frequencies to the nearest grid line instead of raising.
    amplitude_kind : {"peak", "rms"}
        Meaning of ``amplitude_a``.
    """

    freqs_hz: tuple[float, ...] = (100.0,)
    amplitude_a: AmplitudeLike = DEFAULT_AMPLITUDE_A
    fs: float = DEFAULT_FS_HZ
    block: int = DEFAULT_BLOCK
    seed: int | None = 0
    snap: bool = False
    amplitude_kind: Literal["peak", "rms"] = "peak"

    def __post_init__(self) -> None:
        object.__setattr__(self, "freqs_hz", tuple(float(f) for f in np.atleast_1d(
            np.asarray(self.freqs_hz, dtype=float))))
        object.__setattr__(self, "amplitude_a", _amplitudes(self, self.amplitude_a))
        _check_fs(self, self.fs)
        _check_int(self, "block", self.block, 4)
        if not 1 <= len(self.freqs_hz) <= 2:
            raise _fail(self, "freqs_hz", self.freqs_hz, "must hold 1 or 2 frequencies [Hz]")
        if self.amplitude_kind not in ("peak", "rms"):
            raise _fail(self, "amplitude_kind", self.amplitude_kind, "allowed: 'peak', 'rms'")
        self._bins  # noqa: B018 - validates freqs_hz against the grid now (raises on off-grid values)

    @cached_property
    def _bins(self) -> np.ndarray:
        return _grid_bins(self, "freqs_hz", self.freqs_hz, self.fs, self.block, self.snap)

    @property
    def tones_hz(self) -> np.ndarray:
        """Excited frequencies [Hz] (snapped to the grid)."""
        return self._bins * (self.fs / self.block)

    @cached_property
    def _period(self) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        phi = rng.uniform(0, 2 * np.pi, (N_AXES, self._bins.size))
        return _scale(_tone_period(self._bins, phi, self.block), self.amplitude_a,
                      self.amplitude_kind)


@dataclass(frozen=True)
class Prbs(_Periodic):
    """Maximum-length binary sequence, levels ``+-amplitude_a`` per axis.

    Each chip is held for ``clock_divider`` samples, so the period is
    ``(2**nbits - 1) * clock_divider`` samples. The axes use the same sequence at
    different circular shifts (drawn from ``seed``), which are uncorrelated up to
    ``1 / (2**nbits - 1)``.

    Parameters
    ----------
    amplitude_a : float or sequence of 4 float
        Per-axis level [A]; the signal takes the values ``+amplitude_a`` and ``-amplitude_a``.
    nbits : int
        Register length, 2..20.
    clock_divider : int
        Samples per chip, >= 1. The spectrum has nulls at multiples of ``fs / clock_divider``.
    fs : float
        Sample rate [Hz].
    seed : int or None
        Seed for the per-axis shifts.
    """

    amplitude_a: AmplitudeLike = DEFAULT_AMPLITUDE_A
    nbits: int = 10
    clock_divider: int = 1
    fs: float = DEFAULT_FS_HZ
    seed: int | None = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude_a", _amplitudes(self, self.amplitude_a))
        _check_fs(self, self.fs)
        _check_int(self, "nbits", self.nbits, 2)
        if self.nbits > 20:
            raise _fail(self, "nbits", self.nbits, "must be <= 20 (period length)")
        _check_int(self, "clock_divider", self.clock_divider, 1)

    @property
    def tones_hz(self) -> np.ndarray:
        """Harmonics of the period [Hz] below Nyquist, without the chip-rate nulls."""
        length = 2**self.nbits - 1
        k = np.arange(1, (length * self.clock_divider) // 2 + 1)
        return k[k % length != 0] * (self.fs / (length * self.clock_divider))

    @cached_property
    def _period(self) -> np.ndarray:
        length = 2**self.nbits - 1
        from scipy.signal import max_len_seq  # scipy.signal is slow to import; only PRBS needs it

        seq = 2.0 * max_len_seq(self.nbits)[0].astype(float) - 1.0
        shifts = np.random.default_rng(self.seed).choice(length, N_AXES, replace=False)
        cols = np.stack([np.roll(seq, -int(s)) for s in shifts], axis=1)
        return np.repeat(cols, self.clock_divider, axis=0) * np.asarray(self.amplitude_a)


@dataclass(frozen=True)
class Chirp(_Periodic):
    """Linear sweep from ``f0`` to ``f1`` over ``duration_s``, repeated.

    ``u(t) = A cos(2 pi (f0 tau + (f1 - f0) tau**2 / (2 T)) + phi_a)`` with
    ``tau = t mod T``. With ``stagger`` the sweep of axis ``a`` is delayed by ``a T / 4``
    so the axes are not excited at the same frequency at the same time.

    Parameters
    ----------
    amplitude_a : float or sequence of 4 float
        Per-axis peak amplitude [A].
    f0, f1 : float
        Start and end frequency [Hz], in (0, fs/2); ``f1 < f0`` sweeps down.
    duration_s : float
        Sweep duration T [s]; ``duration_s * fs`` must be an integer >= 2.
    fs : float
        Sample rate [Hz].
    seed : int or None
        Seed for the per-axis start phases ``phi_a``.
    stagger : bool
        Delay axis ``a`` by ``a * T / 4``.
    """

    amplitude_a: AmplitudeLike = DEFAULT_AMPLITUDE_A
    f0: float = 20.0
    f1: float = 1000.0
    duration_s: float = 1.0
    fs: float = DEFAULT_FS_HZ
    seed: int | None = 0
    stagger: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude_a", _amplitudes(self, self.amplitude_a))
        _check_fs(self, self.fs)
        _check_freq(self, "f0", self.f0, self.fs)
        _check_freq(self, "f1", self.f1, self.fs)
        n = self.duration_s * self.fs if math.isfinite(self.duration_s) else -1.0
        if n < 2 or abs(n - round(n)) > 1e-6:
            raise _fail(self, "duration_s", self.duration_s,
                        f"duration_s * fs must be an integer >= 2 samples (got {n:g})")

    @property
    def tones_hz(self) -> np.ndarray:
        """Empty: a chirp has no discrete tone set (see :meth:`instantaneous_frequency_hz`)."""
        return np.empty(0)

    def _tau(self, n_samples: int, start_sample: int) -> np.ndarray:
        period = round(self.duration_s * self.fs)
        n = start_sample + np.arange(n_samples)
        delay = (np.arange(N_AXES) * period) // 4 if self.stagger else np.zeros(N_AXES, int)
        return ((n[:, None] - delay[None, :]) % period) / self.fs  # (n, 4) [s]

    def instantaneous_frequency_hz(self, n_samples: int, start_sample: int = 0) -> np.ndarray:
        """Instantaneous frequency [Hz] per sample and axis, shape (n_samples, 4)."""
        return self.f0 + (self.f1 - self.f0) * self._tau(n_samples, start_sample) / self.duration_s

    @cached_property
    def _period(self) -> np.ndarray:
        tau = self._tau(round(self.duration_s * self.fs), 0)
        phi0 = np.random.default_rng(self.seed).uniform(0, 2 * np.pi, N_AXES)
        arg = 2 * np.pi * (self.f0 * tau + (self.f1 - self.f0) * tau**2 / (2 * self.duration_s))
        return np.cos(arg + phi0[None, :]) * np.asarray(self.amplitude_a)[None, :]


def _parse_sine_freqs(spec: str, arg: str) -> tuple[float, ...]:
    parts = [p.strip() for p in arg.split(",")]
    if not arg.strip() or not 1 <= len(parts) <= 2:
        raise ValueError(f"test signal {spec!r}: 'sine' needs 1 or 2 frequencies in Hz, "
                         f"e.g. 'sine:120' or 'sine:120,340'")
    freqs = []
    for p in parts:
        try:
            freqs.append(float(p))
        except ValueError:
            raise ValueError(f"test signal {spec!r}: frequency {p!r} is not a number [Hz]; "
                             f"syntax: sine:F1[,F2]") from None
    return tuple(freqs)


def make_test_signal(spec: str, amplitude_a: AmplitudeLike = DEFAULT_AMPLITUDE_A,
                     seed: int | None = 0, fs: float = DEFAULT_FS_HZ, block: int = DEFAULT_BLOCK,
                     **options: Any) -> Multisine | Prbs | Chirp | Sines:
    """Build a test signal from the CLI syntax of ``scripts/make_measurement.py``.

    Parameters
    ----------
    spec : str
        ``"multisine"``, ``"zippered"`` (the identification multisine: disjoint lines per
        axis, :class:`Multisine` ``zipper=True``), ``"prbs"``, ``"chirp"`` or
        ``"sine:F1[,F2]"`` (F in Hz).
    amplitude_a : float or sequence of 4 float
        Per-axis amplitude [A].
    seed : int or None
        Random seed (phases, shifts).
    fs : float
        Sample rate [Hz].
    block : int
        DFT block length [samples] (multisine and sine grid; ignored by prbs and chirp).
    **options
        Further keyword arguments for the signal class (e.g. ``f_hi``, ``nbits``, ``snap``).

    Returns
    -------
    Multisine, Prbs, Chirp or Sines

    Raises
    ------
    ValueError
        Unknown kind, malformed frequency list or invalid parameters.
    """
    if not isinstance(spec, str):
        raise ValueError(f"test signal spec {spec!r} must be a string; allowed: "
                         f"{', '.join(SPEC_SYNTAX)}")
    kind, sep, arg = spec.strip().partition(":")
    kind = kind.lower()
    common: dict[str, Any] = {"amplitude_a": amplitude_a, "seed": seed, "fs": fs}
    if kind == "sine":
        return Sines(freqs_hz=_parse_sine_freqs(spec, arg), block=block, **common, **options)
    if kind not in ("multisine", "zippered", "prbs", "chirp"):
        raise ValueError(f"unknown test signal {spec!r}; allowed: {', '.join(SPEC_SYNTAX)}")
    if sep:
        raise ValueError(f"test signal {spec!r}: {kind!r} takes no ':' parameters; allowed: "
                         f"{', '.join(SPEC_SYNTAX)}")
    if kind in ("multisine", "zippered"):
        if kind == "zippered":
            options = {**options, "zipper": True}
        return Multisine(block=block, **common, **options)
    cls = Prbs if kind == "prbs" else Chirp
    return cls(**common, **options)
