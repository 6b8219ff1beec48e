"""Reproducible calibration of each rig's shaft geometry to the paper's bending modes.

The paper gives the first three free-free bending frequencies at 0 rpm (rig A: 285 /
640 / 1015 Hz, rig B: 301 / 759 / 1223 Hz) but not the drawings. Each rig is described
here by a *layout*: node positions of the functional parts (bearings, sensors,
impeller, nut, seal, axial disk) on a 24-node shaft, their rigid-disk data, and
diameter *zones*. Three geometric parameters per rig are then fitted by least squares
on the log frequencies:

* the diameter of the shaft between or beside the bearings (``d_main``),
* the diameter of the impeller-side stub (``d_stub``),
* an overall length scale (``scale``).

``python scripts/calibrate_rotor.py`` runs the fit and writes
``amb_env/model/data/rig_{a,b}_geometry.json``, the element and disk tables that the rig
model loads. Nothing in the model uses a magic diameter: every number comes from that
file, and the file comes from this function.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from amb_env.model.rotor import Disk, ShaftElement, free_free_bending_hz

DATA_DIR = Path(__file__).parent / "data"

TARGET_HZ = {"A": (285.0, 640.0, 1015.0), "B": (301.0, 759.0, 1223.0)}


@dataclass(frozen=True)
class Layout:
    """Topology of a rig's shaft before calibration (lengths in units of ``scale``)."""

    rel_lengths: tuple[float, ...]  # 23 element lengths [m] at scale 1
    zone: tuple[str, ...]  # per element: "main", "stub" or "journal"
    d_journal: float  # bearing-journal / lamination sleeve diameter [m] (fixed)
    disks: tuple[Disk, ...]
    nodes: dict  # named nodes: bearing1, bearing2, sensor1, sensor2, impeller, nut, seal


def _disk(node: int, mass: float, r_out: float, r_in: float, width: float, name: str) -> Disk:
    """Rigid disk from mass and radii: thick-ring inertia formulas."""
    Ip = 0.5 * mass * (r_out**2 + r_in**2)
    Id = 0.25 * mass * (r_out**2 + r_in**2) + mass * width**2 / 12
    return Disk(node=node, mass=mass, Ip=Ip, Id=Id, name=name)


def layout(rig: str) -> Layout:
    """The uncalibrated layout of rig ``"A"`` or ``"B"`` (23 elements, 24 nodes)."""
    if rig == "A":
        # Impeller between the bearings; axial disk at the non-drive end (node 0).
        rel = (0.02, 0.02, 0.025, 0.025, 0.02, 0.02, 0.025, 0.025, 0.025, 0.025, 0.02, 0.02,
               0.02, 0.02, 0.025, 0.025, 0.025, 0.025, 0.02, 0.02, 0.025, 0.025, 0.02)
        zone = ("journal",) * 3 + ("main",) * 3 + ("stub",) * 5 + ("journal",) * 2 + \
               ("stub",) * 5 + ("main",) * 3 + ("journal",) * 2
        nodes = dict(axial=1, sensor1=3, bearing1=5, seal=11, impeller=12, nut=13,
                     bearing2=18, sensor2=20)
        disks = (
            _disk(1, 1.2, 0.060, 0.015, 0.012, "axial bearing disk"),
            _disk(3, 0.10, 0.025, 0.012, 0.010, "sensor target 1"),
            _disk(5, 1.0, 0.035, 0.015, 0.040, "bearing lamination 1"),
            _disk(12, 2.5, 0.080, 0.015, 0.030, "impeller"),
            _disk(13, 0.08, 0.020, 0.010, 0.010, "shaft nut"),
            _disk(18, 1.0, 0.035, 0.015, 0.040, "bearing lamination 2"),
            _disk(20, 0.10, 0.025, 0.012, 0.010, "sensor target 2"),
        )
        return Layout(rel, zone, 0.045, disks, nodes)
    if rig == "B":
        # Overhung impeller at node 0, nut at node 0/1, both radial bearings inboard.
        rel = (0.015, 0.02, 0.025, 0.03, 0.03, 0.025, 0.025, 0.03, 0.03, 0.03, 0.03, 0.03,
               0.03, 0.03, 0.03, 0.03, 0.03, 0.025, 0.025, 0.025, 0.025, 0.02, 0.02)
        zone = ("stub",) * 4 + ("journal",) * 3 + ("main",) * 10 + ("journal",) * 3 + \
               ("main",) * 3
        nodes = dict(impeller=1, nut=0, seal=2, sensor1=4, bearing1=6, axial=12,
                     bearing2=18, sensor2=20)
        disks = (
            _disk(0, 0.25, 0.035, 0.015, 0.015, "shaft nut"),
            _disk(1, 8.0, 0.130, 0.025, 0.050, "impeller"),
            _disk(4, 0.3, 0.040, 0.020, 0.010, "sensor target 1"),
            _disk(6, 3.0, 0.055, 0.025, 0.060, "bearing lamination 1"),
            _disk(12, 4.0, 0.100, 0.025, 0.020, "axial bearing disk"),
            _disk(18, 3.0, 0.055, 0.025, 0.060, "bearing lamination 2"),
            _disk(20, 0.3, 0.040, 0.020, 0.010, "sensor target 2"),
        )
        return Layout(rel, zone, 0.065, disks, nodes)
    raise ValueError(f"rig = {rig!r}: unknown rig; allowed values are 'A' and 'B'")


