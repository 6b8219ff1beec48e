"""Per-bin noise weights of the synchronous bank (detectors/bin_weights.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import freqz, lfilter

from detectors.bin_weights import BinWeights, design_bank_noise_weights
from detectors.pipeline import FeatureExtractor, PipelineConfig
from detectors.statespace import DiscreteStateSpace

N, FS = 500, 1e4


def _multisine(seed: int = 0) -> np.ndarray:
    """One block of a 20-1000 Hz multisine on 4 axes (every 20 Hz bin excited)."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) / FS
    k = np.arange(1, 51)
    ph = rng.uniform(0, 2 * np.pi, (4, k.size))
    return np.stack([np.sum(np.cos(2 * np.pi * 20.0 * k[:, None] * t + ph[a][:, None]), 0) for a in range(4)], 1)


def test_response_exact_on_grid_loglinear_between_and_held_outside():
    f = np.array([20.0, 40.0, 60.0])
    w = np.array([[1.0, 2.0], [4.0, 2.0], [0.5, 2.0]])
    bw = BinWeights(f, w)
    assert np.array_equal(bw.response(f).real, w)
    assert bw.response([30.0])[0, 0].real == pytest.approx(2.0)  # geometric mean of 1 and 4
    assert np.array_equal(bw.response([5.0, 900.0]).real, w[[0, -1]])
    assert bw.n_axes == 2


@pytest.mark.parametrize("f, w, match", [
    ([20.0, 10.0], [[1.0], [1.0]], "strictly increasing"),
    ([20.0, 40.0], [[1.0], [0.0]], "finite and > 0"),
    ([20.0, 40.0], [[1.0], [np.nan]], "finite and > 0"),
    ([20.0, 40.0], [1.0, 1.0], "shape"),
])
def test_bad_weights_are_refused(f, w, match):
    with pytest.raises(ValueError, match=match):
        BinWeights(np.array(f), np.array(w))


def test_weights_whiten_coloured_noise_against_the_filter_response():
    """Noise through a known low-pass (scipy.signal.freqz gives |G|): the weights are
    1/|G| up to a constant, so weight x noise amplitude is flat over the bins."""
    rng = np.random.default_rng(1)
    u = _multisine()
    b, a = [1.0], [1.0, -0.95]  # |G| falls 12x from 20 Hz to 1 kHz
    recs = []
    for _ in range(6):
        e = lfilter(b, a, rng.standard_normal((60 * N, 4)), axis=0) * 1e-6
        recs.append(np.tile(u * 1e-6, (60, 1)) + e)  # periodic test response + noise
    bw = design_bank_noise_weights(recs, u, speed_rpm=0.0, n_avg=4, harmonics=(), skip=4)
    _, g = freqz(b, a, worN=2 * np.pi * bw.f / FS)
    flat = bw.w * np.abs(g)[:, None]
    flat /= np.median(flat, axis=0)
    # 6 records x 52 window estimates (overlapping by 3/4): ~80 independent ones per bin,
    # so the amplitude estimate scatters by ~1/sqrt(2*80) = 8 %; 4 sigma is 32 %
    assert np.max(np.abs(flat - 1)) < 0.32
    assert np.ptp(np.log(bw.w)) > np.log(5)  # the weights really follow the colour


def test_noise_free_records_are_refused_with_the_fix():
    u = _multisine()
    with pytest.raises(ValueError, match="no scatter"):
        design_bank_noise_weights([np.tile(u, (12, 1))], u, 0.0, 4, harmonics=())
    with pytest.raises(ValueError, match="blocks needed"):
        design_bank_noise_weights([np.tile(u, (5, 1))], u, 0.0, 4, harmonics=())


def test_extractor_file_keeps_bin_weights(tmp_path):
    rng = np.random.default_rng(2)
    A = np.diag([0.5, -0.3])
    m = DiscreteStateSpace(A, rng.standard_normal((2, 4)), rng.standard_normal((4, 2)), np.zeros((4, 4)), 1 / FS)
    bw = BinWeights(np.arange(20.0, 1001.0, 20.0), rng.uniform(0.5, 2.0, (50, 4)))
    cfg = PipelineConfig(balancing="bins", guard_hz=0.0)
    ex = FeatureExtractor(cfg, {"reference": m, "wear": m}, bw, _multisine(), [100.0, 300.0])
    ex.save(tmp_path / "ex.npz")
    back = FeatureExtractor.load(tmp_path / "ex.npz")
    assert isinstance(back.balancing, BinWeights)
    assert np.array_equal(back.balancing.w, bw.w) and np.array_equal(back.balancing.f, bw.f)
    assert back.config == cfg
