"""Rig simulator: determinism, continuous fault switching, frequency response, disturbances."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from amb_env.channels import FAULT_STATES
from amb_env.model.analysis import freq_response
from amb_env.model.build import full_loop
from amb_env.model.rigs import OperatingPoint, rig
from amb_env.model.variants import SEVERITY_GRID, snap_operating_point
from amb_env.sim.disturbances import DisturbanceConfig, DisturbanceGenerator, generate_batch
from amb_env.sim.rig_simulator import RigSimulator, plant_schedule, simulate_record
from amb_env.sim.scenario import FaultEvent, Scenario, draw_scenario, parse_fault
from amb_env.sim.signals import make_test_signal

FS = 1e4
QUIET = DisturbanceConfig.none()


@pytest.fixture(scope="module")
def sig():
    return make_test_signal("multisine", seed=3)


def test_same_seed_bit_identical_different_seed_differs(sig):
    sc = Scenario((FaultEvent("wear", 0.7, 0.0523),), 2500)
    a, ta = simulate_record("A", sc, 0.1, sig, seed=5)
    b, tb = simulate_record("A", sc, 0.1, sig, seed=5)
    c, _ = simulate_record("A", sc, 0.1, sig, seed=6)
    for field in ("test_signal", "displacement", "current"):  # bitwise: the same path run twice
        assert np.array_equal(getattr(a, field), getattr(b, field))
    assert ta == tb
    assert np.array_equal(a.test_signal, c.test_signal)  # same excitation, other disturbances
    assert not np.allclose(a.displacement, c.displacement)


@pytest.mark.numerics
def test_run_independent_of_batch_and_speeds(sig):
    """A run gives the same output alone or in a batch with other speeds and faults."""
    scs = [Scenario((), 1500), Scenario((FaultEvent("dry_run", 1.0, 0.013),), 3000),
           Scenario((FaultEvent("loose_nut", 0.5, 0.02, 0.01),), 2000)]
    batch = RigSimulator("A", 3, sig, seeds=[1, 2, 3])
    batch.reset(scs)
    single = RigSimulator("A", 1, sig, seeds=[2])
    single.reset([scs[1]])
    for _ in range(4):
        rb, rs = batch.step(), single.step()
        np.testing.assert_allclose(rb.x[1], rs.x[0], rtol=0, atol=1e-12 * np.abs(rs.x).max())
    assert list(rb.speed_rpm) == [1500.0, 3000.0, 2000.0]
    assert list(rb.state_index) == [0, FAULT_STATES.index("dry_run"), FAULT_STATES.index("loose_nut")]


def _onset_run(sig, sc, n=6000):
    rec, truth = simulate_record("A", sc, n / FS, sig, disturbances=QUIET)
    return rec.displacement, truth


@pytest.mark.numerics
def test_fault_onset_keeps_displacement_continuous(sig):
    k0 = 4123  # mid-block
    healthy, _ = _onset_run(sig, Scenario((), 2500))
    faulty, truth = _onset_run(sig, Scenario((FaultEvent("loose_nut", 1.0, k0 / FS),), 2500))
    # Not bitwise: the faulty run pads every variant to 32 modes (loose_nut), the healthy one
    # to 29, so the BLAS products differ in shape. Measured 0 on Haswell and Sandybridge;
    # 1e-13 of the peak is ~350x the 2.8e-16 such reordering gives in test_simulator.
    np.testing.assert_allclose(faulty[:k0], healthy[:k0], rtol=0, atol=1e-13 * np.abs(healthy).max())
    step = np.abs(np.diff(healthy[k0 - 500:k0 + 500], axis=0)).max(axis=0)
    jump = np.abs(faulty[k0] - faulty[k0 - 1])
    assert np.all(jump <= step)  # no jump beyond the noise-free sample-to-sample change
    assert np.all(np.abs(faulty[k0] - healthy[k0]) < 0.05 * step)  # reduced-model mismatch only
    assert truth.state_index()[k0] == FAULT_STATES.index("loose_nut")
    assert truth.state_index()[k0 - 1] == 0


@pytest.mark.parametrize("state,severity", [("wear", 1.0), ("loose_nut", 0.7)])
def test_steady_state_response_after_onset_matches_full_loop(sig, state, severity):
    """Periodic average of a noise-free multisine record vs python-control's loop."""
    onset, n_total = 0.2, 15000
    rec, _ = simulate_record("A", Scenario((FaultEvent(state, severity, onset),), 2500),
                             n_total / FS, sig, disturbances=QUIET)
    period = sig.period_samples
    start = 10000  # 0.8 s (> 15 slowest time constants) after onset, on a period boundary
    y = np.hstack([rec.displacement, rec.current])[start:]
    u = rec.test_signal[start:]
    n_per = y.shape[0] // period
    y_avg = y[:n_per * period].reshape(n_per, period, 8).mean(axis=0)
    bins = np.rint(sig.tones_hz * period / FS).astype(int)
    Y = np.fft.rfft(y_avg, axis=0)[bins]
    U = np.fft.rfft(u[:period], axis=0)[bins]
    loop = full_loop("A", state, severity, speed_rpm=2500)
    H = freq_response(loop, sig.tones_hz)[:, :, :4]
    Y_pred = np.einsum("fij,fj->fi", H, U)
    err = np.linalg.norm(Y - Y_pred, axis=0) / np.linalg.norm(Y_pred, axis=0)
    assert err.max() < 0.01, err
    H_ref = freq_response(full_loop("A", speed_rpm=2500), sig.tones_hz)[:, :, :4]
    change = np.linalg.norm(np.einsum("fij,fj->fi", H_ref, U) - Y_pred) / np.linalg.norm(Y_pred)
    assert change > 5 * err.max()  # the check resolves the fault