def elements_from(lay: Layout, d_main: float, d_stub: float, scale: float) -> tuple[ShaftElement, ...]:
    """Shaft elements for given calibration parameters [m, m, -]."""
    diam = {"main": d_main, "stub": d_stub, "journal": lay.d_journal}
    return tuple(ShaftElement(length=le * scale, d_outer=diam[z]) for le, z in zip(lay.rel_lengths, lay.zone,
                                                                                   strict=True))


def calibrate(rig: str) -> dict:
    """Fit ``(d_main, d_stub, scale)`` so the free-free bending modes match the paper.

    Returns
    -------
    dict
        ``params``, ``free_free_bending_hz`` (achieved), ``target_hz``, ``rel_error`` and
        the element/disk tables (``elements``, ``disks``, ``nodes``) in SI units.
    """
    lay = layout(rig)
    target = np.array(TARGET_HZ[rig])

    def resid(p: np.ndarray) -> np.ndarray:
        els = elements_from(lay, *p)
        return np.log(free_free_bending_hz(els, lay.disks) / target)

    from scipy.optimize import least_squares  # only for a re-calibration; keeps `rig()` light

    p0 = np.array([lay.d_journal * 0.8, lay.d_journal * 0.7, 1.0])
    sol = least_squares(resid, p0, bounds=([0.01, 0.01, 0.4], [0.2, 0.2, 2.5]), x_scale=[0.01, 0.01, 0.1])
    els = elements_from(lay, *sol.x)
    f = free_free_bending_hz(els, lay.disks)
    return {
        "rig": rig,
        "params": dict(zip(("d_main", "d_stub", "scale"), map(float, sol.x), strict=True)),
        "free_free_bending_hz": f.tolist(),
        "target_hz": target.tolist(),
        "rel_error": (f / target - 1).tolist(),
        "elements": [asdict(e) for e in els],
        "disks": [asdict(d) for d in lay.disks],
        "nodes": lay.nodes,
    }


def geometry_path(rig: str) -> Path:
    return DATA_DIR / f"rig_{rig.lower()}_geometry.json"


def write_geometry(rig: str) -> dict:
    """Run :func:`calibrate` and write the geometry file atomically."""
    from amb_env._io import atomic_write_text

    result = calibrate(rig)
    atomic_write_text(geometry_path(rig), json.dumps(result, indent=1))
    return result


def load_geometry(rig: str) -> tuple[tuple[ShaftElement, ...], tuple[Disk, ...], dict]:
    """Element table, disk table and named nodes of a calibrated rig."""
    path = geometry_path(rig)
    if not path.exists():
        raise FileNotFoundError(f"{path} missing: run `python scripts/calibrate_rotor.py` to create it")
    data = json.loads(path.read_text())
    els = tuple(ShaftElement(**e) for e in data["elements"])
    disks = tuple(Disk(**d) for d in data["disks"])
    return els, disks, data["nodes"]
