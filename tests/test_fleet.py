"""Fleet units, splits, unit files, water properties, the direct closed-loop build, temperature."""

from __future__ import annotations

import json
from dataclasses import replace

import control as ct
import numpy as np
import pytest

from amb_env.model.build import build_model
from amb_env.model.closed_loop import closed_loop, closed_loop_direct
from amb_env.model.fleet import fleet_units, load_unit, split_of, unit, unit_ids, unit_params
from amb_env.model.plant import mechanical_matrices, ritz_basis
from amb_env.model.rigs import OperatingPoint, rig
from amb_env.model.water import density, dynamic_viscosity, kinematic_viscosity, water_ratios
from amb_env.sim.disturbances import DisturbanceConfig, DisturbanceGenerator, hydraulic_rms


@pytest.mark.parametrize("name", ["A", "B"])
def test_unit_zero_and_scale_zero_are_the_nominal_rig(name):
    assert unit(name, 0).params is rig(name)
    assert unit_params(name, 9, tolerance_scale=0.0) is rig(name)
    u = unit(name, 0)
    assert u.disturbances.unbalance_phase_rad is None and u.disturbances.runout_m is None
    assert set(u.deviations.values()) == {0.0}


def test_units_are_deterministic_by_id_and_differ_between_ids():
    a = unit("A", 7)
    unit.cache_clear()
    b = unit("A", 7)
    assert a is not b and a.params == b.params and a.values == b.values and a.disturbances == b.disturbances
    assert unit("A", 8).params != a.params
    assert unit("B", 7).values != a.values
    half = unit("A", 7, 0.5)
    dev, dev_half = a.deviations, half.deviations
    assert dev_half["seal.clearance"] == pytest.approx(0.5 * dev["seal.clearance"])


def test_splits_are_disjoint_and_deterministic():
    train, test = set(unit_ids("train", 400)), set(unit_ids("test", 100))
    assert not train & test and 0 not in train | test
    assert sorted(test)[:3] == [5, 10, 15] and all(split_of(i) == "test" for i in test)
    assert all(split_of(i) == "train" for i in train) and split_of(0) is None
    assert [u.unit_id for u in fleet_units("B", "train", 5)] == [1, 2, 3, 4, 6]
    assert unit_ids("train", 3, start=4) == [6, 7, 8]
    with pytest.raises(ValueError, match="split"):
        unit_ids("validation", 3)
    with pytest.raises(ValueError, match="unit_id"):
        unit("A", -1)


@pytest.mark.parametrize("uid", [0, 12])
def test_unit_json_round_trip(tmp_path, uid):
    u = unit("A", uid, 0.8)
    path = u.save(tmp_path / "u.json")
    v = load_unit(path)
    assert (v.rig, v.unit_id, v.tolerance_scale) == ("A", uid, 0.8)
    assert v.params == u.params and v.disturbances == u.disturbances and v.values == u.values
    if uid == 0:
        assert v.params is rig("A")


