"""Physical plausibility of a record against a rig: :func:`check_plausible`.

The schema (:mod:`amb_env.records.schema`) only knows shapes, units and finiteness. A
record can satisfy it and still be nonsense for the rig it is compared with: sampled at
another rate, excited off the DFT grid the discrepancy workflow works on, or holding
values no rotor in that bearing can reach (a unit slip). :func:`check_plausible` refuses
such records with a :class:`~amb_env.records.schema.RecordError` naming the field, the
value and the fix, before any estimation is done.

Checks, in order:

``fs``
    Equals the rig's controller sample rate (``rig_params.controller.fs``, 10 kHz for
    both rigs). With ``resample=True`` a record at another rate is resampled with
    :func:`scipy.signal.resample_poly` (rational ratio with a denominator <= 1000; the
    filter's edge transients are cut off both ends).
``test_signal``
    Lies on the grid ``fs / block`` (20 Hz for 500-sample blocks) that
    :func:`amb_env.discrepancy.frf.estimate` assumes: periodic in the block (a multisine
    of the environment or :func:`amb_env.sim.signals.make_test_signal`), or changing from
    block to block with every block a sum of grid tones (at most :data:`LEAKAGE_MAX` of its
    power between the excited bins; e.g. a cycle of different multisines, one per block,
    for the ``"frf"`` estimate). A signal periodic in a number of samples that is no
    multiple of the block (a multisine of period 333, a PRBS of period 1023) is refused,
    naming its period.
``displacement``
    Peak ``|x| <= gap_multiple * g0`` of the axis's bearing (``bearing1`` for x1/y1,
    ``bearing2`` for x2/y2): a rotor cannot move further than its air gap.
``current``, ``test_signal``
    Peak ``|i| <= bias_multiple * i0``: a control current (deviation from the bias) larger
    than the bias current drives one coil of the push-pull pair below zero.

The result (:class:`Plausibility`) carries the (possibly resampled) record and the
frequencies the workflow will use, so that a caller can say which tones are evaluated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

from amb_env.channels import AXES
from amb_env.constants import BLOCK
from amb_env.records.schema import MeasurementRecord, RecordError

if TYPE_CHECKING:  # only the attributes are used: importing amb_env.model would cost ~2 s
    from amb_env.model.rigs import RigParams

#: Default bound on ``|displacement|`` in multiples of the bearing's nominal air gap [-].
GAP_MULTIPLE = 1.0
#: Default bound on ``|current|`` and ``|test_signal|`` in multiples of the bias current [-].
BIAS_MULTIPLE = 1.0
#: Relative RMS deviation below which a signal counts as periodic [-].
PERIODIC_TOL = 1e-3
#: Largest fraction of the test-signal power allowed between the excited DFT bins [-].
LEAKAGE_MAX = 1e-4
#: A bin is excited when its power reaches this fraction of the axis's strongest bin [-]
#: (the rule of :func:`amb_env.discrepancy.frf.estimate`).
EXCITED_REL = 1e-3
_MAX_DENOMINATOR = 1000  # resampling ratios up / down with down <= this
_PERIOD_SEARCH = 1 << 16  # samples searched for the period of an off-grid signal


@dataclass(frozen=True, eq=False)
class Plausibility:
    """Outcome of :func:`check_plausible`.

    Attributes
    ----------
    record : MeasurementRecord
        The record, resampled to the rig's rate if that was requested and needed.
    tones_hz : ndarray
        Excited DFT-grid frequencies ``k fs / block`` on any axis [Hz]: the
        frequencies the discrepancy workflow evaluates (before it drops bins on shaft
        harmonics).
    periodic : bool
        Test signal periodic in the block (``"response"`` estimation) or block-varying.
    resampled_from_hz : float or None
        The record's original sample rate when it was resampled [Hz].
    """

    record: MeasurementRecord
    tones_hz: np.ndarray
    periodic: bool
    resampled_from_hz: float | None = None


def check_plausible(record: MeasurementRecord, rig_params: RigParams, *, source: object = None,
                    block: int = BLOCK, resample: bool = False, gap_multiple: float = GAP_MULTIPLE,
                    bias_multiple: float = BIAS_MULTIPLE) -> Plausibility:
    """Check a record against a rig before it is compared with the rig's model.

    Parameters
    ----------
    record : MeasurementRecord
        Schema-valid record (SI units).
    rig_params : RigParams
        The rig the record is claimed to come from.
    source : object, optional
        Name used in errors (the file name); ``"<MeasurementRecord>"`` by default.
    block : int
        DFT block of the analysis [samples] (500: the 20 Hz grid at 10 kHz).
    resample : bool
        Resample a record at another rate to the rig's rate instead of refusing it.
    gap_multiple, bias_multiple : float
        Bounds on ``|displacement|`` [multiples of the air gap g0] and on ``|current|``,
        ``|test_signal|`` [multiples of the bias current i0].

    Returns
    -------
    Plausibility

    Raises
    ------
    RecordError
        Wrong sample rate, off-grid test signal, or an amplitude beyond its bound; the
        message names the field, the value and the fix.
    """
    src = "<MeasurementRecord>" if source is None else str(source)
    fs_rig = float(rig_params.controller.fs)
    original = None
    if not math.isclose(record.fs, fs_rig, rel_tol=1e-9):
        if not resample:
            raise RecordError(src, "fs", f"{record.fs:g} Hz", f"rig {rig_params.name} samples at {fs_rig:g} Hz; "
                              f"resample to {fs_rig / 1e3:g} kHz (scipy.signal.resample_poly), or pass "
                              "resample=True (scripts/discrepancy.py --resample)")
        original, record = record.fs, resample_record(record, fs_rig, src)
    _check_amplitudes(src, record, rig_params, gap_multiple, bias_multiple)
    tones, periodic = _check_grid(src, record, block)
    return Plausibility(record, tones, periodic, original)


def resample_record(record: MeasurementRecord, fs_new: float, source: object = "<MeasurementRecord>"
                    ) -> MeasurementRecord:
    """The record at ``fs_new`` [Hz] (:func:`scipy.signal.resample_poly`, edges cut).

    A per-sample speed is interpolated linearly. ``metadata["resampled_from_hz"]`` keeps
    the original rate.
    """
    import scipy.signal  # here, not on import: a record check must not cost scipy.signal's 1.7 s

    ratio = Fraction(fs_new / record.fs).limit_denominator(_MAX_DENOMINATOR)
    if not math.isclose(float(ratio), fs_new / record.fs, rel_tol=1e-9):
        raise RecordError(source, "fs", f"{record.fs:g} Hz", f"the ratio to {fs_new:g} Hz is not a fraction "
                          f"with a denominator <= {_MAX_DENOMINATOR}; resample the record to {fs_new:g} Hz yourself")
    up, down = ratio.numerator, ratio.denominator
    # resample_poly's FIR has 10 * max(up, down) taps per side at the up-sampled rate
    edge = math.ceil(10 * max(up, down) / down) + 1
    arrays = {g: scipy.signal.resample_poly(getattr(record, g), up, down, axis=0)[edge:-edge]
              for g in ("test_signal", "displacement", "current")}
    n = arrays["test_signal"].shape[0]
    if n < 2:
        raise RecordError(source, "test_signal", f"{record.n_samples} samples",
                          f"too short to resample to {fs_new:g} Hz; record at least {4 * edge} samples")
    speed = record.speed_rpm
    if np.ndim(speed) == 1:
        t_new = (np.arange(n) + edge) / fs_new
        speed = np.interp(t_new, record.time_s, speed)
    return replace(record, fs=fs_new, **arrays, speed_rpm=speed,
                   metadata={**record.metadata, "resampled_from_hz": record.fs})


_AMPLITUDE_FIX = {
    "displacement": "a rotor cannot move beyond its air gap: check the unit (read_record(..., convert_units=True) "
                    "for mm/um), the sensor gain or the channel order",
    "current": "a control current beyond the bias drives one coil below zero: check the unit (mA?), that the "
               "bias is subtracted, or the amplifier gain",
    "test_signal": "a test signal beyond the bias saturates the bearing: check the unit (mA?) or lower the "
                   "excitation",
}


def _check_amplitudes(src: str, record: MeasurementRecord, params: RigParams, gap_multiple: float,
                      bias_multiple: float) -> None:
    planes = (params.bearing1, params.bearing1, params.bearing2, params.bearing2)  # x1, y1, x2, y2
    gap, bias = np.array([b.g0 for b in planes]), np.array([b.i0 for b in planes])
    for name, fix in _AMPLITUDE_FIX.items():
        base, factor, unit, what = ((gap, gap_multiple, "m", "air gap g0") if name == "displacement"
                                    else (bias, bias_multiple, "A", "bias current i0"))
        arr = np.abs(getattr(record, name))
        peak = arr.max(axis=0)
        bad = np.flatnonzero(peak > factor * base)
        if bad.size:
            a = int(bad[0])
            raise RecordError(src, name, f"|{name}| = {peak[a]:.4g} {unit} on axis {AXES[a]} at sample "
                              f"{int(np.argmax(arr[:, a]))}, {peak[a] / base[a]:.3g} x the {what} = "
                              f"{base[a]:g} {unit} of rig {params.name}",
                              f"expected at most {factor:g} x {what}; {fix}")


def _check_grid(src: str, record: MeasurementRecord, block: int) -> tuple[np.ndarray, bool]:
    """Excited grid frequencies, and whether the test signal is periodic in ``block``."""
    u = record.test_signal
    n_b = u.shape[0] // block
    if n_b < 2:
        raise RecordError(src, "test_signal", f"{u.shape[0]} samples", f"expected at least {2 * block} "
                          f"samples (two {block}-sample blocks of the {record.fs / block:g} Hz grid)")
    periodic = _deviation(u, block) <= PERIODIC_TOL
    blocks = u[: n_b * block].reshape(n_b, block, u.shape[1])
    power = np.mean(np.abs(np.fft.rfft(blocks, axis=1)) ** 2, axis=0)  # (bins, 4)
    power[0] = 0.0
    peak = power.max(axis=0)
    if np.any(peak <= 0):
        return np.zeros(0), periodic  # a dead axis: frf.estimate names the responses it cannot estimate
    excited = power >= EXCITED_REL * peak
    leak = float(np.max(np.sum(power * ~excited, axis=0) / np.sum(power, axis=0)))
    df = record.fs / block
    if not periodic:
        period = _period(u)
        if period is not None and period % block:  # (a cycle of several block-long multisines is fine)
            raise RecordError(src, "test_signal", f"a signal periodic in {period} samples (tones on a "
                              f"{record.fs / period:.4g} Hz grid)", _grid_fix(block, df))
        if leak > LEAKAGE_MAX:
            raise RecordError(src, "test_signal", f"{leak:.2g} of its power between the excited {df:g} Hz "
                              f"bins (off-grid tones leak)", _grid_fix(block, df))
    bins = np.flatnonzero(np.any(excited, axis=1))  # a zippered multisine: one axis per bin
    return bins * df, periodic


def _grid_fix(block: int, df: float) -> str:
    return (f"the discrepancy workflow cuts the record into {block}-sample blocks and uses the {df:g} Hz DFT "
            f"grid: excite with tones on multiples of {df:g} Hz, periodic in {block} samples "
            f"(amb_env.sim.signals.make_test_signal('multisine', block={block}))")


def _deviation(u: np.ndarray, lag: int) -> float:
    """Relative RMS difference between ``u`` and ``u`` shifted by ``lag`` samples."""
    a, b = u[lag:], u[:-lag]
    den = math.sqrt(0.5 * (np.sum(a**2) + np.sum(b**2)))
    return float(np.sqrt(np.sum((a - b) ** 2)) / den) if den > 0 else 0.0


def _period(u: np.ndarray) -> int | None:
    """Smallest period of ``u`` up to half of its first :data:`_PERIOD_SEARCH` samples, or None.

    Candidates come from the FFT autocorrelation (normalised > 0.99); the first one whose
    exact :func:`_deviation` is within :data:`PERIODIC_TOL` is returned.
    """
    x = u[:_PERIOD_SEARCH] - u[:_PERIOD_SEARCH].mean(axis=0)
    n = x.shape[0]
    spec = np.fft.rfft(x, 2 * n, axis=0)
    r = np.fft.irfft(np.abs(spec) ** 2, axis=0)[: n // 2 + 1].sum(axis=1)
    if r[0] <= 0:
        return None
    rho = r / r[0] * n / (n - np.arange(r.size))  # normalised by the overlap
    peaks = (rho[1:-1] >= rho[:-2]) & (rho[1:-1] >= rho[2:]) & (rho[1:-1] > 0.99)
    for lag in np.flatnonzero(peaks)[:200] + 1:
        if _deviation(x, int(lag)) <= PERIODIC_TOL:
            return int(lag)
    return None
