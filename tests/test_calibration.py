"""Calibration before naming (issue 18): identification signal, MAP calibration, twin file.

The hand-built unit is the study nominal (rig A, catalog effects off) with known deviations
of five tolerance rows; its record is simulated with the reduced model
(:func:`~amb_env.discrepancy.synth.synth_record`, 20 s, zippered multisine, sensor noise),
while the calibration evaluates the fast per-bin loop: two different computation paths,
so the checks are statistical (95 % intervals, gap near 1), not bitwise.
"""

from __future__ import annotations

import json
import re

import gymnasium as gym
import numpy as np
import pytest

from amb_env import FLEET_ENV_ID
from amb_env.discrepancy.calibrate import calibrate, parameters
from amb_env.discrepancy.calreport import report_rows
from amb_env.discrepancy.fit import Evaluator
from amb_env.discrepancy.frf import estimate
from amb_env.discrepancy.study import STUDY_OFF, nominal
from amb_env.discrepancy.synth import synth_record
from amb_env.discrepancy.workflow import load_augmented, run_workflow
from amb_env.model.fleet import load_unit
from amb_env.model.tolerances import apply_values
from amb_env.model.twin import TWIN_UNIT_ID, TwinFileError, load_twin
from amb_env.sim.signals import Multisine, make_test_signal

#: relative deviations of the hand-built unit: 0.8-1.2 prior sd, except shaft.E -6 % = 4.8 prior
#: sd, outside the table's +-3 sd band (+-3.75 %)
DEVIATIONS = {"shaft.E": -0.06, "bearing1.pole_area": -0.06, "sensor.gain": 0.02, "seal.clearance": 0.06}


@pytest.fixture(scope="module")
def case():
    base = nominal()
    from amb_env.model.tolerances import nominal_values

    nom = nominal_values("A")
    truth_values = {k: nom[k] * (1 + d) for k, d in DEVIATIONS.items()}
    truth, _ = apply_values(base, truth_values)
    rec = synth_record(truth, 20.0, seed=3, signal="zippered")
    obs = estimate(rec)
    q = base.nominal.flow_m3h
    ev = Evaluator(obs, float(rec.speed_rpm), base, flow_m3h=q, temperature_c=None)
    cal = calibrate(ev, base, flow_m3h=q, temperature_c=None)
    rows = {r["parameter"]: r for r in report_rows(cal)}
    return dict(base=base, rec=rec, obs=obs, ev=ev, cal=cal, rows=rows, truth=truth_values, nominal=nom)


def test_zippered_multisine_has_disjoint_lines_per_axis():
    z = make_test_signal("zippered", seed=1)
    assert isinstance(z, Multisine) and z.zipper
    spectra = np.abs(np.fft.rfft(z.generate(z.block), axis=0))
    on = spectra > 1e-6 * spectra.max()
    assert not np.any(on.sum(axis=1) > 1)  # no bin on two axes
    lines = [set(np.flatnonzero(on[:, a])) for a in range(4)]
    union = set().union(*lines)
    plain = np.abs(np.fft.rfft(make_test_signal("multisine", seed=1).generate(z.block), axis=0))
    assert union == set(np.flatnonzero(plain[:, 0] > 1e-6 * plain.max()))  # the same 50 lines, dealt out
    assert all(len(s) >= 12 for s in lines)
    assert np.allclose(z.axis_tones_hz(1), z.tones_hz[1::4])
    with pytest.raises(ValueError, match="zipper"):
        Multisine(f_lo=20.0, f_hi=40.0, zipper=True)  # 2 lines cannot cover 4 axes


def test_zippered_record_gives_one_axis_per_bin(case):
    obs = case["obs"]
    assert obs.mode == "response" and obs.value.shape == (50, 8)
    assert np.all(np.sum(np.abs(obs.u) > 1e-9 * np.abs(obs.u).max(), axis=1) == 1)


def test_calibration_recovers_known_deviations(case):
    rows, truth = case["rows"], case["truth"]
    for name, v in truth.items():
        r = rows[name]
        assert r["identifiable"], name
        if name != "shaft.E":  # within the prior: the 95 % interval holds the truth
            assert r["ci95"][0] <= v <= r["ci95"][1], (name, r, v)
        # the estimate moved most of the way (the prior shrinks it a little): error below half the deviation
        assert abs(r["estimate"] - v) < abs(v - r["nominal"]) / 2, (name, r["estimate"], v)
    gap0 = float(np.mean(np.abs(case["ev"].z(case["base"])) ** 2))
    gap1 = float(np.mean(np.abs(case["cal"].z) ** 2))
    assert gap0 > 50 and gap1 < 1.5, (gap0, gap1)  # noise level 1; 1.5 leaves room for model error
    assert rows["controller.delay_samples"]["estimate"] == 1.0 and rows["controller.delay_samples"]["identifiable"]


