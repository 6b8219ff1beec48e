"""Effect catalog: apply/remove, spec parsing, registry, errors."""

import numpy as np
import pytest

from amb_env.model.effects import (
    EFFECTS,
    Effect,
    EffectParameter,
    apply_effects,
    parse_effect_spec,
    register_effect,
    without_effects,
)
from amb_env.model.rigs import rig


def test_catalog_names():
    assert {"housing_mode", "computation_delay", "amplifier_bandwidth", "eddy_current_lag",
            "seal_cross_coupling", "sensor_noncollocation", "gyroscopic"} <= set(EFFECTS)


def test_apply_remove_fields():
    p = rig("A")
    q, applied = apply_effects(p, ["computation_delay:delay_s=5e-5", "eddy_current_lag"],
                               np.random.default_rng(0))
    assert q.controller.extra_delay_s == 5e-5
    assert 200 <= q.bearing1.eddy_corner_hz == q.bearing2.eddy_corner_hz <= 2000
    assert applied[0] == {"name": "computation_delay", "parameters": {"delay_s": 5e-5}}
    r = without_effects(q, list(EFFECTS))
    assert r.controller.extra_delay_s == 0 and r.bearing1.eddy_corner_hz is None
    assert not r.housing.enabled and r.amplifier.bandwidth_hz is None
    assert r.sensor.collocated and not r.gyroscopic and not r.seal.cross_coupling


def test_housing_coupling_and_noncollocation_snap():
    p = EFFECTS["housing_mode"].apply(rig("A"), coupling=0.25, f0_hz=300.0)
    assert p.housing.enabled and abs(p.housing.modal_mass - 16.0) < 1e-9
    _, applied = apply_effects(rig("A"), ["sensor_noncollocation:offset_m=0.07"])
    assert abs(applied[0]["parameters"]["offset_m"] - 0.0725) < 0.005


def test_errors_list_allowed():
    with pytest.raises(ValueError, match="allowed: housing_mode"):
        parse_effect_spec("nope")
    with pytest.raises(ValueError, match="allowed: delay_s"):
        parse_effect_spec("computation_delay:tau=1")
    with pytest.raises(ValueError, match="not a number"):
        parse_effect_spec("computation_delay:delay_s=abc")


def test_register_user_effect():
    from dataclasses import replace
    eff = Effect("joint_damping_test", "hub joint damping", "damped hub mode",
                 (EffectParameter("c", "-", 0.0, 0.3, "loss factor"),),
                 lambda p, v: replace(p, joint=replace(p.joint, loose_loss_factor=v["c"])),
                 lambda p: replace(p, joint=replace(p.joint, loose_loss_factor=0.0)))
    register_effect(eff, overwrite=True)
    q, _ = apply_effects(rig("A"), ["joint_damping_test:c=0.05"])
    assert q.joint.loose_loss_factor == 0.05
    with pytest.raises(ValueError, match="already registered"):
        register_effect(eff)
    del EFFECTS["joint_damping_test"]


def test_current_values_read_back():
    p = rig("A")  # as built: housing 180 Hz, amplifier 1.5 kHz, seal on, sensors 0.072 m
    assert EFFECTS["housing_mode"].current(p)["f0_hz"] == 180.0
    assert EFFECTS["amplifier_bandwidth"].current(p) == {"corner_hz": 1500.0}
    assert EFFECTS["computation_delay"].current(p) is None
    off = abs(EFFECTS["sensor_noncollocation"].current(p)["offset_m"] - 0.0725)
    assert off < 0.005
    for name, vals in {"computation_delay": {"delay_s": 4e-5},
                       "eddy_current_lag": {"corner_hz": 900.0},
                       "seal_cross_coupling": {"stiffness_scale": 1.5, "damping_scale": 0.7},
                       "gyroscopic": {"speed_rpm": 3000.0}}.items():
        q = EFFECTS[name].apply(without_effects(p, [name]), **vals)
        assert EFFECTS[name].current(q) == pytest.approx(vals)
        assert EFFECTS[name].current(without_effects(q, [name])) is None