def test_ramped_fault_staircase_and_labels(sig):
    ev = FaultEvent("wear", 0.35, 0.01, 0.02)
    sched = plant_schedule(Scenario((ev,), 2500), FS)
    assert [key for _, key in sched] == [("reference", 0.0), ("reference", 0.0), ("wear", 0.1),
                                         ("wear", 0.2), ("wear", 0.3), ("wear", 0.35)]
    samples = [k for k, _ in sched]
    assert samples[1] == 100 and samples == sorted(samples) and samples[-1] <= 300
    x, truth = _onset_run(sig, Scenario((ev,), 2500), 1000)
    sev = truth.severity()
    np.testing.assert_allclose(sev[100:301], np.linspace(0, 0.35, 201), atol=1e-12)
    assert np.all(sev[301:] == 0.35) and np.all(sev[:100] == 0)
    assert np.abs(np.diff(x, axis=0)).max() < 3 * np.abs(np.diff(x[500:], axis=0)).max()


def test_faults_in_sequence_replace_each_other(sig):
    sc = Scenario((FaultEvent("wear", 0.5, 0.01), FaultEvent("dry_run", 1.0, 0.03, 0.005),
                   FaultEvent("reference", 1.0, 0.05)), 2500)
    sim = RigSimulator("A", 1, sig, disturbances=QUIET)
    sim.reset([sc])
    got = [(int(r.state_index[0]), float(r.severity[0]), float(r.time_since_onset_s[0]))
           for r in (sim.step(100) for _ in range(7))]
    names = [FAULT_STATES[s] for s, _, _ in got]
    assert names == ["reference", "wear", "wear", "dry_run", "dry_run", "reference", "reference"]
    assert np.isnan(got[0][2]) and got[2][1] == 0.5 and got[4][1] == 1.0
    np.testing.assert_allclose(got[2][2], 0.0299 - 0.01)
    keys = [sim._models[i].meta["state"] for i in sim._switch_models[0]]
    assert keys[-1] == "reference" and "dry_run" in keys and "wear" in keys


@pytest.mark.numerics
def test_block_size_does_not_change_output(sig):
    sc = [Scenario((FaultEvent("wear", 0.8, 0.0371),), 2500)]
    a = RigSimulator("A", 1, sig, seeds=[4])
    a.reset(sc)
    b = RigSimulator("A", 1, sig, seeds=[4])
    b.reset(sc)
    xa = np.concatenate([a.step(500).x[0] for _ in range(2)])
    xb = np.concatenate([b.step(n).x[0] for n in (137, 500, 363)])
    np.testing.assert_allclose(xa, xb, rtol=0, atol=1e-12 * np.abs(xa).max())


