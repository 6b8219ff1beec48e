"""Generalised Goertzel vs numpy.fft and a direct DTFT; LMS vs Goertzel (paper Fig. 10)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import dlsim

from detectors.goertzel import (
    GoertzelBank,
    dtft,
    goertzel_reference,
    transfer_factors,
    transfer_matrix,
)
from detectors.lms import LmsConfig, goertzel_hold_trace, lms_transfer_trace, settling_samples
from detectors.synthetic import fault_family

FS = 10_000.0
N = 500


@pytest.fixture(scope="module")
def block() -> np.ndarray:
    return np.random.default_rng(1).standard_normal((N, 8))


@pytest.mark.numerics
def test_reference_matches_fft_on_grid(block):
    X = np.fft.rfft(block[:, 0]) * 2 / N
    for k in (0, 1, 5, 14, 32, 49, 200):
        G = goertzel_reference(block[:, 0], k * FS / N, FS)
        assert abs(G - X[k]) <= 1e-10 * np.max(np.abs(X))


@pytest.mark.numerics
@settings(max_examples=30, deadline=None)
@given(f=st.floats(1.0, 4999.0), n=st.integers(8, 700))
def test_reference_matches_dtft_off_grid(f, n):
    x = np.random.default_rng(n).standard_normal(n)
    G = goertzel_reference(x, f, FS)
    D = dtft(x, [f], FS)[0]
    assert abs(G - D) <= 1e-10 * max(abs(D), np.linalg.norm(x) / n)


@pytest.mark.numerics
def test_bank_matches_fft_and_dtft(block):
    grid = (20.0, 240.0, 620.0, 1000.0)
    X = np.fft.rfft(block, axis=0) * 2 / N
    S = GoertzelBank(grid, FS, N).spectrum(block)
    idx = [int(f * N / FS) for f in grid]
    np.testing.assert_allclose(S, X[idx], rtol=0, atol=1e-12 * np.abs(X).max())
    off = (33.3, 251.7, 987.65)
    S = GoertzelBank(off, FS, N).spectrum(block)
    D = dtft(block, off, FS)
    assert np.max(np.abs(S - D)) <= 1e-10 * np.max(np.abs(D))
    for j, f in enumerate(off):
        assert abs(goertzel_reference(block[:, 3], f, FS) - S[j, 3]) <= 1e-10 * abs(D).max()


@pytest.mark.numerics
def test_bank_batched_equals_loop(block):
    gb = GoertzelBank((240.0, 620.0), FS, N)
    runs = np.stack([block, 2 * block, -block])
    S = gb.spectrum(runs)
    assert S.shape == (3, 2, 8)
    for r in range(3):
        np.testing.assert_allclose(S[r], gb.spectrum(runs[r]), rtol=1e-13)


def test_bank_validation():
    with pytest.raises(ValueError):
        GoertzelBank((6000.0,), FS, N)
    with pytest.raises(ValueError):
        GoertzelBank((100.0,), FS, N).spectrum(np.zeros((499, 4)))


def _multisine(n_samples: int, freqs: tuple[float, ...], amps: tuple[float, ...]) -> np.ndarray:
    k = np.arange(n_samples)
    cols = [
        sum(
            a * np.cos(2 * np.pi * f * k / FS + (j + 1) * (i + 1))
            for i, (f, a) in enumerate(zip(freqs, amps, strict=True))
        )
        for j in range(4)
    ]
    return np.stack(cols, axis=1)


def _phasors(freq_idx: int) -> np.ndarray:
    return np.exp(1j * (np.arange(4) + 1) * (freq_idx + 1))


def test_transfer_factors_match_true_system():
    sys = fault_family()["reference"]
    freqs = (240.0, 620.0)
    u = _multisine(5 * N, freqs, (1.0, 0.7))
    y = sys.simulate(u)
    T = transfer_factors(u[-N:], y[-N:], freqs, FS)
    H = sys.frequency_response(freqs)
    for i in range(2):
        expect = (H[i] @ _phasors(i)) / _phasors(i)
        np.testing.assert_allclose(T[i], expect, rtol=2e-3)


def test_transfer_matrix_recovers_h():
    sys = fault_family()["reference"]
    rng = np.random.default_rng(3)
    f = 240.0
    k = np.arange(6 * N)
    us, ys = [], []
    for _ in range(5):
        ph = rng.uniform(0, 2 * np.pi, 4)
        u = np.cos(2 * np.pi * f * k[:, None] / FS + ph)
        us.append(u[-N:])
        ys.append(sys.simulate(u)[-N:])
    H = transfer_matrix(np.stack(us), np.stack(ys), [f], FS)[0]
    np.testing.assert_allclose(H, sys.frequency_response([f])[0], rtol=1e-3, atol=1e-3 * 1e-5)


def test_lms_slower_and_noisier_than_goertzel():
    fam = fault_family()
    ref, flt = fam["reference"], fam["dry_run"]
    freqs = (240.0, 620.0)
    u = _multisine(30_000, freqs, (1.0, 0.7))
    ks = 6000  # a block boundary
    _, y1, x1 = dlsim((ref.A, ref.B, ref.C, ref.D, ref.dt), u[:ks])
    x_next = ref.A @ x1[-1] + ref.B @ u[ks - 1]
    _, y2, _ = dlsim((flt.A, flt.B, flt.C, flt.D, flt.dt), u[ks:], x0=x_next)
    y = np.vstack([y1, y2]) + np.random.default_rng(0).standard_normal((30_000, 4)) * 1e-7
    final = (flt.frequency_response([240.0])[0] @ _phasors(0)) / _phasors(0)
    before = (ref.frequency_response([240.0])[0] @ _phasors(0)) / _phasors(0)
    L = lms_transfer_trace(u, y, LmsConfig(240.0, FS))
    G = goertzel_hold_trace(u, y, 240.0, FS, N)
    axes = [a for a in range(4) if abs(final[a] - before[a]) > 0.2 * abs(final[a])]
    assert axes, "the fault must move the transfer factor on some axis"
    for a in axes:
        s_g = settling_samples(G[ks:, a], final[a])
        s_l = settling_samples(L[ks:, a], final[a])
        assert s_g == N - 1  # first estimate after one block, already inside 5 %
        assert s_l > 1.3 * s_g
        noise_l = np.sqrt(np.mean(np.abs(L[ks + 4000 :, a] - final[a]) ** 2))
        noise_g = np.sqrt(np.mean(np.abs(G[ks + 4000 :: N, a] - final[a]) ** 2))
        print(f"axis {a}: settle LMS {s_l} vs Goertzel {s_g}; rms ratio {noise_l / noise_g:.2f}")
        assert noise_l > 1.3 * noise_g
