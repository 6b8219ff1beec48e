"""Actuator limits: the block margins by hand, their carry across blocks, record metadata,
the largest linear amplitude, and the environment's ``info``."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from amb_env.model.components import ActuatorLimits
from amb_env.model.rigs import rig
from amb_env.sim.limits import ActuatorLimitWarning, axis_limits, block_margins, margin_summary
from amb_env.sim.linear_range import linear_range
from amb_env.sim.rig_simulator import simulate_record
from amb_env.sim.scenario import Scenario
from amb_env.sim.signals import make_test_signal

DT = 1e-4


def margins_by_hand(i, i0, i_max, R, L, u_max, dt):
    """Both coils of every axis written out: ``i0 + i`` and ``i0 - i``, voltage ``R i_c + L di_c/dt``."""
    coils = np.concatenate([i0 + i, i0 - i], axis=1)  # (N, 8)
    lim = min(i0, i_max - i0)
    cur = min(np.min(coils - 0.0), np.min(i_max - coils)) / lim  # headroom to 0 and to i_max, over i_lim
    u = R * coils[1:] + L * np.diff(coils, axis=0) / dt
    u = np.concatenate([R * coils[:1], u])  # the first sample has no previous one: no di/dt
    return cur, 1 - np.max(np.abs(u)) / u_max


def test_block_margins_match_the_coils_written_out():
    rng = np.random.default_rng(3)
    p = rig("A")  # both bearings i0 = 3.5 A
    act = p.actuator
    i = 0.8 * np.sin(2 * np.pi * 300 * DT * np.arange(500))[:, None] * rng.uniform(0.5, 1.0, 4)
    i += rng.normal(0, 0.05, i.shape)
    cur, volt = block_margins(i[None], axis_limits(p), np.full((1, 4), np.nan), DT)
    want_cur, want_volt = margins_by_hand(i, 3.5, act.i_max, act.resistance, act.inductance, act.u_max, DT)
    assert cur[0] == pytest.approx(want_cur, rel=1e-12)
    assert volt[0] == pytest.approx(want_volt, rel=1e-12)


def test_idle_coils_have_full_current_margin_and_only_the_ohmic_voltage():
    p = rig("B")
    cur, volt = block_margins(np.zeros((1, 100, 4)), axis_limits(p), np.full((1, 4), np.nan), DT)
    assert cur[0] == 1.0
    assert volt[0] == pytest.approx(1 - p.actuator.resistance * p.bearing1.i0 / p.actuator.u_max, rel=1e-12)


def test_margins_carry_the_last_sample_across_blocks_bit_for_bit():
    rng = np.random.default_rng(0)
    i = rng.normal(0, 0.5, (3, 1000, 4))
    lim = axis_limits(rig("A"))
    whole = block_margins(i, lim, np.full((3, 4), np.nan), DT)
    prev = np.full((3, 4), np.nan)
    a = block_margins(i[:, :500], lim, prev, DT)
    b = block_margins(i[:, 500:], lim, prev, DT)
    assert np.array_equal(prev, i[:, -1])
    assert np.array_equal(np.minimum(a[0], b[0]), whole[0])
    assert np.array_equal(np.minimum(a[1], b[1]), whole[1])


def test_limits_refuse_bad_values_and_shapes():
    with pytest.raises(ValueError, match=r"ActuatorLimits.u_max = -1"):
        ActuatorLimits(u_max=-1.0)
    with pytest.raises(ValueError, match=r"ActuatorLimits.inductance = nan"):
        ActuatorLimits(inductance=math.nan)
    with pytest.raises(ValueError, match=r"need \(runs, N >= 1, 4\)"):
        block_margins(np.zeros((1, 10, 3)), axis_limits(rig("A")), np.zeros((1, 4)), DT)
    assert ActuatorLimits(i_max=10.0).control_range(3.5) == 3.5  # bias-limited (lower coil reaches 0)
    assert ActuatorLimits(i_max=5.0).control_range(3.5) == 1.5  # i_max-limited


def test_rig_inductance_is_the_two_gap_electromagnet():
    for name in ("A", "B"):
        p = rig(name)
        b = p.bearing1
        L = 4e-7 * math.pi * b.turns**2 * b.pole_area / (2 * b.g0)  # two air gaps in series, iron ideal
        assert p.actuator.inductance == pytest.approx(L, rel=0.01)
        assert p.actuator.i_max == pytest.approx(2 * b.i0)


def _record(amplitude, duration=0.5, seed=0):
    return simulate_record("A", Scenario(), duration, make_test_signal("multisine", amplitude, seed), seed,
                           progress=False)[0]


def test_record_metadata_holds_the_margins_and_stays_quiet_in_range():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ActuatorLimitWarning)
        rec = _record(0.25)
    meta = rec.metadata
    assert meta["actuator_in_range"] is True
    assert 0 < meta["coil_current_margin"] < 1 and 0 < meta["voltage_margin"] < 1
    summary = margin_summary(rec.current, rig("A"), 1 / rec.fs)
    assert meta["coil_current_margin"] == summary["coil_current_margin"]
    assert meta["voltage_margin"] == summary["voltage_margin"]


def test_large_test_amplitude_is_flagged_in_metadata_with_a_warning():
    with pytest.warns(ActuatorLimitWarning, match="leaves the actuator's linear range"):
        rec = _record(4.0)
    assert rec.metadata["actuator_in_range"] is False
    assert rec.metadata["coil_current_margin"] < 0


def test_linear_range_is_the_boundary_of_the_records_in_range():
    """Records just below and just above the amplitude ``linear_range`` reports (same seed,
    same length) fall on either side of the limit."""
    lr = linear_range(rig("A"), "reference", duration_s=1.0, settle_s=0.5)
    a = lr["amplitude_a"]
    assert 1.0 < a < 4.0 and a == min(lr["current_limited_a"], lr["voltage_limited_a"])
    which = "coil_current_margin" if lr["current_limited_a"] < lr["voltage_limited_a"] else "voltage_margin"
    scenario, signal = Scenario(), lambda amp: make_test_signal("multisine", amp, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ActuatorLimitWarning)
        below = simulate_record("A", scenario, 1.0, signal(0.97 * a), 0, progress=False)[0]
        above = simulate_record("A", scenario, 1.0, signal(1.03 * a), 0, progress=False)[0]
    # margins over the settled part only, as linear_range takes them
    lim = axis_limits(rig("A"))
    m_below = block_margins(below.current[None, 5000:], lim, np.full((1, 4), np.nan), DT)
    m_above = block_margins(above.current[None, 5000:], lim, np.full((1, 4), np.nan), DT)
    k = 0 if which == "coil_current_margin" else 1
    assert m_below[k][0] > 0 > m_above[k][0]


def test_env_info_reports_margins_and_warns_once_out_of_range():
    import gymnasium as gym

    import amb_env  # noqa: F401

    env = gym.make("amb_env/AMBPump-v0", rig="A", disable_env_checker=True)
    _, info = env.reset(seed=1)
    assert info["actuator_in_range"] is True
    assert 0 < info["coil_current_margin"] < 1 and 0 < info["voltage_margin"] < 1
    env.close()
    big = gym.make("amb_env/AMBPump-v0", rig="A", test_amplitude_a=4.0, disable_env_checker=True)
    with pytest.warns(ActuatorLimitWarning, match="left the actuator's linear range"):
        _, info = big.reset(seed=1)
    assert info["actuator_in_range"] is False and info["coil_current_margin"] < 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", ActuatorLimitWarning)  # once per episode
        _, _, _, _, info = big.step(0)
    assert info["actuator_in_range"] is False
    big.close()
