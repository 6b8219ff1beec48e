"""scripts/reproduce_paper.py: JSON interface (slow: ~2-3 min)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(rig: str, timeout_s: float) -> dict:
    out = subprocess.run([sys.executable, str(ROOT / "scripts/reproduce_paper.py"), "--rig", rig,
                          "--json"], capture_output=True, text=True, check=True, timeout=timeout_s)
    return json.loads(out.stdout)


@pytest.mark.slow
def test_reproduce_paper_json():
    d = _run("A", 600)
    assert d["goertzel_first_estimate_samples"] == 500
    for k in ("lms_settling_samples", "lms_to_goertzel_std_ratio", "balancing_separation_gain",
              "multimodel_block_accuracy", "goertzel_block_accuracy", "sysid_pole_error",
              "multimodel_block_accuracy_s025", "goertzel_block_accuracy_s025",
              "multimodel_window_blocks", "multimodel_block_accuracy_logstd"):
        assert k in d
    assert d["lms_settling_samples"] < 20_000  # a real settling time, not the record length
    assert d["lms_settling_samples"] > d["goertzel_first_estimate_samples"]
    assert d["goertzel_block_accuracy"] >= 0.99
    assert d["multimodel_window_blocks"] == 4  # the environment's default average
    assert d["multimodel_block_accuracy"] >= 0.99
    assert d["balancing_separation_gain"] > 1 and d["sysid_pole_error"] <= 0.02


@pytest.mark.slow
def test_reproduce_paper_rig_b_block_accuracy():
    """Rig B with the tones on (issue 17): both classifiers >= 0.99 at s = 1, 4 blocks (~20 min)."""
    d = _run("B", 3600)
    assert d["test_amplitude_a"] == 0.5
    assert d["multimodel_block_accuracy"] >= 0.99
    assert d["goertzel_block_accuracy"] >= 0.99
