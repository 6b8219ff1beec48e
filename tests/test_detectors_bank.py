"""Multi-model bank, periodic fast path, balancing filter and feature separation."""

from __future__ import annotations

import numpy as np
import pytest

from detectors.balancing import (
    BalancingFilter,
    band_flatness_db,
    block_noise_spectrum,
    design_balancing_filter,
    design_noise_balancing_filter,
)
from detectors.classify import ClassifierConfig, fit_classifier
from detectors.multimodel import ModelBank, PeriodicBank, residual_power
from detectors.separation import pair_distance, separation
from detectors.synthetic import fault_family

FS, N = 10_000.0, 500
F_DENSE = np.linspace(5.0, 2000.0, 800)


@pytest.fixture(scope="module")
def family():
    return fault_family()


@pytest.fixture(scope="module")
def u_period() -> np.ndarray:
    rng = np.random.default_rng(7)
    k = np.arange(N)
    freqs = np.arange(20.0, 1001.0, 20.0)
    ph = rng.uniform(0, 2 * np.pi, (4, len(freqs)))
    u = np.cos(2 * np.pi * freqs[None, :, None] * k / FS + ph[:, :, None]).sum(axis=1).T
    return u / u.std()


@pytest.fixture(scope="module")
def balancing(family) -> BalancingFilter:
    return design_balancing_filter(family["reference"].frequency_response(F_DENSE), F_DENSE, FS)


@pytest.mark.numerics
def test_bank_matches_dlsim_across_blocks(family):
    rng = np.random.default_rng(0)
    u = rng.standard_normal((3 * N, 4))
    bank = ModelBank(family)
    y_plant = np.zeros((3 * N, 4))
    res = np.concatenate(
        [bank.step(u[b * N : (b + 1) * N], y_plant[b * N : (b + 1) * N]) for b in range(3)], axis=1
    )
    for i, m in enumerate(family.values()):
        np.testing.assert_allclose(-res[i], m.simulate(u), rtol=1e-9, atol=1e-9 * 1e-5)


@pytest.mark.numerics
def test_bank_batched_runs(family):
    rng = np.random.default_rng(1)
    u = rng.standard_normal((2, N, 4))
    y = rng.standard_normal((2, N, 4)) * 1e-6
    batched = ModelBank(family, n_runs=2).step(u, y)
    for r in range(2):
        np.testing.assert_allclose(batched[r], ModelBank(family).step(u[r], y[r]), rtol=1e-12)
    assert batched.shape == (2, 4, N, 4)


def test_matching_model_has_smallest_feature(family, u_period, balancing):
    plant = family["wear"]
    u = np.tile(u_period, (6, 1))
    y = plant.simulate(u)
    bank = ModelBank(family, balancing)
    for b in range(6):
        bank.step(u[b * N : (b + 1) * N], y[b * N : (b + 1) * N])
    feat = bank.features(per_axis=False)
    assert feat.shape == (4,)
    assert np.argmin(feat) == list(family).index("wear")
    assert feat[list(family).index("wear")] < 1e-3 * feat.max()


@pytest.mark.numerics
def test_periodic_fast_path_equals_bank(family, u_period, balancing):
    u = np.tile(u_period, (30, 1))
    y = family["dry_run"].simulate(u) + 1e-8 * np.random.default_rng(2).standard_normal(u.shape)
    bank, fast = ModelBank(family, balancing), PeriodicBank(family, u_period, balancing)
    for b in range(30):
        r_slow = bank.step(u[b * N : (b + 1) * N], y[b * N : (b + 1) * N])
        r_fast = fast.step(y[b * N : (b + 1) * N])
    scale = np.abs(r_slow).max()
    # 3e-5: steady-state frequency responses vs simulated filters of lightly damped models; the
    # difference plateaus (20-60 blocks) at a rounding floor that depends on the BLAS kernel:
    # measured 2.2e-7 (Haswell), 8e-8 (Sandybridge) of the scale
    np.testing.assert_allclose(r_fast, r_slow, rtol=0, atol=3e-5 * scale)


def test_balancing_filter_flattens_reference(family, balancing):
    H = family["reference"].frequency_response(F_DENSE)
    before, after = band_flatness_db(balancing, H, F_DENSE, (20.0, 1000.0), smooth_octaves=1.0)
    assert after < 6.0  # octave-band levels of |W H_ref| within ±3 dB over 20-1000 Hz
    assert before > after + 20.0
    for a, b in zip(balancing.a, balancing.b, strict=True):
        assert np.max(np.abs(np.roots(a))) < 1.0  # stable
        assert np.max(np.abs(np.roots(b))) < 1.0  # minimum phase


def _features_by_class(family, u_period, balancing, n_blocks=25):
    fast = PeriodicBank(family, u_period, balancing)
    rng = np.random.default_rng(3)
    u = np.tile(u_period, (n_blocks + 10, 1))
    out = {}
    for name, plant in family.items():
        # disturbance forces enter like the test signal (low-pass through the plant),
        # plus a little white sensor noise
        y = plant.simulate(u + 0.3 * rng.standard_normal(u.shape))
        y = y + 1e-3 * y.std() * rng.standard_normal(y.shape)
        fast.reset()
        feats = [
            np.sqrt(np.mean(fast.features(y[b * N : (b + 1) * N]) ** 2, axis=-1))
            for b in range(n_blocks + 10)
        ]
        out[name] = np.log(np.array(feats[10:]))
    return out


