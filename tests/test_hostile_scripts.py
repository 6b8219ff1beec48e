"""Hostile inputs to every script: refused before any work, exit 2, one line, no traceback.

Table-driven: each row runs one script in a subprocess with the cheapest arguments that
reach the check. Also the data-loss cases of issue 15 (an existing good output survives
every failure and every odd name) and the resume caches (a mismatch or a damaged entry is
never reused).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _write_safety import hidden_leftovers, limit_file_size, read_only_dir

ROOT = Path(__file__).resolve().parents[1]
#: Wall-time limit per refused run [s]: the checks take well under 1 s on an idle machine
#: (see the measurements in the report); generous for CI machines under load.
LIMIT_S = 10.0
#: Checks that need the environment's configuration class (heavy imports, no env built).
LIMIT_HEAVY_S = 60.0

MM, DISC, STUDY, TRAIN = "make_measurement", "discrepancy", "discrepancy_study", "train_agent"
EVAL, BENCH, TRANSFER = "evaluate_episodes", "benchmark_detectors", "benchmark_transfer"
OUT = ["--out", "{d}/x.npz"]

CASES = [
    # make_measurement: output paths, numbers, specs
    (MM, ["--out", "{d}/run"], "extension '(none)' is not supported"),
    (MM, ["--out", "{d}/run.txt"], "end the name in one of .npz, .mat, .csv"),
    (MM, ["--out", "{d}"], "is a directory"),
    (MM, ["--out", "{ro}/x.npz"], "cannot create files in"),
    (MM, ["--out", "{file}/x.npz"], "is not a directory"),
    (MM, ["--duration", "-1", *OUT], "--duration: -1: out of range"),
    (MM, ["--duration", "nan", *OUT], "--duration: nan: not finite"),
    (MM, ["--duration", "1e9", *OUT], "out of range"),
    (MM, ["--seed", "-3", *OUT], "--seed: -3: out of range"),
    (MM, ["--speed-rpm", "100", *OUT], "--speed-rpm: 100: out of range"),
    (MM, ["--flow-m3h", "1e9", *OUT], "--flow-m3h"),
    (MM, ["--amplitude-a", "inf", *OUT], "not finite"),
    (MM, ["--fault", "wear:0.5@100", "--duration", "1", *OUT], "not inside the 1 s record"),
    (MM, ["--fault", "rust:0.5", *OUT], "'rust'"),
    (MM, ["--fault", "wear:2", *OUT], "(0, 1]"),
    (MM, ["--fault", "wear", *OUT], "expected NAME:SEVERITY"),
    (MM, ["--effect", "computation_delay:delay_s=1", *OUT], "'delay_s' = 1 s is outside its physical range"),
    (MM, ["--effect", "housing_mode:f0_hz=-5", *OUT], "outside its physical range"),
    (MM, ["--effect", "nope", *OUT], "unknown effect 'nope'"),
    (MM, ["--test-signal", "square", *OUT], "unknown test signal"),
    (MM, ["--test-signal", "sine:99999", *OUT], "fs/2"),
    (MM, ["--truth-out", "{d}/x.npz", *OUT], "is the record file itself"),
    (MM, ["--rig", "C", *OUT], "--rig: 'C': invalid choice"),
    (MM, ["--bogus", *OUT], "unrecognized argument"),
    (MM, [], "--out: (missing): required"),
    (MM, ["--out"], "--out: (no value): expected one argument"),
    # discrepancy
    (DISC, ["--measured", "{d}/missing.npz", "--rig", "A", "--out", "{d}/o"], "no such file"),
    (DISC, ["--measured", "{file}", "--rig", "A", "--out", "{d}/o"], "not a record format"),
    (DISC, ["--measured", "{junk}", "--rig", "A", "--out", "{keep}"], "not part of a discrepancy output set"),
    (DISC, ["--measured", "{junk}", "--rig", "A", "--out", "{file}"], "not a directory"),
    (DISC, ["--measured", "{junk}", "--rig", "A", "--out", "{d}/o", "--nominal-without", "nope"],
     "unknown effect 'nope'"),
    (DISC, ["--measured", "{junk}", "--rig", "A", "--out", "{d}/o"], "--measured"),
    (DISC, ["--measured", "{junk}", "--rig", "C", "--out", "{d}/o"], "invalid choice"),
    (DISC, ["--measured", "{junk}", "--rig", "A", "--out", "{ro}/sub"], "cannot create files in"),
    (DISC, ["--measured", "{junk}", "--rig", "A", "--out", "{d}/o", "--flow-m3h", "-1"], "--flow-m3h: -1"),
    (DISC, ["--measured", "{junk}", "--rig", "A", "--out", "{d}/o", "--flow-m3h", "nan"], "--flow-m3h: nan"),
    (DISC, ["--measured", "{junk}", "--rig", "A", "--out", "{d}/o", "--temperature-c", "200"],
     "--temperature-c: 200"),
    (DISC, ["--measured", "{junk}", "--rig", "A", "--out", "{d}/o", "--temperature-c", "warm"],
     "--temperature-c: warm: not a number"),
    # discrepancy_study: counts, resume
    (STUDY, ["--draws", "-1", "--out", "{d}/s.jsonl"], "--draws: -1: out of range"),
    (STUDY, ["--draws", "0", "--none", "0", "--pairs", "0", "--outside", "0", "--out", "{d}/s.jsonl"],
     "no cases at all"),
    (STUDY, ["--workers", "0", "--out", "{d}/s.jsonl"], "--workers: 0"),
    (STUDY, ["--duration", "5", "--out", "{study}"], "--duration: 5.0: the resume file"),
    (STUDY, ["--out", "{old_study}"], "has no study header"),
    (STUDY, ["--out", "{d}/study_v2.jsonl"], "(file format): 4: the resume file"),  # rows of an older format
    (STUDY, ["--tolerance-scale", "-1", "--out", "{d}/s.jsonl"], "--tolerance-scale: -1"),
    (STUDY, ["--tolerance-scale", "inf", "--out", "{d}/s.jsonl"], "--tolerance-scale: inf"),
    (STUDY, ["--tolerance-scale", "0", "--out", "{study}"], "--tolerance-scale: 0.0: the resume file"),
    (STUDY, ["--signal", "chirp", "--out", "{d}/s.jsonl"], "--signal: 'chirp': invalid choice"),
    (MM, ["--test-signal", "zippered:5", *OUT], "takes no ':' parameters"),
    (STUDY, ["--out", "{d}"], "is a directory"),
    # train_agent: counts, ranges, resume
    (TRAIN, ["--algo", "ppo", "--timesteps", "-5", "--out", "{d}/t"], "--timesteps: -5: out of range"),
    (TRAIN, ["--algo", "ppo", "--n-envs", "0", "--out", "{d}/t"], "--n-envs: 0"),
    (TRAIN, ["--algo", "ppo", "--gamma", "2", "--out", "{d}/t"], "--gamma: 2: out of range"),
    (TRAIN, ["--algo", "ppo", "--eval-episodes", "0", "--out", "{d}/t"], "--eval-episodes: 0"),
    (TRAIN, ["--algo", "ppo", "--env-kwargs", "[1]", "--out", "{d}/t"], "not an object"),
    (TRAIN, ["--algo", "ppo", "--out", "{file}"], "not a directory"),
    (TRAIN, ["--algo", "ppo", "--out", "{ro}/t"], "cannot create files in"),
    (TRAIN, ["--algo", "ppo", "--out", "{train}", "--resume"], "--seed: 0: the checkpoints"),
    (TRAIN, ["--algo", "ppo", "--out", "{train}"], "holds checkpoints of an earlier run"),
    (TRAIN, ["--algo", "sac", "--out", "{d}/t"], "--algo: 'sac': invalid choice"),
    (TRAIN, ["--out", "{d}/t"], "--algo: (missing)"),
    # evaluate_episodes / benchmark_detectors
    (EVAL, ["--agent", "nope"], "neither a baseline nor an existing file"),
    (EVAL, ["--agent", "{d}"], "not a regular file"),
    (EVAL, ["--agent", "always_reference", "--episodes", "0"], "--episodes: 0"),
    (EVAL, ["--agent", "always_reference", "--env-kwargs", "{"], "not valid JSON"),
    (EVAL, ["--agent", "always_reference", "--out", "{file}"], "not a directory"),
    (BENCH, ["--episodes", "0"], "--episodes: 0"),
    (BENCH, ["--train-episodes", "-2"], "--train-episodes: -2"),
    (BENCH, ["--agents", "{d}/missing.agent"], "no such file or directory"),
    (BENCH, ["--address", "tcp://127.0.0.1:1"], "needs --executor dask"),
    (BENCH, ["--out", "{file}"], "not a directory"),
    (BENCH, ["--world", "real"], "--world: 'real': invalid choice"),
    (BENCH, ["--world", "fleet", "--env-kwargs", '{"ideal": true}'], "would turn the fleet world back"),
    # benchmark_transfer
    (TRANSFER, ["--strategies", "nominal", "twin", "oracle"], "--strategies: 'twin': invalid choice"),
    (TRANSFER, ["--agents", "{d}/missing.agent"], "missing.agent: no such file"),
    (TRANSFER, ["--agents", "{d}"], "not a regular file"),
    (TRANSFER, ["--agents", "{file}", "--strategies", "nominal", "oracle"], "not in --strategies"),
    (TRANSFER, ["--strategies", "nominal", "fleet_randomized"], "'oracle' is needed for gap_closed"),
    (TRANSFER, ["--strategies", "nominal", "oracle", "oracle"], "a strategy is repeated"),
    (TRANSFER, ["--strategies", "ppo"], "--strategies: 'ppo': invalid choice"),
    (TRANSFER, ["--conditions", "winter"], "--conditions: 'winter': invalid choice"),
    (TRANSFER, ["--effects", "nope"], "unknown effect 'nope'"),
    (TRANSFER, ["--effects", "computation_delay:delay_s=1"], "outside its physical range"),
    (TRANSFER, ["--units", "0"], "--units: 0: out of range"),
    (TRANSFER, ["--episodes-per-unit", "0"], "--episodes-per-unit: 0"),
    (TRANSFER, ["--seed", "10000"], "--seed: 10000: out of range"),
    (TRANSFER, ["--train-episodes", "8"], "--train-episodes: 8: out of range"),
    (TRANSFER, ["--fleet-units", "0"], "--fleet-units: 0"),
    (TRANSFER, ["--address", "tcp://127.0.0.1:1"], "needs --executor dask"),
    (TRANSFER, ["--out", "{file}"], "not a directory"),
    (TRANSFER, ["--executor", "ray"], "--executor: 'ray': invalid choice"),
    (TRANSFER, ["--processes", "0"], "--processes: 0: out of range"),
    (TRANSFER, ["--processes", "two"], "--processes: two: not an integer"),
    # benchmark_unknown
    ("benchmark_unknown", ["--episodes", "0"], "--episodes: 0"),
    ("benchmark_unknown", ["--unknown-episodes", "2"], "--unknown-episodes: 2"),
    ("benchmark_unknown", ["--train-episodes", "8"], "--train-episodes: 8"),
    ("benchmark_unknown", ["--supervised-train-episodes", "96"], "--supervised-train-episodes: 96: is fewer"),
    ("benchmark_unknown", ["--world", "mars"], "--world: 'mars': invalid choice"),
    ("benchmark_unknown", ["--episode-blocks", "10"], "--episode-blocks: 10"),
    ("benchmark_unknown", ["--address", "tcp://127.0.0.1:1"], "needs --executor dask"),
    ("benchmark_unknown", ["--out", "{file}"], "not a directory"),
    ("benchmark_unknown", ["--env-kwargs", '{"unknown_menu": ["coil_short"]}'], "is set by the benchmark"),
    ("benchmark_unknown", ["--strategies", "twin"], "--strategies: twin: is not a strategy"),
    ("benchmark_unknown", ["--world", "ideal", "--strategies", "oracle"], "oracle needs the fleet world"),
    ("benchmark_unknown", ["--no-severity", "x"], "x: unrecognized argument(s)"),
    ("benchmark_unknown", ["--strategies", "nominal,nominal"], "repeats a name"),
    ("benchmark_unknown", ["--world", "ideal", "--strategies", "baseline_normalized"], "needs the fleet world"),
    ("benchmark_unknown", ["--aggregate-blocks", "0"], "--aggregate-blocks: 0: is not an integer in 1..30"),
    ("benchmark_unknown", ["--aggregate-blocks", "1,x"], "--aggregate-blocks: x: is not an integer"),
    ("benchmark_unknown", ["--aggregate-blocks", "8,8"], "repeats a value"),
    ("benchmark_unknown", ["--eval-seed", "-1"], "--eval-seed: -1"),
    ("benchmark_unknown", ["--eval-seed", "x"], "--eval-seed: x: not an integer"),
    ("benchmark_unknown", ["--study-only", "--strategies", "none"], "leaves nothing to run"),
    # benchmark_severity
    ("benchmark_severity", ["--episodes", "4"], "--episodes: 4"),
    ("benchmark_severity", ["--train-episodes", "8"], "--train-episodes: 8"),
    ("benchmark_severity", ["--oracle-train-episodes", "0"], "--oracle-train-episodes: 0"),
    ("benchmark_severity", ["--strategies", "twin"], "--strategies: twin: is not allowed"),
    ("benchmark_severity", ["--strategies", "oracle,oracle"], "repeats a name"),
    ("benchmark_severity", ["--heads", "quantile"], "--heads: quantile: is not allowed"),
    ("benchmark_severity", ["--windows", "0"], "--windows: 0: out of range"),
    ("benchmark_severity", ["--windows", "1,x"], "--windows: x: not an integer"),
    ("benchmark_severity", ["--windows", "1,1"], "repeats a value"),
    ("benchmark_severity", ["--plot-head", "bank w=3"], "is not one of the run's heads"),
    ("benchmark_severity", ["--eval-seed", "x"], "--eval-seed: x: not an integer"),
    ("benchmark_severity", ["--address", "tcp://127.0.0.1:1"], "needs --executor dask"),
    ("benchmark_severity", ["--out", "{file}"], "not a directory"),
    # the rest of scripts/
    ("reproduce_paper", ["--rig", "C"], "invalid choice"),
    ("reproduce_paper", ["--plots", "{file}"], "not a directory"),
    ("reproduce_paper", ["--test-amplitude", "0"], "--test-amplitude: 0: out of range"),
    ("reproduce_paper", ["--test-amplitude", "nan"], "--test-amplitude: nan: not finite"),
    ("model_report", ["--plots", "{file}"], "not a directory"),
    ("fleet_report", ["--units", "0"], "--units: 0: out of range"),
    ("fleet_report", ["--tolerance-scale", "-1"], "--tolerance-scale: -1"),
    ("fleet_report", ["--plots", "{file}"], "not a directory"),
    ("bench_env", ["--steps", "0"], "--steps: 0"),
    ("bench_features", ["--repeats", "0"], "--repeats: 0"),
    ("bench_sim", ["--model", "C"], "invalid choice"),
    ("ab_env", ["--baseline", "{d}"], "no amb_env package there"),
    ("ab_env", [], "both sides would run the same checkout and kwargs"),
    ("ab_env", ["--kwargs", "{"], "--kwargs: {: not valid JSON"),
    ("ab_env", ["--kwargs-b", "[1]"], "a JSON list, not an object"),
    ("ab_env", ["--env-id", "amb_env/AMBPump-v9"], "--env-id: 'amb_env/AMBPump-v9': invalid choice"),
    ("ab_env", ["--kwargs", '{"rig": "B"}', "--compare-ideal"], "sets 'rig', which the script sets"),
    ("ab_env", ["--num-envs", "0", "--compare-ideal"], "--num-envs: 0"),
    ("bench_env", ["--new-unit-only", "--num-workers", "0"], "--num-workers: 0"),
    ("calibrate_rotor", ["--rig", "C"], "invalid choice"),
    ("tune_controller", ["--maxfev", "0"], "--maxfev: 0"),
    ("mem_env", ["--num-envs", "0"], "--num-envs: 0"),
]

#: Refused after the heavy imports (the environment's EnvConfig checks them), before any roll-out.
HEAVY_CASES = [
    (EVAL, ["--agent", "always_reference", "--env-kwargs", '{"foo": 1}'], "unexpected keyword argument 'foo'"),
    (EVAL, ["--agent", "always_reference", "--env-kwargs", '{"unit": -1}'], "unit = -1: must be an integer >= 0"),
    ("ab_env", ["--kwargs", '{"fleet_size": 0}', "--compare-ideal"], "--kwargs: fleet_size = 0"),
    ("ab_env", ["--kwargs-b", '{"unti": 3}'], "unexpected keyword argument 'unti'"),
]


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    """Paths the rows refer to: a plain file, a read-only dir, stale resume caches, ..."""
    d = tmp_path_factory.mktemp("hostile")
    (d / "file.txt").write_text("not a directory\n")
    (d / "junk.npz").write_bytes(b"not a record")
    (d / "keep").mkdir()
    (d / "keep" / "my_notes.txt").write_text("precious")
    (d / "ro" / "sub").mkdir(parents=True)  # writable, but in a read-only parent
    from scripts.discrepancy_study import STUDY_FORMAT

    for name, fmt in (("study.jsonl", STUDY_FORMAT), ("study_v2.jsonl", 2)):
        (d / name).write_text(json.dumps({"study_header": {"format": fmt, "duration": 20.0, "tolerance_scale": 1.0,
                                                           "signal": "zippered"}}) + "\n")
    (d / "old_study.jsonl").write_text(json.dumps({"kind": "single", "index": 0, "seed": 1}) + "\n")
    ckpt = d / "train" / "checkpoints"
    ckpt.mkdir(parents=True)
    (ckpt / "model_2048_steps.zip").write_bytes(b"PK")
    opts = {"algo": "ppo", "rig": "A", "seed": 1, "n_envs": 16, "gamma": 0.0, "episode_blocks": None,
            "env_kwargs": None}
    (d / "train" / "train_options.json").write_text(json.dumps(opts))
    names = {"d": d, "file": d / "file.txt", "junk": d / "junk.npz", "keep": d / "keep", "ro": d / "ro",
             "study": d / "study.jsonl", "old_study": d / "old_study.jsonl", "train": d / "train"}
    with read_only_dir(d / "ro"):
        yield {k: str(v) for k, v in names.items()}


def run_script(name: str, argv: list[str], *, preexec_fn=None, timeout: float = 300.0):
    """Run ``scripts/<name>.py argv``; (completed process, wall time [s])."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / f"{name}.py"), *argv], capture_output=True,
                         text=True, cwd=ROOT, env=env, timeout=timeout, preexec_fn=preexec_fn)
    return run, time.perf_counter() - t0


