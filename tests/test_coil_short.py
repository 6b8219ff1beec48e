"""The shorted coil's electrical side: its axis's current loop gets faster (issue 20).

Shorted turns ``N -> N'`` lower the coil inductance ``L ~ N^2`` by the factor of the magnet
constant, ``1 - 0.2 s``, and a proportional current loop's bandwidth is ``Kp / L``
(:mod:`amb_env.model.component_faults`). Checked against first principles: the sampled
amplifier against the zero-order-hold solution of ``di/dt = w' (i_ref - i)``, and the whole
discrete closed loop's test -> current response against the loop identity
``T_i = G_a (I + D K T_x)`` (``i_ref = u_test + u_d``, ``u_d = D K x``) with the analytic
amplifier ``G_a`` and python-control's evaluation of the controller and delay blocks.
"""

from __future__ import annotations

import math
from typing import Any

import control as ct
import numpy as np
import pytest

from amb_env.channels import AXES, IDX_CURR, IDX_DISP, IDX_TEST
from amb_env.model import component_faults as cf
from amb_env.model.closed_loop import closed_loop_direct
from amb_env.model.controller import controller_block, delay_block
from amb_env.model.faults import apply_fault
from amb_env.model.plant import amplifier_block
from amb_env.model.rigs import OperatingPoint, rig

Y2 = AXES.index(cf.SHORT_AXIS)


def _w(p) -> float:
    """The nominal amplifier bandwidth [rad/s]."""
    assert p.amplifier.bandwidth_hz is not None
    return 2 * math.pi * p.amplifier.bandwidth_hz


def _zoh_amplifier(w: float, gain: float, z: complex, dt: float) -> complex:
    """Exact ZOH sample of ``gain w / (s + w)``: ``gain (1 - e^{-w dt}) / (z - e^{-w dt})``."""
    a = math.exp(-w * dt)
    return gain * (1 - a) / (z - a)


@pytest.mark.parametrize("s", [0.5, 1.0])
def test_shorted_axis_amplifier_is_faster_by_the_inductance_factor(s):
    p = rig("A")
    short = apply_fault(p, "coil_short", s)
    w = _w(p)
    w_short = w / (1 - cf.COIL_SHORT_LOSS * s)
    freqs = np.array([20.0, 200.0, 1000.0, 3000.0])
    H = ct.frequency_response(amplifier_block(short), 2 * np.pi * freqs).complex  # (4, 4, n)
    expect = p.amplifier.gain * w_short / (1j * 2 * np.pi * freqs + w_short)
    np.testing.assert_allclose(H[Y2, Y2], expect, rtol=1e-12)
    for a in range(4):  # the other axes keep the nominal bandwidth; no cross terms
        if a != Y2:
            np.testing.assert_allclose(H[a, a], p.amplifier.gain * w / (1j * 2 * np.pi * freqs + w), rtol=1e-12)
    assert np.count_nonzero(np.abs(H) > 0) == 4 * freqs.size
    # at 1 kHz the shorted axis's current leads the others' by the first-order phase difference
    dphi = np.angle(H[Y2, Y2, 2]) - np.angle(H[0, 0, 2])
    assert dphi == pytest.approx(math.atan(2 * np.pi * 1000 / w) - math.atan(2 * np.pi * 1000 / w_short), rel=1e-12)


def test_nominal_amplifier_block_is_the_old_one_bit_for_bit():
    """The nominal ``extra`` is empty: the per-axis factors are ones, and the block's matrices are
    those of ``-w I, w k_SR I`` exactly (so no model cache changes)."""
    for name in ("A", "B"):
        p = rig(name)
        assert p.extra == ()
        w = _w(p)
        sys = amplifier_block(p)
        assert np.array_equal(sys.A, -w * np.eye(4)) and np.array_equal(sys.B, w * p.amplifier.gain * np.eye(4))