def _write(tmp_path, mutate):
    doc = json.loads(unit("B", 3).to_json())
    mutate(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("mutate, key", [
    (lambda d: d.update(format="pickle"), "format"),
    (lambda d: d.update(version=99), "version"),
    (lambda d: d.update(rig="C"), "rig"),
    (lambda d: d.update(unit_id=-3), "unit_id"),
    (lambda d: d.update(tolerance_scale="big"), "tolerance_scale"),
    (lambda d: d["values"].pop("seal.clearance"), "values.seal.clearance"),
    (lambda d: d["values"].update({"seal.diameter": 1.0}), "values.seal.diameter"),
    (lambda d: d["values"].update({"bearing1.g0": "wide"}), "values.bearing1.g0"),
    (lambda d: d.update(unit_id=0), "values."),
    (lambda d: d["values"].update({"bearing1.g0": -1e-3}), "g0"),
])
def test_bad_unit_files_are_refused_naming_the_key(tmp_path, mutate, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        load_unit(_write(tmp_path, mutate))


def test_unreadable_unit_file_is_refused(tmp_path):
    path = tmp_path / "u.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="cannot read JSON"):
        load_unit(path)


# IAPWS-95 density and IAPWS 2008 viscosity of water at 0.1 MPa
WATER_TABLE = {10.0: (999.70, 1.3059e-3), 20.0: (998.21, 1.0016e-3), 40.0: (992.22, 0.6527e-3),
               60.0: (983.20, 0.4665e-3)}


@pytest.mark.parametrize("t", sorted(WATER_TABLE))
def test_water_properties_match_tables_within_half_a_percent(t):
    rho, mu = WATER_TABLE[t]
    assert density(t) == pytest.approx(rho, rel=5e-3)
    assert dynamic_viscosity(t) == pytest.approx(mu, rel=5e-3)
    assert kinematic_viscosity(t) == pytest.approx(mu / rho, rel=5e-3)
    with pytest.raises(ValueError, match="temperature_c"):
        density(120.0)


def test_reference_temperature_is_todays_model_and_temperature_acts_on_seal_and_added_mass():
    p = rig("A")
    assert water_ratios(20.0) == (1.0, 1.0)
    assert repr(OperatingPoint(2500.0, 18.0)) == "OperatingPoint(speed_rpm=2500.0, flow_m3h=18.0)"
    assert OperatingPoint(2500.0, 18.0) == OperatingPoint(2500.0, 18.0, 20.0)
    cold, ref, hot = (mechanical_matrices(p, OperatingPoint(2500.0, 18.0, t)) for t in (10.0, 20.0, 60.0))
    imp, seal = 4 * p.n_nodes, 4 * p.node("seal")  # the added mass sits on the impeller body's first DOF
    r60 = water_ratios(60.0)[0]
    added = p.fluid_added_mass
    assert hot["M"][imp, imp] - ref["M"][imp, imp] == pytest.approx(added * (r60 - 1), rel=1e-6)
    assert cold["K"][seal, seal] != ref["K"][seal, seal] != hot["K"][seal, seal]
    assert hydraulic_rms(p, OperatingPoint(2500.0, 18.0, 60.0), 3.0) == pytest.approx(3.0 * r60)
    # flow acts on the hydraulic excitation: minimum at best-efficiency flow
    rms = [hydraulic_rms(p, OperatingPoint(2500.0, q * 18.0), 3.0) for q in (0.5, 1.0, 1.3)]
    assert rms[1] == 3.0 and rms[0] > rms[2] > rms[1]


def test_default_operating_point_build_is_the_interconnect_path_bit_for_bit():
    a = build_model("A", "wear", 0.5, use_disk_cache=False)
    b = build_model("A", "wear", 0.5, use_disk_cache=False, method="interconnect", temperature_c=20.0)
    for k in ("lam", "Bm", "Cm", "D", "Vm", "Wm"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k


@pytest.mark.parametrize("name, uid, state", [("A", 3, "reference"), ("B", 11, "loose_nut"), ("A", 0, "dry_run")])
def test_direct_assembly_equals_interconnect(name, uid, state):
    from amb_env.model.faults import apply_fault

    base = unit_params(name, uid)
    p = apply_fault(base, state, 0.7) if state != "reference" else base
    op = OperatingPoint(2200.0, base.nominal.flow_m3h * 1.2, 45.0)
    ref, fast = (f(p, op, basis=ritz_basis(base)) for f in (closed_loop, closed_loop_direct))
    for m in "ABCD":  # same blocks in the same state order: equal up to rounding
        x, y = getattr(ref, m), getattr(fast, m)
        assert np.max(np.abs(x - y)) <= 1e-12 * max(np.max(np.abs(x)), 1e-300), m
    f = np.geomspace(20, 1000, 60)
    h_ref = ct.frequency_response(ref, 2 * np.pi * f).complex
    h_fast = ct.frequency_response(fast, 2 * np.pi * f).complex
    scale = np.abs(h_ref).max(axis=2, keepdims=True) + 1e-300
    assert np.max(np.abs(h_fast - h_ref) / scale) < 1e-9
    ev_ref, ev_fast = np.sort_complex(np.linalg.eigvals(ref.A)), np.sort_complex(np.linalg.eigvals(fast.A))
    assert np.max(np.abs(ev_ref - ev_fast)) < 1e-9


def test_unit_models_build_and_differ_from_nominal():
    u = unit("B", 4)
    m_unit = build_model(u.params, "reference", use_disk_cache=False)
    m_nom = build_model("B", "reference", use_disk_cache=False)
    f = np.array([50.0, 200.0, 600.0])
    h_u, h_n = m_unit.frequency_response(f)[:, :4, :4], m_nom.frequency_response(f)[:, :4, :4]
    assert np.all(np.isfinite(h_u)) and not np.allclose(h_u, h_n, rtol=1e-3)
    assert build_model(u.params, "reference", use_disk_cache=False) is m_unit  # memory cache


def test_unit_disturbances_fix_the_phases():
    u = unit("A", 6)
    cfg = u.disturbances.config(DisturbanceConfig())
    assert cfg.balance_grade_mm_s == u.disturbances.balance_grade_mm_s and cfg.runout_m == u.disturbances.runout_m
    op = rig("A").nominal
    g1, g2 = (DisturbanceGenerator(u.params, op, cfg, seed=s) for s in (1, 2))
    # 1x, 2x phases: the unit's (rows 0-3; the blade-pass rows 4-5 keep a per-run phase)
    assert np.array_equal(g1.periodic_coefficients[:4], g2.periodic_coefficients[:4])
    n1, n2 = (DisturbanceGenerator(rig("A"), op, DisturbanceConfig(), seed=s) for s in (1, 2))
    assert not np.array_equal(n1.periodic_coefficients, n2.periodic_coefficients)  # nominal: per run
    assert "phase" not in repr(DisturbanceConfig())
    with pytest.raises(ValueError, match="runout_phase_rad"):
        replace(cfg, runout_phase_rad=(0.0, 1.0))


def test_unit_models_are_cached_on_disk(tmp_path, monkeypatch):
    from amb_env.model import build

    monkeypatch.setenv("AMB_ENV_CACHE", str(tmp_path))
    params = unit_params("A", 13)
    first = build_model(params, "wear", 0.4, speed_rpm=2000)
    files = list(tmp_path.glob("model_*.npz"))
    assert len(files) == 1
    build._build_cached.cache_clear()
    again = build_model(params, "wear", 0.4, speed_rpm=2000)
    assert again is not first and np.array_equal(again.lam, first.lam) and np.array_equal(again.Cm, first.Cm)
    with pytest.raises(ValueError, match="method"):
        build_model(params, method="fastest")
