"""The workflow's twin output: ``twin.json`` (:mod:`amb_env.model.twin`) and ``twin.npz``.

``twin.npz`` (plain arrays, ``allow_pickle=False`` loads it) holds the observation the
calibration used and the model responses on its bins: ``f_hz`` [Hz], ``value``,
``sigma`` (K, C), ``u`` (K, 4), ``h_nominal``, ``h_calibrated``, ``h_twin`` (K, 8, 4)
[m/A, A/A].
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from amb_env._io import atomic_write_bytes
from amb_env.discrepancy.calibrate import OP_FLOW, OP_TEMPERATURE
from amb_env.model.twin import save_twin


def _sha256(path: str | Path | None) -> str | None:
    if path is None or not Path(path).is_file():
        return None
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def twin_values(calibrated: list[dict]) -> dict[str, float]:
    """``{tolerance row: calibrated value}`` (the operating inputs left out)."""
    return {r["parameter"]: float(r["estimate"]) for r in calibrated if r["parameter"] not in (OP_FLOW, OP_TEMPERATURE)}


def write_twin(out: Path, result: dict, rig_name: str, nominal_without: Sequence[str],
               source: str | Path | None) -> Path:
    """Write ``twin.json`` and ``twin.npz`` into ``out`` (atomically each); returns the JSON path."""
    a = result["_arrays"]
    obs = a["obs"]
    buf = io.BytesIO()
    np.savez(buf, f_hz=obs.f_hz, value=obs.value, sigma=obs.sigma, u=obs.u, h_nominal=a["h0"],
             h_calibrated=a["hc"], h_twin=a["h1"])
    atomic_write_bytes(out / "twin.npz", buf.getvalue())
    src = {"record": None if source is None else str(source), "sha256": _sha256(source),
           "gap_before": result["gap_before"], "gap_after_calibration": result["gap_after_calibration"],
           "gap_after": result["gap_after"], "unexplained": result["unexplained"],
           "observation": result["observation"]}
    return save_twin(out / "twin.json", rig_name, list(nominal_without), twin_values(result["calibrated"]),
                     result["calibrated"], result["named_effects"], result["operating_point"], src, "twin.npz")
