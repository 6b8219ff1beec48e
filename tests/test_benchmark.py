"""Benchmark sweeps: identical results on every executor, resume after a kill, the JSON interface."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from agents import AlwaysReference, MinimumResidual
from agents.benchmark import env_kwargs_for, run_benchmark
from agents.episodes import episode_specs, get_env, stack_records
from agents.evaluation import metrics, predict_episodes
from agents.report import public
from agents.sweep import run_episodes

ROOT = Path(__file__).resolve().parents[1]
OVR = {"speed_range_rpm": [2500.0, 2500.0], "onset_range_s": [0.1, 0.15], "p_incipient": 0.0}
SMALL = env_kwargs_for("A", 24, OVR)
ARGS = dict(rig="A", episodes=6, seed=3, train_episodes=16, episode_blocks=24, env_overrides=OVR)


def _same(a: list[dict], b: list[dict]) -> bool:
    return all(ra.keys() == rb.keys() and all(np.array_equal(ra[k], rb[k], equal_nan=True) for k in ra)
               for ra, rb in zip(a, b, strict=True))


def test_dask_local_cluster_matches_local_executor():
    specs = episode_specs(4, 3, SMALL)
    inline = run_episodes(specs, workers=0, progress=False)
    pool = run_episodes(specs, workers=2, progress=False)
    dask = run_episodes(specs, executor="dask", workers=2, progress=False)
    assert _same(inline, pool) and _same(inline, dask)
    batch_i, batch_d = stack_records(inline), stack_records(dask)
    space = get_env(SMALL).observation_space
    for agent in (AlwaysReference("ar", space), MinimumResidual("mr", space)):
        assert metrics(predict_episodes(agent, batch_i), batch_i) == metrics(predict_episodes(agent, batch_d), batch_d)


def _cmd(out: Path) -> list[str]:
    return [sys.executable, str(ROOT / "scripts/benchmark_detectors.py"), "--rig", "A", "--episodes", "6",
            "--seed", "3", "--train-episodes", "16", "--episode-blocks", "24", "--env-kwargs", json.dumps(OVR),
            "--workers", "1", "--out", str(out), "--json", "--no-progress"]


def test_killed_sweep_resumes_to_identical_results(tmp_path, group_gone):
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cmd(out), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # its own process group: find its workers after the kill
    t0 = time.time()
    while time.time() - t0 < 240 and proc.poll() is None:
        if len(list(out.glob("episodes/*/*.npz"))) >= 16 + 2:  # all training + 2 evaluation episodes
            break
        time.sleep(0.2)
    assert proc.poll() is None, "sweep finished before it could be interrupted"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert group_gone(proc.pid), "a pool worker outlived the killed sweep"
    files = sorted(out.glob("episodes/*/*.npz"), key=lambda p: p.stat().st_mtime)
    assert len(files) >= 18
    if len(files) == 22:  # a fast machine finished before the kill: drop the last two,
        for p in files[-2:]:  # as if they had been in flight
            p.unlink()
    rerun = subprocess.run(_cmd(out), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    resumed = json.loads(rerun.stdout)
    clean = public(run_benchmark(**ARGS, out_dir=tmp_path / "clean", workers=0, progress=False))
    assert resumed["detectors"] == json.loads(json.dumps(clean["detectors"]))
    for key in ("accuracy", "macro_f1", "detection_delay_median_blocks", "detection_delay_p95_blocks",
                "false_alarm_rate", "missed_detection_rate", "confusion", "by_severity"):
        assert key in resumed["detectors"]["ci_multi_model"]
    for f in ("results.json", "results.csv", "breakdown.csv", "confusion.png", "accuracy_vs_severity.png",
              "delay_hist.png"):
        assert (out / f).stat().st_size > 0


def test_fleet_world_evaluates_on_units_with_detectors_trained_on_the_nominal_model(tmp_path):
    import amb_env
    from agents.benchmark import FLEET_WORLD

    assert FLEET_WORLD == amb_env.FLEET_KWARGS  # the benchmark's fleet world is AMBPump-v1's
    ovr = {**OVR, "fleet_size": 2, "severity_range": [1.0, 1.0]}
    res = run_benchmark(**dict(ARGS, env_overrides=ovr, episodes=3), out_dir=tmp_path,
                        workers=0, progress=False, world="fleet")
    assert res["world"] == "fleet" and res["eval_env_kwargs"]["unit"] == "random"
    assert "unit" not in res["env_kwargs"]  # training (and the bank) stay on the nominal model
    assert set(res["detectors"]) >= {"ci_transfer_factor", "supervised"}
