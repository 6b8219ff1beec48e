"""Fault-dependent and tonal disturbances: dry run, wear through the pump curve, blade pass, mains.

Cross-checks against things the model does not compute itself: an independent root
finder (scipy.optimize.brentq) for the wear operating point, the seal's own leakage law,
and scipy.signal.periodogram for the lines in the records.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.optimize
import scipy.signal

from amb_env.model.faults import apply_fault
from amb_env.model.hydraulics import M3H, hydraulic_factor, pump_point
from amb_env.model.rigs import OperatingPoint, rig
from amb_env.sim.disturbances import DisturbanceConfig, DisturbanceGenerator, hydraulic_rms
from amb_env.sim.rig_simulator import simulate_record
from amb_env.sim.scenario import Scenario
from amb_env.sim.signals import make_test_signal
from amb_env.sim.tones import blade_pass_hz, mains_hz, mains_period

HYDRAULIC_ONLY = DisturbanceConfig(unbalance=False, sensor_noise=False, runout=False, blade_pass=False,
                                   mains=False)


@pytest.mark.parametrize("name", ["A", "B"])
def test_dry_run_lowers_broadband_force_and_head(name):
    """The broadband force at the impeller and the head scale with the fill 1 - s (exactly:
    the same noise stream times the level's gain); at s = 1 both vanish."""
    p = rig(name)
    op = p.nominal
    healthy = DisturbanceGenerator(p, op, HYDRAULIC_ONLY, 5).generate(20_000)[:, :2]
    for s in (0.25, 0.5, 1.0):
        dry = DisturbanceGenerator(p, op, HYDRAULIC_ONLY, 5, schedule=[(0, ("dry_run", s))]).generate(20_000)[:, :2]
        np.testing.assert_allclose(dry, (1 - s) * healthy, rtol=1e-12, atol=1e-15)
        assert pump_point(apply_fault(p, "dry_run", s), op).head_m == pytest.approx((1 - s) * p.head_nominal_m)
    assert np.std(healthy) == pytest.approx(3.0, rel=0.1)


def test_fault_levels_follow_the_plant_schedule():
    """A level switch at sample k: the same as the healthy run before, the faulted level after."""
    p = rig("A")
    sched = [(0, ("reference", 0.0)), (1234, ("dry_run", 0.5))]
    healthy = DisturbanceGenerator(p, p.nominal, HYDRAULIC_ONLY, 2).generate(3000)
    switched = DisturbanceGenerator(p, p.nominal, HYDRAULIC_ONLY, 2, schedule=sched)
    parts = np.vstack([switched.generate(n) for n in (1000, 500, 1500)])  # across block boundaries
    np.testing.assert_array_equal(parts[:1234], healthy[:1234])
    np.testing.assert_allclose(parts[1234:, :2], 0.5 * healthy[1234:, :2], rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="schedule"):
        DisturbanceGenerator(p, p.nominal, HYDRAULIC_ONLY, 2, schedule=[(5, ("reference", 0.0))])


@pytest.mark.parametrize("name", ["A", "B"])
def test_wear_moves_head_and_leakage_along_the_pump_curve(name):
    """Head, leakage and impeller flow of a worn seal solve ``H = H_curve(Q + Q_L(c, H) - Q_L0)``
    (checked with brentq on that residual); leakage rises and head falls with severity."""
    p = rig(name)
    op = p.nominal
    heads, leaks = [], []
    q_l0 = p.seal.coefficients(p.head_m(op), op.speed_rpm).leakage * M3H
    for s in (0.0, 0.5, 1.0):
        worn = apply_fault(p, "wear", s) if s else p
        pt = pump_point(worn, op)

        def residual(h, worn=worn):
            q_l = worn.seal.coefficients(h, op.speed_rpm).leakage * M3H
            return p.head_m(replace(op, flow_m3h=op.flow_m3h + q_l - q_l0)) - h

        h_ref = scipy.optimize.brentq(residual, 0.5 * p.head_nominal_m, 1.5 * p.head_nominal_m, xtol=1e-12)
        assert pt.head_m == pytest.approx(h_ref, rel=1e-9)
        assert pt.leakage_m3h == pytest.approx(worn.seal.coefficients(h_ref, op.speed_rpm).leakage * M3H, rel=1e-9)
        assert pt.impeller_flow_m3h == pytest.approx(op.flow_m3h + pt.leakage_m3h - q_l0, rel=1e-12)
        heads.append(pt.head_m)
        leaks.append(pt.leakage_m3h)
    assert heads[0] == p.head_nominal_m and leaks[0] == pytest.approx(q_l0)
    assert heads[0] > heads[1] > heads[2] and leaks[0] < leaks[1] < leaks[2]
    assert leaks[2] > 2.5 * leaks[0]  # clearance 2.5x: leakage ~ c^1.5 at a lower head
    # the hydraulic excitation follows the impeller flow (above the best-efficiency flow here)
    worn = apply_fault(p, "wear", 1.0)
    qr = pump_point(worn, op).impeller_flow_m3h / op.flow_m3h
    assert hydraulic_factor(worn, op) == pytest.approx(1 + 2 * (qr - 1) ** 2, rel=1e-12)
    assert hydraulic_rms(worn, op, 3.0) > hydraulic_rms(p, op, 3.0)


def test_worn_plant_seal_uses_the_moved_head():
    """The plant's seal stiffness of a worn rig is the seal law at the moved head, not at H_n."""
    from amb_env.model.plant import mechanical_matrices

    p = rig("A")
    worn = apply_fault(p, "wear", 1.0)
    op = p.nominal
    k_seal = mechanical_matrices(worn, op)["K"] - mechanical_matrices(replace(worn, seal=replace(
        worn.seal, fill=0.0)), op)["K"]
    i = 4 * p.node("seal")
    expected = worn.seal.coefficients(pump_point(worn, op).liquid_head_m, op.speed_rpm).K
    assert k_seal[i, i] == pytest.approx(expected, rel=1e-9)
    assert expected < worn.seal.coefficients(p.head_nominal_m, op.speed_rpm).K


def _line_fraction(x: np.ndarray, fs: float, lines: list[float], half_width_hz: float = 1.5) -> tuple[float, list]:
    """Share of the periodogram power (Hann) within ``half_width_hz`` of ``lines``, and the
    power at each line over the median of the whole spectrum."""
    f, pxx = scipy.signal.periodogram(x, fs, window="hann")
    near = np.zeros(f.size, bool)
    peaks = []
    for f0 in lines:
        band = np.abs(f - f0) <= half_width_hz
        near |= band
        peaks.append(float(pxx[band].max() / np.median(pxx)))
    return float(pxx[near].sum() / pxx.sum()), peaks


@pytest.fixture(scope="module")
def records():
    """3 s records of rig A (healthy, 2500 rpm; a 540 Hz test tone, away from every line),
    same seed: all disturbances, and each tone switched off (every other stream identical)."""
    ts = make_test_signal("sine:540", amplitude_a=0.05)
    out = {}
    for tag, cfg in (("on", DisturbanceConfig()), ("no_bp", DisturbanceConfig(blade_pass=False)),
                     ("no_mains", DisturbanceConfig(mains=False))):
        rec, _ = simulate_record("A", Scenario(speed_rpm=2500.0), 3.0, ts, seed=11, disturbances=cfg)
        out[tag] = rec
    return out


def test_lines_appear_in_records_at_their_frequencies(records):
    """Switching a tone off removes exactly its lines: the difference of two same-seed records
    has >= 99 % of its power within 1.5 Hz of the tone's lines (blade pass z n = 208.3 Hz at
    the impeller; mains 50..300 Hz at the sensors and on the currents), each of 50, 100 and
    150 Hz >= 1e3 x the median spectrum, on every displacement and current channel (the
    first second, the loop's start from rest, is left out). And the lines stand out in the
    full record: blade pass in the displacements and 150 Hz in the currents >= 10x the
    median of the bins 5..25 Hz away (measured 34..400)."""
    p = rig("A")
    on, fs, skip = records["on"], records["on"].fs, 10_000
    fbp = blade_pass_hz(p, 2500.0)
    assert fbp == pytest.approx(5 * 2500 / 60)
    mains = mains_hz(DisturbanceConfig())
    for ch in range(4):
        d_bp = (on.displacement - records["no_bp"].displacement)[skip:, ch]
        share, (peak,) = _line_fraction(d_bp, fs, [fbp])
        assert share > 0.99 and peak > 1e3, (ch, share, peak)
        for sig in ("displacement", "current"):
            d = (getattr(on, sig) - getattr(records["no_mains"], sig))[skip:, ch]
            share, peaks = _line_fraction(d, fs, mains)
            assert share > 0.99 and min(peaks[:3]) > 1e3, (sig, ch, share, peaks)
        for x, f0 in ((on.displacement[skip:, ch], fbp), (on.current[skip:, ch], 150.0)):
            f, pxx = scipy.signal.periodogram(x, fs, window="hann")
            side = (np.abs(f - f0) > 5) & (np.abs(f - f0) < 25)
            assert pxx[np.abs(f - f0) <= 1.0].max() > 10 * np.median(pxx[side]), (ch, f0)


def test_mains_table_and_config_checks():
    cfg = DisturbanceConfig()
    assert mains_hz(cfg) == [50.0, 100.0, 150.0, 200.0, 250.0, 300.0]
    assert mains_period(50.0, 1e4) == 200 and mains_period(60.0, 1e4) == 500
    with pytest.raises(ValueError, match="mains_hz"):
        mains_period(np.pi * 10, 1e4)
    for bad in (dict(mains_hz=0.0), dict(mains_sensor_m=(-1e-7,)), dict(mains_current_a=()),
                dict(blade_pass_n=float("nan")), dict(mains_sensor_m=[1e-7])):
        with pytest.raises(ValueError, match="DisturbanceConfig"):
            DisturbanceConfig(**bad)
    with pytest.raises(ValueError, match="blade_count"):
        DisturbanceGenerator(replace(rig("A"), blade_count=0), OperatingPoint(2500.0, 18.0), cfg, 1)


def test_env_currents_carry_the_mains_pickup():
    """The environment's measured coil currents include the direct mains pickup, as records do.

    With the sensor mains off (so the loop itself sees no mains), two same-seed batches that
    differ only in the mains switch differ in their currents by exactly the pickup table of
    those samples (every other stream is identical); the displacements are equal."""
    import gymnasium as gym

    import amb_env  # noqa: F401  (registers the ids)

    outs = []
    for cfg_of in (lambda d: replace(d, mains_sensor_m=(0.0,) * len(d.mains_sensor_m)),
                   lambda d: replace(d, mains=False)):
        env = gym.make("amb_env/AMBPump-v0", rig="A", features=("multi_model", "raw"), raw_decimation=25,
                       speed_range_rpm=(2500.0, 2500.0), episode_blocks=12, fault_menu=("dry_run",))
        batch = env.unwrapped._batch
        batch.dist_cfg = cfg_of(batch.dist_cfg)
        env.reset(seed=3)
        pos = batch.position.copy()
        sig = batch.step()
        outs.append((sig, batch._dist.current_pickup(np.arange(batch.n_runs), pos, sig["i"].shape[1])))
    (on, pickup), (off, _) = outs
    assert np.abs(pickup).max() > 0
    assert np.array_equal(on["x"], off["x"])
    np.testing.assert_allclose(on["i"] - off["i"], pickup, rtol=0, atol=1e-12 * np.abs(on["i"]).max())