def test_parameter_outside_its_prior_range_is_reported(case):
    r = case["rows"]["shaft.E"]
    assert r["outside_prior"] and r["estimate"] < r["prior_band"][0]
    # 4.8 prior sd out, the prior shrinks the estimate a little (the Laplace interval assumes a
    # truth from the prior): within 1 % of the truth, 6 % from the nominal
    assert abs(r["estimate"] / case["truth"]["shaft.E"] - 1) < 0.01
    assert not any(r["outside_prior"] for k, r in case["rows"].items() if k not in DEVIATIONS)


def test_unidentifiable_parameter_is_prior_only(case):
    r = case["rows"]["disk.shaft nut.mass"]  # 80 g next to the impeller: no visible effect
    assert not r["identifiable"]
    assert r["posterior_sd_ratio"] > 0.8
    assert abs(r["estimate"] - r["nominal"]) < 0.5 * r["prior_spread"]
    assert r["ci95"][1] - r["ci95"][0] > 0.8 * 2 * 1.96 * r["prior_spread"]  # about the prior's interval
    # unknown inputs are parameters; a known one is not
    names = [p.name for p in parameters(case["base"], None, 20.0)]
    assert "op.flow_m3h" in names and "op.temperature_c" not in names
    assert "amplifier.bandwidth_hz" not in names and "housing.f0_hz" not in names  # effects the nominal lacks


def test_fisher_directions_are_orthonormal_and_ranked(case):
    cal = case["cal"]
    V = cal.directions
    assert np.allclose(V.T @ V, np.eye(V.shape[1]), atol=1e-8)
    assert np.all(np.diff(cal.fisher_eig) <= 1e-9 * cal.fisher_eig[0])
    assert 3 <= cal.n_determined < len(cal.problem.pars)


@pytest.fixture(scope="module")
def twin(case, tmp_path_factory):
    out = tmp_path_factory.mktemp("wf") / "out"
    res = run_workflow(case["rec"], "A", list(STUDY_OFF), out, flow_m3h=case["base"].nominal.flow_m3h)
    return res, out


def test_workflow_keys_and_twin_round_trip(case, twin):
    res, out = twin
    assert res["named_effects"] == [] and not res["unexplained"]
    assert res["gap_after_calibration"] == res["gap_after"] < 1.5 < res["gap_before"]
    assert res["twin_model"] == str(out / "twin.json")
    cal = {r["parameter"]: r for r in res["calibrated"]}
    assert set(cal) >= set(DEVIATIONS)
    assert all(set(r) >= {"parameter", "nominal", "estimate", "ci95", "prior_spread", "identifiable"}
               for r in res["calibrated"])
    tw = load_twin(out / "twin.json")
    for name in DEVIATIONS:
        assert tw.doc["values"][name] == pytest.approx(cal[name]["estimate"], rel=1e-12)
    u = load_unit(out / "twin.json")
    assert u.unit_id == TWIN_UNIT_ID and u.params == tw.params == load_augmented(out / "twin.json")
    assert u.params.elements[0].E == pytest.approx(cal["shaft.E"]["estimate"], rel=1e-12)
    with np.load(out / "twin.npz", allow_pickle=False) as z:
        f = res["_arrays"]["obs"].f_hz  # the mains bins (100, 200, 300 Hz) left out
        assert z["h_calibrated"].shape == (47, 8, 4) and np.array_equal(z["f_hz"], f) and 200.0 not in f
    assert {"twin.json", "twin.npz", "calibration.png", "report.md"} <= {p.name for p in out.iterdir()}


def test_environment_loads_the_twin_both_ways(twin):
    _, out = twin
    small = dict(speed_range_rpm=(2500.0, 2500.0), episode_blocks=12, onset_range_s=(0.1, 0.3))
    env = gym.make(FLEET_ENV_ID, unit=str(out / "twin.json"), model=str(out / "twin.json"), **small)
    _, info = env.reset(seed=0)
    assert info["unit_id"] == TWIN_UNIT_ID
    env.step(0)
    env.close()


@pytest.mark.parametrize("change, key", [
    ({"format": "amb-fault-gym unit"}, None),  # then it is no twin: load_twin says format
    ({"version": 2}, "version"),
    ({"values": {"bearing1.gap": 1e-3}}, "values.bearing1.gap"),
    ({"values": {"bearing1.g0": "0.5 mm"}}, "values.bearing1.g0"),
    ({"effects": [{"name": "flux", "parameters": {}}]}, "effects[0].name"),
    ({"extra": 1}, "extra"),
])
def test_malformed_twin_is_refused_with_the_key(twin, tmp_path, change, key):
    _, out = twin
    doc = {**json.loads((out / "twin.json").read_text()), **change}
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(TwinFileError, match=re.escape(f"key '{key or 'format'}'")) as e:
        load_twin(bad)
    assert str(bad) in str(e.value) and "Fix:" in str(e.value)