@pytest.mark.parametrize("s", [0.5, 1.0])
def test_closed_loop_test_to_current_of_the_shorted_axis_from_first_principles(s):
    p = rig("A")
    op = OperatingPoint(2500.0, p.nominal.flow_m3h)
    short = apply_fault(p, "coil_short", s)
    loop = closed_loop_direct(short, op)
    dt = p.controller.dt
    w = _w(p)
    w_axes = np.full(4, w)
    w_axes[Y2] /= 1 - cf.COIL_SHORT_LOSS * s
    K, D = controller_block(short.controller), delay_block(short.controller)
    worst_nominal_bw = 0.0
    for f in (40.0, 300.0, 700.0, 1000.0):
        z = np.exp(2j * np.pi * f * dt)
        H = loop(z)
        Tx, Ti = H[IDX_DISP, IDX_TEST], H[IDX_CURR, IDX_TEST]
        iref = np.eye(4) + D(z) @ K(z) @ Tx  # u_test -> i_ref
        Ga = np.diag([_zoh_amplifier(wa, p.amplifier.gain, z, dt) for wa in w_axes])
        np.testing.assert_allclose(Ti, Ga @ iref, rtol=0, atol=1e-9 * np.abs(Ti).max())
        # the identity with the nominal bandwidth on y2 misses the shorted axis's row
        Ga[Y2, Y2] = _zoh_amplifier(w, p.amplifier.gain, z, dt)
        worst_nominal_bw = max(worst_nominal_bw, float(np.abs((Ga @ iref)[Y2] - Ti[Y2]).max() / np.abs(Ti[Y2]).max()))
    assert worst_nominal_bw > 1e-2 * s


def test_coil_short_parameters_carry_both_factors():
    p = rig("B")
    q = apply_fault(p, "coil_short", 0.5)
    k = cf.axis_factors(q, cf.MAGNET_AXIS_FACTOR)
    bw = cf.axis_factors(q, cf.AMPLIFIER_AXIS_BANDWIDTH)
    assert k[Y2] == pytest.approx(0.9) and bw[Y2] == pytest.approx(1 / 0.9)
    assert np.all(np.delete(k, Y2) == 1) and np.all(np.delete(bw, Y2) == 1)
    assert np.array_equal(cf.axis_factors(p, cf.AMPLIFIER_AXIS_BANDWIDTH), np.ones(4))


def _coil_impedance(state: str, severity: float, **kw) -> np.ndarray:
    """``coil_impedance`` of the last block (complex, (2 lines, 4 axes)) of a noise-free episode at 2500 rpm."""
    import gymnasium as gym

    import amb_env  # noqa: F401  (registers the ids)

    env = gym.make("amb_env/AMBPump-v0", features=("transfer_factor", "coil_impedance"), noise_scale=0.0,
                   speed_range_rpm=(2500.0, 2500.0), episode_blocks=10, unknown_menu=("coil_short",), **kw)
    opts = {"fault": state} if state == "reference" else {"fault": state, "severity": severity, "onset_s": 0.0,
                                                           "ramp_s": 0.0}
    obs, _ = env.reset(seed=3, options=opts)
    for _ in range(9):
        obs, *_ = env.step(0)
    env.close()
    v = np.asarray(obs["coil_impedance"], float)
    return (v[:8] + 1j * v[8:]).reshape(2, 4)


def _expected_ratio(s: float) -> np.ndarray:
    expect = np.ones(4)
    expect[Y2] = 1 - cf.COIL_SHORT_LOSS * s
    return np.tile(expect, 2)


@pytest.mark.parametrize("s", [0.0, 0.5, 1.0])
def test_coil_impedance_of_the_full_loop_is_the_inductance_ratio(s):
    """On the full closed loop (python-control's evaluation of ``closed_loop_direct``) the
    feature's map is exact: ``L' / L = 1 - 0.2 s`` on the shorted axis, 1 elsewhere."""
    from amb_env.envs.features import CoilModel

    p = rig("A")
    q = apply_fault(p, "coil_short", s) if s else p
    loop = closed_loop_direct(q, OperatingPoint(2500.0, p.nominal.flow_m3h))
    freqs = np.array([1000.0, 20.0])
    H = [loop(np.exp(2j * np.pi * f * p.controller.dt)) for f in freqs]
    tx = np.concatenate([np.diag(h[IDX_DISP, IDX_TEST]) for h in H])
    ti = np.concatenate([np.diag(h[IDX_CURR, IDX_TEST]) for h in H])
    cm = CoilModel(p)
    cm.set_freqs(freqs)
    np.testing.assert_allclose(cm.impedance_ratio(tx, ti), _expected_ratio(s), atol=1e-6)


def test_coil_impedance_is_one_on_the_model_and_the_inductance_ratio_on_a_short():
    """Ideal world (the plant is the detectors' model, the same controller): ``L' / L = 1``
    healthy and ``1 - 0.2 s`` on the shorted axis, the other axes at 1. Tolerance 1e-2: the
    environment simulates *reduced* closed loops, in which the identity holds to about 0.5 %
    (0.9949 at 1 kHz on the reduced reference model's own FRF, measured), while on the full
    loop it is exact (the test above); noise-free and settled, so nothing else enters."""
    ref = _coil_impedance("reference", 0.0)
    np.testing.assert_allclose(ref.ravel(), _expected_ratio(0.0), atol=1e-2)
    short = _coil_impedance("coil_short", 1.0)
    np.testing.assert_allclose(short.ravel(), _expected_ratio(1.0), atol=1e-2)
    assert abs(short[0, Y2] - ref[0, Y2]) > 0.15  # the 1 kHz line sees the short clearly


