"""SynchronousBank: least-squares removal of the speed harmonics (detectors.synchronous)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from detectors.synchronous import (
    SynchronousBank,
    harmonic_frequencies,
    harmonic_ls,
    remove_speed_harmonics,
)

FS, N = 10_000.0, 500
TONES = np.arange(20.0, 1001.0, 20.0)
pytestmark = pytest.mark.numerics  # compares computation paths: tools/test.sh reruns it on a 2nd BLAS kernel


class _Flat:
    """Bank model with a constant frequency response."""

    def __init__(self, g: float) -> None:
        self.g = g

    def frequency_response(self, f: np.ndarray) -> np.ndarray:
        return np.full((len(f), 4, 4), self.g, complex)


@pytest.fixture(scope="module")
def u_period() -> np.ndarray:
    rng = np.random.default_rng(7)
    k = np.arange(N)
    ph = rng.uniform(0, 2 * np.pi, (4, len(TONES)))
    u = np.cos(2 * np.pi * TONES[None, :, None] * k / FS + ph[:, :, None]).sum(axis=1).T
    return u / u.std()


def _bank(u_period: np.ndarray, n_runs: int = 1, n_avg: int = 4, **kw) -> SynchronousBank:
    return SynchronousBank([_Flat(1e-6), _Flat(2e-6)], None, u_period, (540.0, 1000.0),
                           n_runs=n_runs, n_avg=n_avg, **kw)


def _periodic(rng: np.random.Generator, bank: SynchronousBank, n_blocks: int) -> np.ndarray:
    """Block-periodic signal on the excited bins only."""
    P = np.zeros((N // 2 + 1, 4), complex)
    P[bank.bins] = rng.standard_normal((bank.bins.size, 4)) + 1j * rng.standard_normal((bank.bins.size, 4))
    return np.tile(np.fft.irfft(P, n=N, axis=0), (n_blocks, 1))


def _harmonics(rng: np.random.Generator, speed_rpm: float, n_blocks: int) -> np.ndarray:
    t = np.arange(n_blocks * N) / FS
    return sum(np.cos(2 * np.pi * h * speed_rpm / 60 * t[:, None] + rng.uniform(0, 6.3, 4))
               * rng.uniform(0.5, 3.0, 4) for h in (1, 2, 3))


def _run(bank: SynchronousBank, y: np.ndarray) -> tuple[list, list]:
    bank.reset(np.arange(bank.n_runs))
    X, G = [], []
    for b in y.reshape(-1, N, 4):
        xa, ga = bank.push(np.broadcast_to(b, (bank.n_runs, N, 4)).copy(), np.arange(bank.n_runs))
        X.append(xa[0].copy())
        G.append(ga[0].copy())
    return X, G


def test_harmonic_frequencies_on_and_off_grid():
    fit, grid = harmonic_frequencies(3000.0, N, FS)
    np.testing.assert_allclose(fit, [50.0, 150.0])
    np.testing.assert_allclose(grid, [100.0])
    fit, grid = harmonic_frequencies(2500.0, N, FS)
    np.testing.assert_allclose(fit, [2500 / 60, 5000 / 60, 125.0])
    assert grid.size == 0


@pytest.mark.parametrize("speed", [2000.0, 2250.0, 2500.0, 2750.0, 3000.0])
def test_no_harmonics_ls_equals_dft(u_period, speed):
    rng = np.random.default_rng(1)
    bank = _bank(u_period)
    bank.set_speed(np.array([0]), np.array([speed]))
    assert bank.ls_plan(0) is not None
    y = _periodic(rng, bank, 8)
    X, G = _run(bank, y)
    ref = np.fft.rfft(y[:N], axis=0)[bank.bins]
    gref = bank.goertzel.spectrum(y[:N])
    for xa, ga in zip(X, G, strict=True):
        np.testing.assert_allclose(xa, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        np.testing.assert_allclose(ga, gref, rtol=0, atol=1e-12 * np.abs(gref).max())


@pytest.mark.parametrize("speed", [2000.0, 2250.0, 2500.0, 2750.0, 3000.0])
def test_off_grid_harmonics_removed_exactly(u_period, speed):
    rng = np.random.default_rng(2)
    bank = _bank(u_period)
    bank.set_speed(np.array([0]), np.array([speed]))
    plan = bank.ls_plan(0)
    y = _periodic(rng, bank, 10)
    t = np.arange(len(y)) / FS
    fit, _ = harmonic_frequencies(speed, N, FS)
    harm = sum(np.cos(2 * np.pi * f * t[:, None] + rng.uniform(0, 6.3, 4)) * 2.0 for f in fit)
    X, G = _run(bank, y + harm)
    ref = np.fft.rfft(y[:N], axis=0)[bank.bins]
    gref = bank.goertzel.spectrum(y[:N])
    plain = np.fft.rfft((y + harm)[3 * N: 4 * N], axis=0)[bank.bins]
    assert np.abs(plain - ref)[plan.keep].max() > 1e-2 * np.abs(ref).max()  # leakage is there
    for i, (xa, ga) in enumerate(zip(X, G, strict=True)):
        if not plan.use[min(i + 1, 4) - 1]:
            continue  # one block: not identifiable, plain average
        # 1e-9: the LS cancels leakage ~100x |ref| (amplitude-2 harmonics) in float64; measured
        # 3.4e-12 of |ref| (Haswell and Sandybridge alike: no BLAS-3 in it), 1.1e-13 for the Goertzel bins
        np.testing.assert_allclose(xa, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
        np.testing.assert_allclose(ga, gref, rtol=0, atol=1e-11 * np.abs(gref).max())
    # harmonics on the block grid (2x at 3000 rpm = 100 Hz): that bin is left out
    fb = bank.f[bank.bins]
    for f0 in harmonic_frequencies(speed, N, FS)[1]:
        assert not plan.keep[np.argmin(np.abs(fb - f0))]


@pytest.mark.parametrize("n_avg", [2, 4, 12])
def test_matches_lstsq_on_noisy_window(u_period, n_avg):
    rng = np.random.default_rng(3)
    bank = _bank(u_period, n_avg=n_avg)
    speed = 2500.0
    bank.set_speed(np.array([0]), np.array([speed]))
    nb = n_avg + 3
    y = _periodic(rng, bank, nb) + _harmonics(rng, speed, nb) + 0.3 * rng.standard_normal((nb * N, 4))
    X, _ = _run(bank, y)
    blocks = y.reshape(nb, N, 4)
    for i in range(1, nb):
        k = min(i + 1, n_avg)
        if not bank.ls_plan(0).use[k - 1]:
            continue
        ref, _ = harmonic_ls(blocks[i + 1 - k: i + 1], u_period, speed, FS)
        np.testing.assert_allclose(X[i], ref, rtol=0, atol=1e-10 * np.abs(ref).max())


def test_well_conditioned_at_four_blocks_not_at_one(u_period):
    bank = _bank(u_period)
    for speed in (2000.0, 2250.0, 2500.0, 2750.0, 3000.0):
        bank.set_speed(np.array([0]), np.array([speed]))
        p = bank.ls_plan(0)
        assert not p.use[0] and p.use[1:].all()
        assert p.keep.sum() >= bank.bins.size - 2
        assert p.inflation[p.keep].max() <= 1.5
        # bins used: the inflation criterion and the guard band (default guard_hz)
        fb = bank.f[bank.bins]
        guard = np.all([np.abs(fb - h * speed / 60) > bank.guard_hz for h in (1, 2, 3)], axis=0)
        np.testing.assert_array_equal(bank._weights[0] > 0, p.keep & guard)


def _assert_plain_average(bank, speed: float, rng) -> None:
    """At ``speed`` the bank has no LS plan and returns the plain 4-block spectrum average."""
    bank.set_speed(np.array([0]), np.array([speed]))
    assert bank.ls_plan(0) is None
    y = rng.standard_normal((6 * N, 4))
    X, _ = _run(bank, y)
    blocks = np.fft.rfft(y.reshape(6, N, 4), axis=1)[:, bank.bins]
    np.testing.assert_allclose(X[-1], blocks[2:].mean(axis=0), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("speed", [0.0, -1.0, float("nan")])
def test_unknown_speed_falls_back_to_plain_average(u_period, speed):
    rng = np.random.default_rng(4)
    bank = _bank(u_period)
    _assert_plain_average(bank, speed, rng)
    fb = bank.f[bank.bins]
    expect = np.ones(fb.size, bool)
    if np.isfinite(speed):
        for h in (1, 2, 3):
            expect &= np.abs(fb - h * speed / 60) > bank.guard_hz
    np.testing.assert_array_equal(bank._weights[0] > 0, expect)


def test_disabled_matches_previous_behaviour(u_period):
    rng = np.random.default_rng(5)
    bank = _bank(u_period, remove_harmonics=False)
    _assert_plain_average(bank, 2500.0, rng)
    fb = bank.f[bank.bins]
    assert np.all((bank._weights[0] > 0) == np.all(
        [np.abs(fb - h * 2500 / 60) > 25.0 for h in (1, 2, 3)], axis=0))


def test_batched_runs_with_different_speeds_match_single(u_period):
    rng = np.random.default_rng(6)
    speeds = np.array([2000.0, 2500.0, 0.0, 3000.0])
    multi = _bank(u_period, n_runs=4)
    multi.set_speed(np.arange(4), speeds)
    singles = [_bank(u_period) for _ in speeds]
    for b, s in zip(singles, speeds, strict=True):
        b.set_speed(np.array([0]), np.array([s]))
    y = [(_periodic(rng, multi, 7) + _harmonics(rng, max(s, 1500.0), 7)
          + 0.1 * rng.standard_normal((7 * N, 4))).reshape(7, N, 4) for s in speeds]
    sub = np.array([3, 1])
    for i in range(7):
        if i == 4:  # a subset of the runs
            std_m, tf_m = multi.step(np.stack([y[r][i] for r in sub]), sub)
            for j, r in enumerate(sub):
                std_s, tf_s = singles[r].step(y[r][i][None])
                np.testing.assert_allclose(std_m[j], std_s[0], rtol=1e-10)
                np.testing.assert_allclose(tf_m[j], tf_s[0], rtol=1e-10)
            continue
        if i == 5:  # the runs left out above missed block 4: align them
            for r in (0, 2):
                singles[r].step(y[r][4][None])
            multi.reset(np.array([0, 2]))
            for r in (0, 2):
                singles[r].reset(np.array([0]))
        std_m, tf_m = multi.step(np.stack([y[r][i] for r in range(4)]))
        for r in range(4):
            std_s, tf_s = singles[r].step(y[r][i][None])
            np.testing.assert_allclose(std_m[r], std_s[0], rtol=1e-10)
            np.testing.assert_allclose(tf_m[r], tf_s[0], rtol=1e-10)


def test_ls_lowers_the_residual_of_the_true_model(u_period):
    """No test response, only 1x-3x: the plain average keeps their leakage, the LS none."""
    rng = np.random.default_rng(8)
    speed = 2500.0
    y = _harmonics(rng, speed, 12) * 1e-6
    stds = {}
    for ls in (False, True):
        bank = SynchronousBank([_Flat(0.0)], None, u_period, (540.0,), n_avg=4,
                               remove_harmonics=ls, ls_guard_hz=0.0)
        bank.set_speed(np.array([0]), np.array([speed]))
        out = [bank.step(b[None])[0].max() for b in y.reshape(12, N, 4)]
        stds[ls] = max(out[3:])  # full windows (one block alone: plain average)
    assert stds[True] < 1e-9 * stds[False]


def test_remove_speed_harmonics_keeps_the_periodic_part(u_period):
    rng = np.random.default_rng(9)
    bank = _bank(u_period)
    p = _periodic(rng, bank, 10)
    h = _harmonics(rng, 2500.0, 10)
    np.testing.assert_allclose(remove_speed_harmonics(p + h, N, 2500.0, FS), p, atol=1e-9)
    np.testing.assert_array_equal(remove_speed_harmonics(p, N, float("nan"), FS), p)


def test_pipeline_cache_key_separates_filter_designs():
    """Extractors fitted with different balancing-noise records never share a cache file."""
    pipeline = importlib.import_module("detectors.pipeline")
    keys = {pipeline.PipelineConfig(noise_records=r).key() for r in ("harmonic_free", "raw")}
    assert len(keys) == 2
    assert pipeline.PipelineConfig().noise_records == "harmonic_free"


def test_new_test_signal_keeps_the_speeds(u_period):
    rng = np.random.default_rng(10)
    bank = _bank(u_period, n_runs=3)
    bank.set_speed(np.arange(3), np.array([2500.0, 0.0, 3000.0]))
    y = rng.standard_normal((3, N, 4))
    for _ in range(5):
        bank.step(y)
    U = np.fft.rfft(u_period, axis=0)
    U[::2] = 0.0  # every other tone
    bank.set_test_signal(np.fft.irfft(U, n=N, axis=0), (540.0,))
    assert bank.bins.size == 25
    assert [bank.ls_plan(r) is not None for r in range(3)] == [True, False, True]
    for _ in range(5):
        std, tf = bank.step(y)
    assert std.shape == (3, 2, 4) and tf.shape == (3, 1, 4)
    assert np.isfinite(std).all() and np.isfinite(tf).all()


def test_step_kernel_equals_the_numpy_path(u_period):
    """``step`` (numba kernel after the transforms) against ``push`` + ``residual_std``
    (numpy): partial and full windows, runs with and without a harmonic plan, subsets of
    runs in any order, resets and speed changes."""
    rng = np.random.default_rng(11)
    fast, ref = _bank(u_period, n_runs=5), _bank(u_period, n_runs=5)
    speeds = np.array([3000.0, 0.0, 2250.0, 2750.0, 3000.0])  # run 1: no plan (plain average)
    for b in (fast, ref):
        b.set_speed(np.arange(5), speeds)
    assert fast._ls_run.tolist() == [True, False, True, True, True]
    for step in range(14):
        runs = np.arange(5) if step % 3 else rng.permutation(5)[:3]
        if step == 7:
            for b in (fast, ref):
                b.reset(np.array([2]))
                b.set_speed(np.array([2]), np.array([0.0]))
        y = 1e-6 * rng.standard_normal((runs.size, N, 4)) + 1e-6 * _harmonics(rng, 2500.0, 1)[None]
        std, tf = fast.step(y, runs)
        X_avg, G_avg = ref.push(y, runs)
        np.testing.assert_allclose(std, ref.residual_std(X_avg, runs), rtol=1e-12, atol=0)
        np.testing.assert_allclose(tf, G_avg / ref.U_sig, rtol=1e-12, atol=1e-12 * np.abs(tf).max())
        assert np.array_equal(fast._count, ref._count)


MAINS = (50.0, 100.0, 150.0, 200.0, 250.0, 300.0)


def test_line_frequencies_merge_and_split_on_grid():
    """Blade-pass order and mains lines: coinciding lines are fitted once, on-grid ones split off."""
    fit, grid = harmonic_frequencies(3000.0, N, FS, (1, 2, 3, 5), MAINS)
    np.testing.assert_allclose(fit, [50.0, 150.0, 250.0])  # 1x = 50 Hz, 5x = 250 Hz coincide
    np.testing.assert_allclose(grid, [100.0, 200.0, 300.0])
    fit, grid = harmonic_frequencies(2500.0, N, FS, (1, 2, 3, 5), MAINS)
    np.testing.assert_allclose(fit, sorted([2500 / 60, 5000 / 60, 125.0, 12500 / 60, 50.0, 150.0, 250.0]))


@pytest.mark.parametrize("speed", [2500.0, 3000.0])
def test_blade_pass_and_mains_lines_removed_exactly(u_period, speed):
    """Periodic test response + speed harmonics + blade pass (5x) + mains 50..300 Hz: the LS
    estimate equals the periodic part on the kept bins (to 1e-9 of it, as for the speed
    harmonics above), the excited bins at 100/200/300 Hz are left out; without ``lines_hz``
    the mains leakage stays (at 2500 rpm; at 3000 rpm 50/150/250 Hz are the 1x/3x/5x lines)."""
    rng = np.random.default_rng(4)
    bank = _bank(u_period, harmonics=(1, 2, 3, 5), lines_hz=MAINS)
    bank.set_speed(np.array([0]), np.array([speed]))
    plan = bank.ls_plan(0)
    y = _periodic(rng, bank, 10)
    t = np.arange(len(y)) / FS
    lines = [h * speed / 60 for h in (1, 2, 3, 5)] + [f for f in MAINS if f % 20]  # off-grid ones
    tones = sum(np.cos(2 * np.pi * f * t[:, None] + rng.uniform(0, 6.3, 4)) * 1.5 for f in lines)
    X, _ = _run(bank, y + tones)
    ref = np.fft.rfft(y[:N], axis=0)[bank.bins]
    fb = bank.f[bank.bins]
    for f0 in (100.0, 200.0, 300.0):
        assert not plan.keep[np.argmin(np.abs(fb - f0))]
    np.testing.assert_allclose(X[-1][plan.keep], ref[plan.keep], rtol=0, atol=1e-9 * np.abs(ref).max())
    if speed == 3000.0:
        return
    plain = _bank(u_period, harmonics=(1, 2, 3, 5))
    plain.set_speed(np.array([0]), np.array([speed]))
    Xp, _ = _run(plain, y + tones)
    assert np.abs(Xp[-1] - ref)[plan.keep].max() > 1e-3 * np.abs(ref).max()