def test_effect_the_calibration_mimics_is_named(case):
    """An eddy-current lag on the hand-built unit: the calibration alone absorbs part of it
    (its lag trades against the delay and the pole areas), so it is screened with the
    calibration profiled out and named; the unit's deviations are still recovered."""
    from amb_env.model.effects import EFFECTS

    truth, _ = apply_values(case["base"], case["truth"])
    truth = EFFECTS["eddy_current_lag"].apply(truth, corner_hz=1500.0)
    rec = synth_record(truth, 20.0, seed=5, signal="zippered")
    res = run_workflow(rec, "A", list(STUDY_OFF), flow_m3h=case["base"].nominal.flow_m3h)
    assert [e["name"] for e in res["named_effects"]] == ["eddy_current_lag"], res["named_effects"]
    lo, hi = res["named_effects"][0]["ci95"]["corner_hz"]
    assert lo <= 1500.0 <= hi and hi / lo < 1.5
    assert res["gap_after"] < 1.5 and res["gap_after_calibration"] > 10 * res["gap_after"], res["gap_after"]
    rows = {r["parameter"]: r for r in res["calibrated"]}
    assert rows["sensor.gain"]["ci95"][0] <= case["truth"]["sensor.gain"] <= rows["sensor.gain"]["ci95"][1]


def test_subspace_covariance_is_the_error_covariance_of_the_subspace_fit():
    """A linear-Gaussian MAP problem fitted along its two best-determined directions only:
    the Monte-Carlo covariance of ``t_hat - t`` (truth drawn from the prior, unit noise)
    matches :func:`subspace_covariance` within sampling error (4000 draws: ~5 % on a
    variance); the full Laplace ``(J^T J + I)^-1`` is too small along the unfitted
    directions (the old intervals, issue 18's 0.88 coverage). With every direction fitted
    the two agree to rounding."""
    from amb_env.discrepancy.calibrate import subspace_covariance

    rng = np.random.default_rng(0)
    n, p, d = 40, 4, 2
    J = rng.normal(size=(n, p)) @ np.diag([3.0, 2.0, 0.6, 0.3])
    V = np.linalg.eigh(J.T @ J)[1][:, ::-1]
    B = V[:, :d]
    K = J @ B
    est = B @ np.linalg.solve(K.T @ K + np.eye(d), K.T)  # t_hat = est @ y
    t = rng.normal(size=(4000, p))
    y = t @ J.T + rng.normal(size=(4000, n))
    err = y @ est.T - t
    mc = err.T @ err / len(err)
    cov = subspace_covariance(J, B)
    laplace = np.linalg.inv(J.T @ J + np.eye(p))
    assert np.allclose(np.diag(mc), np.diag(cov), rtol=0.1), (np.diag(mc), np.diag(cov))
    assert np.all(np.diag(laplace)[-2:] < 0.8 * np.diag(mc)[-2:])  # the old formula under-covers
    assert np.allclose(subspace_covariance(J, V), laplace, atol=1e-12)
    # an effect coordinate (flat prior) fitted along: its variance is the Laplace one too
    je = rng.normal(size=(n, 1))
    full = np.concatenate([J, je], axis=1)
    lap_e = np.linalg.pinv(full.T @ full + np.diag([1.0] * p + [0.0]))
    assert np.allclose(subspace_covariance(J, V, je), lap_e, atol=1e-10)


def test_housing_starts_bracket_the_peak_bin_and_include_a_weak_mode():
    """A mode between excited bins lies above the peak bin as often as below, and a start
    deeper than the mode misfits more than no mode: the starts take ``f_k`` x 0.97, 1, 1.03
    and a weak amplitude (the range's lowest coupling)."""
    from amb_env.discrepancy.fit import housing_starts, to_phys
    from amb_env.model.effects import EFFECTS

    class Obs:
        f_hz = np.arange(20.0, 1001.0, 20.0)
        channels = ["x1<-x1", "y1<-y1"]

    z = np.zeros((Obs.f_hz.size, 2), complex)
    z[list(Obs.f_hz).index(520.0)] = [3.0, 4.0]
    free = [p for p in EFFECTS["housing_mode"].parameters if p.fitted]
    vals = [{p.name: to_phys(p, float(x)) for p, x in zip(free, s, strict=True)}
            for s in housing_starts(Obs, z, nominal(), free)]
    f0s = {round(v["f0_hz"], 1) for v in vals}
    assert {504.4, 520.0, 535.6} <= f0s, f0s
    coupling_lo = next(p.lo for p in free if p.name == "coupling")
    assert any(abs(v["coupling"] - coupling_lo) < 1e-9 and v["f0_hz"] > 520.0 for v in vals)
