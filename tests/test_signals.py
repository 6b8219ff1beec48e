"""Tests of the AMB excitation signals (amb_env.sim.signals)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import hilbert

from amb_env.sim.signals import (
    Chirp,
    ExcitationSignal,
    Multisine,
    Prbs,
    Sines,
    make_test_signal,
)

FS, N = 10_000.0, 500


def _all_signals() -> list:
    return [Multisine(), Multisine(phases="schroeder"), Prbs(), Prbs(nbits=7, clock_divider=3),
            Chirp(), Sines(freqs_hz=(100.0, 240.0))]


@pytest.mark.parametrize("phases", ["random", "schroeder"])
@pytest.mark.parametrize("kind", ["peak", "rms"])
def test_multisine_energy_only_in_excited_bins(phases, kind):
    sig = Multisine(amplitude_a=(0.25, 0.1, 0.2, 0.3), phases=phases, amplitude_kind=kind)
    x = sig.generate(N)
    spec = np.abs(np.fft.rfft(x, axis=0))  # (N/2+1, 4)
    bins = np.round(sig.tones_hz / (FS / N)).astype(int)
    np.testing.assert_allclose(bins * FS / N, sig.tones_hz, rtol=0, atol=0)
    mask = np.zeros(spec.shape[0], bool)
    mask[bins] = True
    assert spec[~mask].max() <= 1e-9 * spec[mask].max()
    # equal tone amplitudes on every axis
    assert np.ptp(spec[mask], axis=0).max() <= 1e-9 * spec[mask].max()


def test_multisine_band_and_amplitude():
    sig = Multisine(amplitude_a=0.25)
    assert sig.tones_hz[0] == 20.0 and sig.tones_hz[-1] == 1000.0
    assert len(sig.tones_hz) == 50
    np.testing.assert_allclose(np.abs(sig.generate(N)).max(axis=0), 0.25, rtol=1e-12)
    rms = Multisine(amplitude_a=0.1, amplitude_kind="rms").generate(N)
    np.testing.assert_allclose(np.sqrt(np.mean(rms**2, axis=0)), 0.1, rtol=1e-12)
    assert sig.amplitude_a == (0.25, 0.25, 0.25, 0.25)


def test_multisine_periodic_in_block():
    x = Multisine().generate(3 * N)
    np.testing.assert_array_equal(x[:N], x[N:2 * N])
    np.testing.assert_array_equal(x[:N], x[2 * N:])


@pytest.mark.parametrize("sig", _all_signals(), ids=lambda s: type(s).__name__)
def test_continuity_across_calls(sig):
    whole = sig.generate(1000)
    parts = np.vstack([sig.generate(500), sig.generate(500, start_sample=500)])
    np.testing.assert_array_equal(whole, parts)
    np.testing.assert_array_equal(sig.generate(37, start_sample=963), whole[963:])
    assert whole.shape == (1000, 4)
    assert isinstance(sig, ExcitationSignal)


@pytest.mark.parametrize("cls", [Multisine, Prbs, Chirp, Sines])
def test_seed_determinism(cls):
    a, b, c = cls(seed=1).generate(2000), cls(seed=1).generate(2000), cls(seed=2).generate(2000)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_multisine_axes_have_different_phases():
    x = Multisine().generate(N)
    for a in range(1, 4):
        assert not np.allclose(x[:, 0], x[:, a])
    s = Multisine(phases="schroeder").generate(N)
    corr = np.corrcoef(s.T)
    assert np.abs(corr - np.eye(4)).max() < 0.1


def test_prbs_levels_and_period():
    sig = Prbs(amplitude_a=(0.25, 0.1, 0.0, 0.3), nbits=6, clock_divider=2)
    x = sig.generate(3 * sig.period_samples)
    assert sig.period_samples == 63 * 2
    for a, amp in enumerate(sig.amplitude_a):
        assert set(np.unique(x[:, a])) <= {-amp, amp}
    np.testing.assert_array_equal(x[:126], x[126:252])
    assert np.all(x[0::2] == x[1::2])  # held for the clock divider
    assert sig.tones_hz.min() > 0 and sig.tones_hz.max() <= FS / 2
    assert len({tuple(col) for col in (x[:126] > 0).T}) == 4  # different shifts per axis


def test_chirp_instantaneous_frequency_range():
    sig = Chirp(f0=50.0, f1=500.0, duration_s=0.5, stagger=False)
    fi = sig.instantaneous_frequency_hz(sig.period_samples)
    assert fi.min() == pytest.approx(50.0) and fi.max() == pytest.approx(500.0, rel=1e-3)
    x = sig.generate(sig.period_samples)[:, 0]
    phase = np.unwrap(np.angle(hilbert(x)))
    f_est = np.diff(phase) * FS / (2 * np.pi)
    win = 100  # average out the Hilbert-transform ripple
    f_avg = np.convolve(f_est, np.ones(win) / win, mode="valid")
    f_ref = np.convolve(fi[:-1, 0], np.ones(win) / win, mode="valid")
    mid = slice(500, 4000)
    np.testing.assert_allclose(f_avg[mid], f_ref[mid], atol=2.0)
    assert np.abs(x).max() <= 0.25 + 1e-12


def test_chirp_stagger_delays_axes():
    sig = Chirp(duration_s=0.4)
    fi = sig.instantaneous_frequency_hz(4000)
    assert fi[1000, 1] == pytest.approx(sig.f0)
    assert sig.tones_hz.size == 0


def test_sines_on_grid_and_off_grid_raises():
    sig = make_test_signal("sine:100,240")
    assert isinstance(sig, Sines)
    np.testing.assert_array_equal(sig.tones_hz, [100.0, 240.0])
    with pytest.raises(ValueError, match=r"105 Hz.*100 Hz and 120 Hz"):
        make_test_signal("sine:105")
    snapped = make_test_signal("sine:105", snap=True)
    np.testing.assert_array_equal(snapped.tones_hz, [100.0])


@pytest.mark.parametrize(
    ("spec", "pattern"),
    [
        ("foo", r"unknown test signal 'foo'.*multisine, zippered, prbs, chirp"),
        ("sine:", r"1 or 2 frequencies"),
        ("sine:1,2,3", r"1 or 2 frequencies"),
        ("sine:abc", r"'abc' is not a number"),
        ("prbs:7", r"takes no ':' parameters"),
        ("sine:6000", r"freqs_hz = 6000.*fs/2"),
        ("sine:100,100", r"distinct"),
    ],
)
def test_spec_parsing_errors(spec, pattern):
    with pytest.raises(ValueError, match=pattern):
        make_test_signal(spec)


def test_factory_kinds():
    assert isinstance(make_test_signal("multisine", amplitude_a=0.1), Multisine)
    assert isinstance(make_test_signal("PRBS"), Prbs)
    assert isinstance(make_test_signal("chirp"), Chirp)
    assert make_test_signal("multisine", f_hi=200.0).tones_hz[-1] == 200.0


@pytest.mark.parametrize(
    ("factory", "pattern"),
    [
        (lambda: Multisine(amplitude_a=-0.1), r"amplitude_a = -0.1.*>= 0"),
        (lambda: Multisine(amplitude_a=(1, 2)), r"amplitude_a.*4 values"),
        (lambda: Multisine(f_hi=6000.0), r"f_hi = 6000.*fs/2"),
        (lambda: Multisine(f_lo=500.0, f_hi=100.0), r"f_hi = 100.*>= f_lo"),
        (lambda: Multisine(f_lo=21.0, f_hi=39.0), r"no grid line"),
        (lambda: Multisine(fs=0.0), r"fs = 0.0.*> 0"),
        (lambda: Multisine(phases="bad"), r"phases = 'bad'"),
        (lambda: Multisine(block=0), r"block = 0"),
        (lambda: Prbs(nbits=1), r"nbits = 1"),
        (lambda: Prbs(clock_divider=0), r"clock_divider = 0"),
        (lambda: Chirp(f1=float("nan")), r"f1 = nan"),
        (lambda: Chirp(duration_s=0.0), r"duration_s = 0.0"),
        (lambda: Sines(freqs_hz=()), r"1 or 2 frequencies"),
        (lambda: Multisine().generate(0), r"n_samples\) = 0"),
        (lambda: Multisine().generate(10, start_sample=-1), r"start_sample\) = -1"),
    ],
)
def test_invalid_parameters(factory, pattern):
    with pytest.raises(ValueError, match=pattern):
        factory()