@pytest.mark.numerics
@pytest.mark.parametrize("off", ["unbalance", "hydraulic", "sensor_noise", "runout", "blade_pass", "mains"])
def test_each_disturbance_switches_off(off):
    p, op = rig("A"), OperatingPoint(2500.0, 18.0)
    names = ("unbalance", "hydraulic", "sensor_noise", "runout", "blade_pass", "mains")
    only = {n: DisturbanceGenerator(p, op, DisturbanceConfig(**{m: m == n for m in names}), 9)
            .generate(2000) for n in names}
    full = DisturbanceGenerator(p, op, DisturbanceConfig(), 9).generate(2000)
    without = DisturbanceGenerator(p, op, DisturbanceConfig(**{off: False}), 9).generate(2000)
    np.testing.assert_allclose(full, sum(only.values()), rtol=0, atol=1e-12 * np.abs(full).max())
    np.testing.assert_allclose(without, full - only[off], rtol=0, atol=1e-12 * np.abs(full).max())
    cols = slice(0, 2) if off in ("unbalance", "hydraulic", "blade_pass") else slice(2, 6)
    assert np.all(only[off][:, cols] != 0)
    assert np.all(only[off][:, 2:] == 0) if cols == slice(0, 2) else np.all(only[off][:, :2] == 0)


@pytest.mark.numerics
def test_periodic_disturbances_match_scipy_and_direct_trig():
    """The one-pass kernel (anchored phasor, numba draws, SOS in the loop) against an
    independent build: numpy's own draws, scipy.signal.sosfilt and cos/sin per sample."""
    import scipy.signal

    p, op = rig("A"), OperatingPoint(2500.0, 18.0)
    x = DisturbanceGenerator(p, op, DisturbanceConfig(), 3).generate(20000, 0)
    g = DisturbanceGenerator(p, op, DisturbanceConfig(), 3)
    w = g.rng.standard_normal((20000, 6))
    w[:, :2] = scipy.signal.sosfilt(g.sos, w[:, :2], axis=0)
    th = g.omega * np.arange(20000) / g.fs
    z = p.blade_count
    trig = [np.cos(th), np.sin(th), np.cos(2 * th), np.sin(2 * th), np.cos(z * th), np.sin(z * th)]
    ref = w * g.gain + np.stack(trig, axis=1) @ g.periodic_coefficients + g.mains[np.arange(20000) % 200]
    assert np.all(np.abs(x - ref).max(axis=0) <= 2e-13 * np.abs(ref).max(axis=0))  # per channel


@pytest.mark.numerics
def test_disturbance_levels_and_block_continuity():
    p, op = rig("A"), OperatingPoint(2500.0, 18.0)
    gen = DisturbanceGenerator(p, op, DisturbanceConfig(unbalance=False, runout=False), 1)
    whole = gen.generate(20000, 0)
    parts = DisturbanceGenerator(p, op, DisturbanceConfig(unbalance=False, runout=False), 1)
    split = np.vstack([parts.generate(n) for n in (500, 1234, 18266)])
    assert np.array_equal(whole, split)  # bitwise: one per-sample numba recursion, values a function of k alone
    gens = [DisturbanceGenerator(p, OperatingPoint(v, 18.0), DisturbanceConfig(), int(v)) for v in (1500., 3000.)]
    batch = generate_batch(gens, 700, 300)
    for g, b in zip(gens, batch, strict=True):
        g.rewind()
        np.testing.assert_allclose(g.generate(700, 300), b, rtol=1e-13, atol=1e-18)
    # broadband 3 N RMS plus the 2 N blade-pass line (RMS 2 / sqrt 2); noise 0.3 um plus the mains lines
    np.testing.assert_allclose(whole[:, :2].std(0), np.hypot(3.0, 2.0 / np.sqrt(2)), rtol=0.1)
    mains_rms = np.sqrt(np.sum(np.square(DisturbanceConfig().mains_sensor_m)) / 2)
    np.testing.assert_allclose(whole[:, 2:].std(0), np.hypot(p.sensor.noise_rms, mains_rms), rtol=0.05)
    off_bep = DisturbanceGenerator(p, OperatingPoint(2500.0, 9.0), DisturbanceConfig(), 1)
    assert off_bep.f_hydraulic_rms == pytest.approx(3.0 * 1.5)
    # G6.3 (the default): m U_g Omega = 23.29 kg * 6.3e-3 m/s * 261.8 rad/s (15.24 N at the earlier G2.5)
    assert DisturbanceGenerator(p, op, DisturbanceConfig(), 1).f_unbalance == pytest.approx(38.41, 0.01)