def test_coil_impedance_needs_a_finite_amplifier_bandwidth():
    from dataclasses import replace

    from amb_env.envs.features import CoilModel

    p = rig("A")
    with pytest.raises(ValueError, match="amplifier is ideal"):
        CoilModel(replace(p, amplifier=replace(p.amplifier, bandwidth_hz=None)))


def _full_loop_factors(q, freqs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal test -> displacement and test -> current factors of ``q``'s full closed loop."""
    loop = closed_loop_direct(q, OperatingPoint(2500.0, q.nominal.flow_m3h))
    H = [loop(np.exp(2j * np.pi * f * q.controller.dt)) for f in freqs]
    return (np.concatenate([np.diag(h[IDX_DISP, IDX_TEST]) for h in H]),
            np.concatenate([np.diag(h[IDX_CURR, IDX_TEST]) for h in H]))


@pytest.mark.parametrize("s", [0.0, 1.0])
def test_coil_impedance_uses_the_runs_own_controller(s):
    """A unit whose controller runs 2 samples of computation delay (the fleet's tolerance; the
    model runs 1) and whose amplifier is 10 % faster: with the unit's own ``D K`` (the reference
    its controller produced) the feature is exact, ``(w_nom / w_unit) L'/L``, within 1e-6 on the
    full loop; with the model's ``D K`` (the tenth session's feature) it is off by more than 10 %."""
    from dataclasses import replace

    from amb_env.envs.features import CoilModel

    p = rig("A")
    assert p.controller.delay_samples == 1 and p.amplifier.bandwidth_hz is not None
    unit = replace(p, controller=replace(p.controller, delay_samples=2),
                   amplifier=replace(p.amplifier, bandwidth_hz=1.1 * p.amplifier.bandwidth_hz))
    q = apply_fault(unit, "coil_short", s) if s else unit
    freqs = np.array([1000.0, 20.0])
    tx, ti = _full_loop_factors(q, freqs)
    cm = CoilModel(p)
    cm.set_freqs(freqs)
    cm.set_run_controllers(np.array([3]), [unit.controller])
    exact = cm.impedance_ratio(tx[None], ti[None], cm.run_dk(np.array([3])))[0]
    np.testing.assert_allclose(exact, _expected_ratio(s) / 1.1, atol=1e-6)
    biased = cm.impedance_ratio(tx, ti)  # the model's controller
    assert np.abs(biased - _expected_ratio(s) / 1.1).max() > 0.1
    # a run without a controller of its own uses the model's
    np.testing.assert_array_equal(cm.run_dk(np.array([0])), cm.dk[None])


def test_fleet_env_coil_impedance_on_a_two_sample_delay_unit():
    """In the fleet world each run's plant passes its controller to the feature map: on a
    training unit with a 2-sample computation delay the healthy coil impedance is the unit's
    amplifier bandwidth ratio on every axis and line (noise-free, exact operating-point models:
    within 1e-2, the reduced models' accuracy), not the 40-150 % bias of the model's delay."""
    import gymnasium as gym

    import amb_env  # noqa: F401  (registers the ids)
    from amb_env.model.fleet import unit_ids

    env = gym.make("amb_env/AMBPump-v1", rig="A", features=("transfer_factor", "coil_impedance"), noise_scale=0.0,
                   fleet_split="train", fleet_size=8, unit="random", operating_model="exact", episode_blocks=10)
    base: Any = env.unwrapped
    batch = base._batch
    for u in unit_ids("train", 8):
        obs, _ = env.reset(seed=1, options={"unit": int(u), "fault": "reference", "speed_rpm": 2500.0})
        if batch.controllers[0].delay_samples == 2:
            break
    else:
        pytest.skip("no 2-sample-delay unit among the training units")
    for _ in range(6):
        obs, *_ = env.step(0)
    plant = batch.fleet.plant(batch.fleet.draw(np.random.default_rng(0), 2500.0, {"unit": int(u)})).params
    ratio = base._features.coil.w / (2 * math.pi * plant.amplifier.bandwidth_hz)
    env.close()
    v = np.asarray(obs["coil_impedance"], float)
    np.testing.assert_allclose(v[:8] + 1j * v[8:], np.full(8, ratio), atol=1e-2)