def test_balancing_filter_improves_separation(family, u_period, balancing):
    without = separation(_features_by_class(family, u_period, None))
    with_f = separation(_features_by_class(family, u_period, balancing))
    print(
        f"worst-pair Bhattacharyya: without {without.worst:.3g} {without.worst_pair}, "
        f"with {with_f.worst:.3g} {with_f.worst_pair}"
    )
    assert with_f.worst > 2 * without.worst


def test_separation_measures_known_values():
    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 1, (4000, 2)), rng.normal([2, 0], 1, (4000, 2))
    assert pair_distance(a, b, "fisher") == pytest.approx(2.0, rel=0.1)  # 4 / (1 + 1)
    assert pair_distance(a, b) == pytest.approx(0.5, rel=0.1)  # Δμ²/8
    with pytest.raises(ValueError):
        separation({"a": a})


def test_residual_power_sums_axes_model_major():
    std = np.array([[1e-6, 2e-6, 0.0 + 1e-9, 3e-6, 1e-6, 1e-6, 1e-6, 1e-6]])  # 2 models, 4 axes
    p = residual_power(np.log(std), 2)
    np.testing.assert_allclose(p, [[1 + 4 + 1e-6 + 9, 4.0]], rtol=1e-12)  # [µm²]
    with pytest.raises(ValueError):
        residual_power(np.zeros((3, 7)), 2)


def _log_std_blocks(rng, plant: int, n: int, delta: float, m: int = 200) -> np.ndarray:
    """``log`` std per axis (4 axes) of two models' residuals ``n + d_i``: model ``plant``
    matches, the other is off by ``delta · v`` (unit-norm ``v``); the common noise ``n``
    has a block-to-block level that varies by 30 % (log-normal), like the unbalance
    leakage on the rig."""
    v = np.sin(0.7 * np.arange(m))
    v /= np.linalg.norm(v)
    out = []
    for _ in range(n):
        noise = rng.normal(0, 1 / np.sqrt(m), m) * np.exp(0.3 * rng.normal())
        e = [noise + (i != plant) * delta * v for i in range(2)]
        out.append(np.log(np.concatenate([x.reshape(4, -1).std(axis=1) for x in e])))
    return np.array(out)


def test_residual_power_beats_log_std_under_common_noise():
    """A common noise term cancels in power differences, not in log differences.

    Golden values (seed 0, 400 blocks per class, level 0.999, this setup): accuracy
    0.976 on residual power per model, 0.746 on ``log`` std per model and axis.
    """
    rng = np.random.default_rng(0)
    tr = {c: _log_std_blocks(rng, k, 400, 0.5) for k, c in enumerate("ab")}
    te = {c: _log_std_blocks(rng, k, 400, 0.5) for k, c in enumerate("ab")}
    acc = {}
    for name, fn in (("log", lambda x: x), ("power", lambda x: residual_power(x, 2))):
        clf = fit_classifier({c: fn(x) for c, x in tr.items()}, ClassifierConfig(level=0.999))
        acc[name] = np.mean([np.mean(np.array(clf.predict(fn(x))) == c) for c, x in te.items()])
    assert acc["power"] >= 0.95
    assert acc["log"] <= 0.8


def _coloured_records(n_rec: int = 6, n_blocks: int = 24, seed: int = 0):
    """Multisine response (large, periodic) plus noise coloured by a 2nd-order low-pass
    resonance at 300 Hz; returns records, one test period and the noise filter."""
    from scipy.signal import butter, lfilter

    rng = np.random.default_rng(seed)
    t = np.arange(N) / 1e4
    tones = np.arange(20.0, 1001.0, 20.0)
    u = np.stack([np.sum(np.cos(2 * np.pi * tones[:, None] * t + rng.uniform(0, 6.3, (50, 1))),
                         axis=0) for _ in range(4)], axis=1)
    b, a = butter(2, 300.0, fs=1e4)
    recs = []
    for _ in range(n_rec):
        noise = lfilter(b, a, rng.standard_normal((n_blocks * N, 4)), axis=0)
        recs.append(np.tile(10 * u, (n_blocks, 1)) + noise)
    return recs, u, (b, a)


def test_block_noise_spectrum_ignores_the_periodic_response():
    from scipy.signal import freqz

    recs, u, (b, a) = _coloured_records()
    f, amp = block_noise_spectrum(recs, u, speed_rpm=0.0, guard_hz=10.0)  # keeps 20 Hz
    assert f[0] == 20.0 and f[-1] == 1000.0 and amp.shape == (50, 4)
    expected = np.abs(freqz(b, a, worN=f, fs=1e4)[1]) * np.sqrt(N)  # rfft of unit white noise
    ratio = amp / expected[:, None]
    assert np.all(np.abs(np.median(ratio, axis=0) - 1) < 0.05)  # 6·20 blocks per bin
    assert np.all((ratio > 0.7) & (ratio < 1.3))


def test_noise_balancing_filter_whitens_the_residual_noise():
    recs, u, _ = _coloured_records()
    W = design_noise_balancing_filter(recs, u, speed_rpm=0.0)
    f, amp = block_noise_spectrum(recs, u, speed_rpm=0.0)
    sel = f >= 100.0  # away from the band edge
    spread = lambda x: 20 * np.log10(x[sel].max(0) / x[sel].min(0))  # noqa: E731
    assert np.all(spread(amp) > 15.0)  # the noise falls by > 15 dB over 100-1000 Hz
    assert np.all(spread(np.abs(W.response(f)) * amp) < 4.0)  # within ±2 dB after W
    for ai, bi in zip(W.a, W.b, strict=True):
        assert np.max(np.abs(np.roots(ai))) < 1.0 and np.max(np.abs(np.roots(bi))) < 1.0
