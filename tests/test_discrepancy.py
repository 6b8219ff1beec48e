"""Discrepancy workflow: excitation check, fast evaluator, naming, files, report, CLI."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amb_env.channels import IDX_TEST
from amb_env.discrepancy import load_augmented, run_workflow, save_augmented
from amb_env.discrepancy.fastfrf import closed_loop_frf
from amb_env.discrepancy.fit import Evaluator, fit_effect, joint_refit, widened
from amb_env.discrepancy.frf import ExcitationError, estimate
from amb_env.discrepancy.study import STUDY_OFF, nominal
from amb_env.discrepancy.synth import synth_record
from amb_env.model.build import build_model
from amb_env.model.effects import EFFECTS
from amb_env.model.rigs import rig
from amb_env.records import GROUPS, MeasurementRecord, read_record, write_record

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("discrepancy_cli", ROOT / "scripts" / "discrepancy.py")
discrepancy_cli = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(discrepancy_cli)


@pytest.fixture(scope="module")
def rec():
    return synth_record(rig("A"), 5.0, seed=1)


@pytest.fixture(scope="module")
def short_rec():
    return synth_record(rig("A"), 1.0, seed=1)


def _without_axis(rec: MeasurementRecord, axis: int) -> MeasurementRecord:
    """``rec`` with no test signal on ``axis`` (its transfer function cannot be estimated)."""
    ts = rec.test_signal.copy()
    ts[:, axis] = 0.0
    return MeasurementRecord(fs=rec.fs, test_signal=ts, displacement=rec.displacement,
                             current=rec.current, speed_rpm=rec.speed_rpm)


def test_zero_axis_refused(rec):
    with pytest.raises(ExcitationError, match="y1.*cannot be estimated"):
        estimate(_without_axis(rec, 1))


def test_as_built_consistent(rec):
    obs = estimate(rec)
    z = Evaluator(obs, 2500.0, rig("A")).z(rig("A"))
    assert 0.7 < np.mean(np.abs(z) ** 2) < 1.4


def test_shaft_harmonics_do_not_inflate_sigma(rec):
    """Leaking 1x/2x components (not block-periodic) are removed before the spread."""
    t = np.arange(rec.n_samples) / rec.fs
    f1 = 2500.0 / 60.0
    sync = 2e-6 * np.cos(2 * np.pi * f1 * t) + 1e-6 * np.sin(4 * np.pi * f1 * t + 1.0)
    dirty = MeasurementRecord(fs=rec.fs, test_signal=rec.test_signal,
                              displacement=rec.displacement + sync[:, None],
                              current=rec.current, speed_rpm=rec.speed_rpm)
    obs = estimate(dirty)
    z = Evaluator(obs, 2500.0, rig("A")).z(rig("A"))
    assert 0.7 < np.mean(np.abs(z) ** 2) < 1.4
    assert np.all(obs.sigma <= 1.3 * estimate(rec).sigma)


def test_fast_evaluator_matches_reduced_model():
    f = np.arange(20.0, 1001.0, 20.0)
    for p in (rig("A"), EFFECTS["housing_mode"].apply(nominal(), f0_hz=300.0)):
        h = build_model(p, speed_rpm=2500.0).frequency_response(f)[:, :, IDX_TEST]
        hf = closed_loop_frf(p, 2500.0, f)
        assert np.abs(hf - h).max() / np.abs(h).max() < 2e-3


def test_augmented_roundtrip(tmp_path):
    path = save_augmented(tmp_path / "m.json", "A", ["housing_mode"],
                          [{"name": "computation_delay", "parameters": {"delay_s": 4e-5}}])
    p = load_augmented(path)
    assert not p.housing.enabled and p.controller.extra_delay_s == 4e-5
    (tmp_path / "bad.json").write_text('{"format": "x"}')
    with pytest.raises(ValueError, match="format"):
        load_augmented(tmp_path / "bad.json")


def test_names_hidden_delay_and_writes_report(tmp_path):
    truth = EFFECTS["computation_delay"].apply(nominal(), delay_s=6e-5)
    r = run_workflow(synth_record(truth, 5.0, seed=2), "A", list(STUDY_OFF), tmp_path)
    assert [e["name"] for e in r["named_effects"]][:1] == ["computation_delay"]
    assert abs(r["named_effects"][0]["parameters"]["delay_s"] - 6e-5) < 6e-6
    lo, hi = r["named_effects"][0]["ci95"]["delay_s"]
    assert lo <= r["named_effects"][0]["parameters"]["delay_s"] <= hi
    assert r["gap_reduction"] > 0.9 and not r["unexplained"]
    assert load_augmented(r["augmented_model"]).controller.extra_delay_s > 0
    doc = json.loads((tmp_path / "report.json").read_text())
    assert doc["figures"] and all((tmp_path / v).exists() for v in doc["figures"].values())
    assert "Named effects" in (tmp_path / "report.md").read_text()


@pytest.mark.parametrize("ext", ["npz", "mat", "csv"])
def test_cli_reads_every_format_and_names_the_unexcited_axis(tmp_path, short_rec, ext, capsys):
    """Every format round-trips the record exactly, and the CLI reads it: a record without
    excitation on y2 is refused with exit status 2 and a message naming the axis."""
    back = read_record(write_record(tmp_path / f"r.{ext}", short_rec))
    for g in GROUPS:  # bitwise: a save/load round trip of the same arrays
        assert np.array_equal(getattr(back, g), getattr(short_rec, g)), g
    assert back.fs == short_rec.fs and np.array_equal(back.speed_rpm, short_rec.speed_rpm)
    bad = write_record(tmp_path / f"bad.{ext}", _without_axis(short_rec, 3))
    assert discrepancy_cli.main(["--measured", str(bad), "--rig", "A", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "y2" in err and "cannot be estimated" in err


def test_cli_on_a_clean_record_names_nothing(tmp_path, short_rec):
    """The script itself (a subprocess, as a user runs it) on a record of the nominal model."""
    path = write_record(tmp_path / "r.csv", short_rec)
    run = subprocess.run([sys.executable, str(ROOT / "scripts/discrepancy.py"), "--measured",
                          str(path), "--rig", "A", "--out", str(tmp_path / "o"), "--json"],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert out["named_effects"] == [] and out["unexplained"] is False


def test_moved_effect_starts_from_nominal_values():
    """An effect the as-built nominal already has is fitted from (and around) its values."""
    eff = widened(EFFECTS["sensor_noncollocation"], rig("A"))
    assert eff.parameter("offset_m").lo < 0.072 < eff.parameter("offset_m").hi
    truth = EFFECTS["amplifier_bandwidth"].apply(rig("A"), corner_hz=1100.0)
    ev = Evaluator(estimate(synth_record(truth, 5.0, seed=3)), 2500.0, rig("A"))
    fit = fit_effect(ev, EFFECTS["amplifier_bandwidth"], rig("A"))
    assert abs(fit.values["corner_hz"] - 1100.0) < 11.0
    assert ev.bic(ev.z(rig("A")), 0) - fit.bic > 10


def test_joint_refit_removes_bias():
    """Two effects fitted one after the other are re-fitted together to the truth."""
    from amb_env.discrepancy.fit import EffectFit

    base = nominal()
    amp, dly = EFFECTS["amplifier_bandwidth"], EFFECTS["computation_delay"]
    truth = dly.apply(amp.apply(base, corner_hz=1000.0), delay_s=5e-5)
    ev = Evaluator(estimate(synth_record(truth, 5.0, seed=4)), 2500.0, base)
    start = [EffectFit(amp, {"corner_hz": 1200.0}, {}, 0.0, None, base),
             EffectFit(dly, {"delay_s": 3e-5}, {}, 0.0, None, base)]
    out = joint_refit(ev, base, start, max_nfev=30)
    assert abs(out[0].values["corner_hz"] - 1000.0) < 20.0
    assert abs(out[1].values["delay_s"] - 5e-5) < 3e-6
    assert np.mean(np.abs(out[-1].z) ** 2) < 1.5
    lo, hi = out[0].ci95["corner_hz"]
    assert lo < out[0].values["corner_hz"] < hi


def test_tonal_lines_on_excited_bins_are_dropped(rec):
    """A mains-like tone on an excited bin is coherent with the test signal: it biases the
    response there (the true model's z-score is large); :func:`tonal_lines` drops the bin."""
    from amb_env.discrepancy import locate
    from amb_env.discrepancy.frf import tonal_lines

    lines = tonal_lines(5, 2500.0, rec.fs)
    assert {50.0, 100.0, 300.0} <= set(lines) and lines[:2] == pytest.approx((5 * 2500 / 60, 10 * 2500 / 60))
    t = np.arange(rec.n_samples) / rec.fs
    cur = rec.current + 2e-3 * np.sin(2 * np.pi * 200.0 * t + 0.3)[:, None]  # 2 mA pickup at 4 x 50 Hz
    toned = MeasurementRecord(fs=rec.fs, test_signal=rec.test_signal, displacement=rec.displacement,
                              current=cur, speed_rpm=rec.speed_rpm)
    ev = Evaluator(estimate(toned), 2500.0, rig("A"))
    k = int(np.flatnonzero(ev.obs.f_hz == 200.0)[0])
    z = ev.z(rig("A"))
    assert np.abs(z[k]).max() > 5 * np.abs(np.delete(z, k, axis=0)).max()
    obs = estimate(toned, lines_hz=lines)
    assert 200.0 not in obs.f_hz and 100.0 not in obs.f_hz and 220.0 in obs.f_hz
    assert locate.gap(Evaluator(obs, 2500.0, rig("A")).z(rig("A"))) < 1.5


def test_every_refined_screen_is_fitted_jointly(monkeypatch):
    """An effect that ranks 5th of 5 distinct effects in the linearised screen still gets its
    joint fit (issue 19: a 0.85-sample computation delay on test unit 5 ranked 5th, and with
    only the 3 best fitted jointly it was never named; fitted jointly it explained the gap).
    The screen is stubbed: one delay, the two linearisation points, and five effects whose
    profiled BICs rank them a < b < c < d < e at the first point and worse at the second."""
    from types import SimpleNamespace

    import amb_env.discrepancy.naming as naming

    bics = {"a": 10.0, "b": 20.0, "c": 30.0, "d": 40.0, "e": 50.0, "f": 60.0}
    refined: list[str] = []

    def screen(name: str, bic: float):
        prof = SimpleNamespace(jac=None, shift=lambda effect, values: (np.zeros(2), []))
        return SimpleNamespace(effect=SimpleNamespace(name=name), values={"v": bic}, bic=bic, prof=prof)

    def fake_coarse(cal, st, names, effects, jac=None):
        offset = 0.0 if jac is None else 100.0  # the prior-mean point screens worse
        return [screen(n, bics[n] + offset) for n in names]

    def fake_refine(c):
        refined.append(c.effect.name)
        return SimpleNamespace(effect=c.effect, values=c.values, bic=c.bic - 1.0)

    monkeypatch.setattr(naming, "delay_options", lambda prob: [1])
    monkeypatch.setattr(naming, "_coarse", fake_coarse)
    monkeypatch.setattr(naming, "refine", fake_refine)
    prob = SimpleNamespace(delay_samples=1, z=lambda t: np.zeros(3))
    cal = SimpleNamespace(problem=prob, by_delay={}, jac0=np.zeros((3, 2)))
    st = naming.State(np.zeros(2), [], np.zeros(3), 0.0)
    cands = naming._delay_candidates(cal, st, list(bics), {})
    assert refined == ["a", "b", "c", "d", "e"]  # the N_REFINE best screens; f (6th) is not refined
    assert [c[0].effect.name for c in cands] == ["a", "b", "c", "d", "e"]  # each refined effect, best first
    assert naming.N_JOINT >= naming.N_REFINE
