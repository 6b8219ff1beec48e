"""scripts/make_measurement.py: records in every format, truth sidecar, hidden effects."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from amb_env.records import read_record, read_truth

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("make_measurement", ROOT / "scripts" / "make_measurement.py")
mm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mm)

FAULTS = ["--fault", "wear:0.5@0.1", "--fault", "loose_nut:1.0@0.2+0.05"]


@pytest.mark.parametrize("ext", ["npz", "mat", "csv"])
def test_writes_readable_record_and_truth(tmp_path, ext, capsys):
    out = tmp_path / f"run.{ext}"
    assert mm.main(["--duration", "0.3", "--seed", "2", *FAULTS, "--out", str(out)]) == 0
    rec = read_record(out)
    truth = read_truth(tmp_path / "run.truth.json", n_samples=rec.n_samples)
    assert rec.n_samples == 3000 and rec.fs == 1e4 and rec.speed_rpm == 2500.0
    assert [s.state for s in truth.segments] == ["reference", "wear", "loose_nut", "loose_nut"]
    assert truth.segments[1].start_sample == 1000
    assert truth.severity()[-1] == 1.0
    text = json.dumps(rec.metadata)
    assert "wear" not in text and "loose" not in text and "effect" not in text
    assert "wrote" in capsys.readouterr().err


def test_formats_hold_the_same_signals(tmp_path):
    args = ["--duration", "0.1", "--seed", "4", "--fault", "dry_run:1@0.05"]
    recs = {}
    for ext in ("npz", "mat", "csv"):
        out = tmp_path / f"r.{ext}"
        assert mm.main([*args, "--out", str(out), "--truth-out", str(tmp_path / f"{ext}.json")]) == 0
        recs[ext] = read_record(out)
    assert np.array_equal(recs["npz"].displacement, recs["mat"].displacement)
    np.testing.assert_allclose(recs["csv"].displacement, recs["npz"].displacement, rtol=1e-9,
                               atol=1e-18)
    assert read_truth(tmp_path / "npz.json").extra["effects"] == []


def test_same_seed_same_file_content(tmp_path):
    for name in ("a", "b"):
        assert mm.main(["--duration", "0.1", "--seed", "9", "--out", str(tmp_path / f"{name}.npz")]) == 0
    a, b = read_record(tmp_path / "a.npz"), read_record(tmp_path / "b.npz")
    assert np.array_equal(a.displacement, b.displacement)
    assert np.array_equal(a.current, b.current)


def test_options_change_the_record(tmp_path):
    base = ["--duration", "0.1", "--seed", "1"]
    mm.main([*base, "--out", str(tmp_path / "a.npz")])
    mm.main([*base, "--test-signal", "sine:100,220", "--amplitude-a", "0.1", "--speed-rpm", "1500",
             "--no-disturbances", "--out", str(tmp_path / "b.npz")])
    a, b = read_record(tmp_path / "a.npz"), read_record(tmp_path / "b.npz")
    assert b.speed_rpm == 1500.0
    assert np.abs(b.test_signal).max() <= 0.1 + 1e-12
    assert not np.allclose(a.displacement, b.displacement)


@pytest.mark.parametrize("bad", [["--fault", "rust:0.5"], ["--fault", "wear:2"],
                                 ["--test-signal", "square"], ["--speed-rpm", "100"]])
def test_bad_options_fail_cleanly(tmp_path, bad, capsys):
    assert mm.main(["--duration", "0.05", *bad, "--out", str(tmp_path / "x.npz")]) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_effects_go_only_into_truth(tmp_path):
    pytest.importorskip("amb_env.model.effects")
    out = tmp_path / "e.npz"
    assert mm.main(["--duration", "0.1", "--effect", "computation_delay", "--out", str(out)]) == 0
    plain = tmp_path / "p.npz"
    assert mm.main(["--duration", "0.1", "--out", str(plain)]) == 0
    effects = read_truth(tmp_path / "e.truth.json").extra["effects"]
    assert [e["name"] for e in effects] == ["computation_delay"]
    rec = read_record(out)
    assert "delay" not in json.dumps(rec.metadata) and "effect" not in json.dumps(rec.metadata)
    assert not np.allclose(rec.current, read_record(plain).current)


def test_record_out_of_the_actuator_range_is_written_marked(tmp_path, capsys):
    from amb_env.sim.limits import ActuatorLimitWarning

    ok, big = tmp_path / "ok.npz", tmp_path / "big.npz"
    assert mm.main(["--duration", "0.2", "--out", str(ok)]) == 0
    err = capsys.readouterr().err
    assert "actuator margins: coil current 0." in err and "OUT OF" not in err  # default 0.25 A: in range
    with pytest.warns(ActuatorLimitWarning):
        assert mm.main(["--duration", "0.2", "--amplitude-a", "4", "--out", str(big)]) == 0
    assert "OUT OF THE LINEAR RANGE" in capsys.readouterr().err
    assert read_record(ok).metadata["actuator_in_range"] is True
    meta = read_record(big).metadata
    assert meta["actuator_in_range"] is False and meta["coil_current_margin"] < 0