def _fill(arg: str, places: dict) -> str:
    """``arg`` with ``{name}`` replaced by the path ``places[name]`` (JSON braces kept)."""
    for k, v in places.items():
        arg = arg.replace("{" + k + "}", v)
    return arg


def _check_refused(script: str, argv: list[str], fragment: str, places: dict, limit: float) -> None:
    run, wall = run_script(script, [_fill(a, places) for a in argv])
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert run.returncode == 2, (run.returncode, run.stderr[-2000:])
    assert "Traceback" not in run.stderr + run.stdout
    assert len(lines) == 1 and lines[0].startswith("error: "), run.stderr
    assert fragment in lines[0], lines[0]
    assert wall < limit, f"{script} took {wall:.1f} s to refuse {argv}"


@pytest.mark.parametrize(("script", "argv", "fragment"), CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_bad_argument_is_refused_at_once(script, argv, fragment, places):
    _check_refused(script, argv, fragment, places, LIMIT_S)


@pytest.mark.parametrize(("script", "argv", "fragment"), HEAVY_CASES)
def test_bad_env_kwargs_refused_before_any_rollout(script, argv, fragment, places):
    _check_refused(script, argv, fragment, places, LIMIT_HEAVY_S)


def test_every_script_is_covered():
    covered = {c[0] for c in CASES}
    scripts = {p.stem for p in (ROOT / "scripts").glob("*.py") if not p.stem.startswith("_")}
    assert scripts <= covered, sorted(scripts - covered)


def test_debug_shows_the_traceback(places):
    run, _ = run_script(MM, ["--duration", "-1", "--out", f"{places['d']}/x.npz", "--debug"])
    assert run.returncode != 0 and "Traceback" in run.stderr and "CliError" in run.stderr


def test_script_constants_match_the_package():
    sys.path.insert(0, str(ROOT))
    from agents import BASELINES
    from amb_env.model.variants import FLOW_GRID_REL
    from amb_env.records.schema import EXTENSIONS
    from scripts.evaluate_episodes import BASELINE_NAMES
    from scripts.make_measurement import FLOW_REL_RANGE, RECORD_SUFFIXES

    assert BASELINE_NAMES == BASELINES
    assert RECORD_SUFFIXES == EXTENSIONS
    assert FLOW_REL_RANGE == (min(FLOW_GRID_REL), max(FLOW_GRID_REL))
    from agents.transfer import DEFAULT_EFFECTS, DEFAULT_STRATEGIES, PLANNED, STRATEGIES
    from scripts import benchmark_transfer as bt

    assert set(bt.STRATEGY_CHOICES) == set(STRATEGIES) | set(PLANNED)
    assert bt.DEFAULT_STRATEGIES == DEFAULT_STRATEGIES and bt.DEFAULT_EFFECTS == DEFAULT_EFFECTS
    from agents.transfer.worlds import CALIBRATION_OFFSET

    assert bt.MAX_TRAIN_EPISODES == CALIBRATION_OFFSET  # --train-episodes refused before any work


# ---------------------------------------------------------------- data loss (issue 15, item 2)
@pytest.fixture(scope="module")
def good_record(tmp_path_factory):
    """An existing good record ``run.NPZ`` (upper-case extension), made by the script."""
    d = tmp_path_factory.mktemp("good")
    run, _ = run_script(MM, ["--duration", "0.1", "--seed", "3", "--out", str(d / "run.NPZ")])
    assert run.returncode == 0, run.stderr
    return d / "run.NPZ"


def test_upper_case_extension_is_written_under_its_name(good_record):
    from amb_env.records import read_record

    assert good_record.stat().st_size > 1000
    assert read_record(good_record).n_samples == 1000
    assert hidden_leftovers(good_record.parent) == []
    assert sorted(p.name for p in good_record.parent.iterdir()) == ["run.NPZ", "run.truth.json"]


def test_upper_case_extension_over_an_existing_good_record(tmp_path, good_record):
    from amb_env.records import read_record

    target = tmp_path / "run.NPZ"
    target.write_bytes(good_record.read_bytes())
    run, _ = run_script(MM, ["--duration", "0.2", "--seed", "4", "--out", str(target)])
    assert run.returncode == 0, run.stderr
    assert read_record(target).n_samples == 2000  # the new record, under the same name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.NPZ", "run.truth.json"]


def test_no_extension_leaves_an_existing_file_alone(tmp_path):
    (tmp_path / "run").write_bytes(b"precious")
    run, _ = run_script(MM, ["--duration", "0.1", "--out", str(tmp_path / "run")])
    assert run.returncode == 2 and "extension" in run.stderr
    assert (tmp_path / "run").read_bytes() == b"precious"


def test_read_only_directory_keeps_the_good_record(tmp_path, good_record):
    folder = tmp_path / "ro"
    folder.mkdir()
    target = folder / "run.NPZ"
    target.write_bytes(good_record.read_bytes())
    with read_only_dir(folder):
        run, wall = run_script(MM, ["--duration", "0.1", "--out", str(target)])
    assert run.returncode == 2 and "cannot create files in" in run.stderr and wall < LIMIT_S
    assert target.read_bytes() == good_record.read_bytes()


def test_full_disk_keeps_the_good_record(tmp_path, good_record):
    target = tmp_path / "run.NPZ"
    target.write_bytes(good_record.read_bytes())
    run, _ = run_script(MM, ["--duration", "1.0", "--out", str(target)],
                        preexec_fn=limit_file_size(len(good_record.read_bytes()) + 4096))
    assert run.returncode == 1 and "File too large" in run.stderr and "Traceback" not in run.stderr
    assert target.read_bytes() == good_record.read_bytes()
    assert hidden_leftovers(tmp_path) == []


# ---------------------------------------------------------------- resume caches (item 3)
def _spec(i: int, seed: int):
    from agents.episodes import EpisodeSpec

    return EpisodeSpec(i, seed, {}, {"rig": "A"})


def test_episode_cache_reuses_only_intact_matching_records(tmp_path, capsys):
    from agents.episodes import save_record
    from agents.sweep import _load_cached, _open_cache

    specs = [_spec(0, 10), _spec(1, 11), _spec(2, 12)]
    assert _open_cache(tmp_path, specs) is False  # new folder: manifest written
    for s in specs:
        save_record(tmp_path / f"{s.index:05d}.npz", {"index": np.int64(s.index), "seed": np.int64(s.seed),
                                                       "state": np.zeros(3)})
    (tmp_path / "00001.npz").write_bytes((tmp_path / "00001.npz").read_bytes()[:40])  # cut by a crash
    assert _open_cache(tmp_path, specs) is True
    assert _load_cached(tmp_path / "00000.npz", specs[0]) is not None
    assert _load_cached(tmp_path / "00001.npz", specs[1]) is None
    assert _load_cached(tmp_path / "00002.npz", _spec(2, 99)) is None  # another episode's record
    err = capsys.readouterr().err
    assert "00001.npz cannot be read" in err and "recomputing" in err
    assert _open_cache(tmp_path, [_spec(0, 10)]) is False  # other inputs: stale records removed
    assert not list(tmp_path.glob("*.npz"))


def test_study_resume_refuses_other_duration_and_recomputes_damaged_rows(tmp_path, capsys):
    sys.path.insert(0, str(ROOT))
    from scripts._cli import CliError
    from scripts.discrepancy_study import header, json_safe, load_rows

    opts = {"tolerance_scale": 1.0, "signal": "zippered"}
    a = type("A", (), {"duration": 10.0, **opts})()
    row = {"kind": "single", "index": 0, "seed": 5, "effects": ["gyroscopic"], "named": [],
           "unexplained": True, "gap_reduction": 0.1, "seconds": 1.0}
    path = tmp_path / "s.jsonl"
    path.write_text(json.dumps(header(a)) + "\n" + json.dumps(row) + "\n" + '{"kind": "sin')
    assert load_rows(path, header(a)) == [row]
    assert "1 unreadable row(s)" in capsys.readouterr().err
    with pytest.raises(CliError, match="--duration"):
        load_rows(path, header(type("A", (), {"duration": 20.0, **opts})()))
    with pytest.raises(CliError, match="--tolerance-scale"):
        load_rows(path, header(type("A", (), {"duration": 10.0, **opts, "tolerance_scale": 0.0})()))
    from amb_env.discrepancy.study import summarise

    s = json_safe(summarise([]))
    json.dumps(s, allow_nan=False)
    assert s["single_top1"] is None and s["null_reasons"]["single_top1"] == "no single cases"


def test_train_resume_skips_damaged_checkpoints(tmp_path, capsys):
    sys.path.insert(0, str(ROOT))
    from scripts.train_agent import MANIFEST, check_resume, options, parse_args

    a = parse_args(["--algo", "ppo", "--out", str(tmp_path), "--resume"])
    ckpt = tmp_path / "checkpoints"
    ckpt.mkdir()
    (ckpt / "model_4096_steps.zip").write_bytes(b"PK\x03\x04 cut short")
    import zipfile

    with zipfile.ZipFile(ckpt / "model_2048_steps.zip", "w") as z:
        z.writestr("data", "{}")
    (tmp_path / MANIFEST).write_text(json.dumps(options(a)))
    assert check_resume(a) == [ckpt / "model_2048_steps.zip"]  # newest intact one first
    assert "model_4096_steps.zip is damaged; skipped" in capsys.readouterr().err
