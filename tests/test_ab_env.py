"""scripts/ab_env.py: the same-run A/B of the vector env's step time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "ab_env.py"


def test_ab_env_against_this_checkout_reports_both_sides():
    out = subprocess.run([sys.executable, str(SCRIPT), "--baseline", str(ROOT), "--num-envs", "2",
                          "--num-workers", "1", "--rounds", "2", "--steps", "2", "--json"],
                         capture_output=True, text=True, check=True, timeout=600)
    res = json.loads(out.stdout)
    for side in ("candidate", "baseline"):
        assert res[f"{side}_step_ms_p25"] > 0 and res[f"{side}_step_ms_median"] > 0
    assert res["ratio_p25"] == pytest.approx(res["candidate_step_ms_p25"] / res["baseline_step_ms_p25"])
    assert res["num_envs"] == 2 and res["rounds"] == 2


def test_ab_env_names_a_baseline_without_the_package(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPT), "--baseline", str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "--baseline" in out.stderr and "git worktree add" in out.stderr