def test_scenario_validation_and_parsing():
    assert parse_fault("wear:0.5@1.5") == FaultEvent("wear", 0.5, 1.5)
    assert parse_fault("loose_nut:1@2+3") == FaultEvent("loose_nut", 1.0, 2.0, 3.0)
    for bad, word in [("wear", "NAME:SEVERITY"), ("wear:x", "numbers"), ("rust:0.5", "state"),
                      ("wear:1.5", "severity"), ("wear:0.5@-1", "onset_s")]:
        with pytest.raises(ValueError, match=word):
            parse_fault(bad)
    with pytest.raises(ValueError, match="strictly increasing"):
        Scenario((FaultEvent("wear", 0.5, 1.0), FaultEvent("wear", 0.6, 0.5)))
    with pytest.raises(ValueError, match="ramp must end"):
        Scenario((FaultEvent("wear", 0.5, 1.0, 2.0), FaultEvent("dry_run", 0.6, 2.0)))
    with pytest.raises(ValueError, match="speed_rpm"):
        snap_operating_point(rig("A"), 800.0, None)
    assert snap_operating_point(rig("A"), 2390.0, None).speed_rpm == 2500.0
    assert SEVERITY_GRID[0] == 0.1 and SEVERITY_GRID[-1] == 1.0


def test_draw_scenario_is_seeded():
    a = [draw_scenario(np.random.default_rng(7)) for _ in range(2)]
    assert a[0] == a[1]
    many = [draw_scenario(np.random.default_rng(s), p_no_fault=0.0, p_incipient=1.0)
            for s in range(20)]
    assert all(len(s.events) == 1 and s.events[0].ramp_s > 0 for s in many)
    assert all(1500 <= s.speed_rpm <= 3000 for s in many)


def test_memory_is_runs_times_states_and_flat(sig):
    import tracemalloc  # noqa: PLC0415

    sim = RigSimulator("A", 3, sig)
    sim.reset([Scenario((FaultEvent("wear", 0.5, 0.05, 0.05),), 2500)] * 3)
    assert sim._sim.state.shape == (3, sim._sim.n_modes)
    for _ in range(50):
        sim.step()
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(200):
        sim.step()
    growth = sum(d.size_diff for d in tracemalloc.take_snapshot().compare_to(before, "filename"))
    tracemalloc.stop()
    assert growth < 64 * 1024, growth


def _rss_kib() -> int:
    with open(f"/proc/{os.getpid()}/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith("VmRSS"))


@pytest.mark.slow
def test_memory_does_not_grow_over_long_run(sig):
    """RSS after 1e4 blocks vs after N_BLOCKS blocks (env AMB_MEM_BLOCKS, default 1e6)."""
    n_blocks = int(float(os.environ.get("AMB_MEM_BLOCKS", "1e6")))
    sim = RigSimulator("A", 2, sig)
    sim.reset([Scenario((FaultEvent("wear", 0.5, 1.0, 2.0),), 2500)] * 2)
    for _ in range(10_000):
        sim.step()
    rss0, t0 = _rss_kib(), time.perf_counter()
    for k in range(n_blocks - 10_000):
        sim.step()
        if k % 100_000 == 0:
            print(f"block {k + 10_000}: RSS {_rss_kib()} KiB", flush=True)
    rss1 = _rss_kib()
    print(f"{n_blocks} blocks x 2 runs: RSS {rss0} -> {rss1} KiB, {time.perf_counter() - t0:.0f} s")
    assert rss1 - rss0 < 2048
