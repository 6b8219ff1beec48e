"""Plant variants of the rig simulator: which models exist, and building them once.

**Cached on a grid, not interpolated.** Every variant is an exact reduced closed loop
from :func:`amb_env.model.build.build_model` (memory and disk cached, ~0.3 s cold). Between
two variants the simulator *switches* (:meth:`amb_env.sim.simulator.BlockSimulator.set_model`
maps the state through the common physical coordinates, so displacements stay
continuous) instead of interpolating matrices: an interpolated modal model is not a
closed loop of any physical parameter set, its eigenvectors would have to be
re-matched between grid points, and its stability is not guaranteed.

Grids (all documented constants):

* severity: :data:`SEVERITY_GRID` = 0.1, 0.2, ..., 1.0. A fault of final severity ``S``
  uses the exact model at ``S`` once fully developed; an incipient (ramped) fault moves
  through the grid levels below ``S`` as a staircase, switching to each level when the
  ramp passes the midpoint to the previous level (nearest-level rounding; the error
  in severity is at most 0.05, which is below what the detectors resolve and far below
  the spread of severities they are trained on).
* speed: :data:`SPEED_GRID_RPM` = 1500, 1750, ..., 3000 rpm; a requested speed is
  snapped to the nearest grid point (seal coefficients and gyroscopics follow the
  snapped speed, and so do the disturbances).
* flow: :data:`FLOW_GRID_REL` = 0.5, 0.6, ..., 1.3 times the rig's nominal flow, snapped.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np

from amb_env.channels import FAULT_STATES
from amb_env.model.modal import DiscreteModalModel
from amb_env.model.rigs import OperatingPoint, RigParams

__all__ = ["FLOW_GRID_REL", "SEVERITY_GRID", "SPEED_GRID_RPM", "VariantKey", "build_variants",
           "grid_keys", "plant_levels", "snap_operating_point"]

SEVERITY_GRID: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(1, 11))
SPEED_GRID_RPM: tuple[float, ...] = tuple(float(s) for s in range(1500, 3001, 250))
FLOW_GRID_REL: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(5, 14))
_PROGRESS_MIN = 8  # show a progress bar when building at least this many models

#: ``(state, severity)``; severity 0.0 for ``reference``.
VariantKey = tuple[str, float]
REFERENCE: VariantKey = ("reference", 0.0)


def _snap(value: float, grid: Sequence[float], name: str, unit: str) -> float:
    grid_a = np.asarray(grid)
    step = float(grid_a[1] - grid_a[0])
    if not (np.isfinite(value) and grid_a[0] - step / 2 <= value <= grid_a[-1] + step / 2):
        raise ValueError(f"{name} = {value!r} {unit}: must be within [{grid_a[0]}, {grid_a[-1]}] "
                         f"{unit} (grid step {step:g})")
    return float(grid_a[int(np.argmin(np.abs(grid_a - value)))])


def snap_operating_point(params: RigParams, speed_rpm: float | None,
                         flow_m3h: float | None) -> OperatingPoint:
    """Operating point on the variant grid (``None`` = nominal value).

    Raises
    ------
    ValueError
        Speed outside 1500..3000 rpm or flow outside 0.5..1.3 x nominal (half a grid
        step of tolerance).
    """
    speed = params.nominal.speed_rpm if speed_rpm is None else float(speed_rpm)
    q_n = params.nominal.flow_m3h
    flow_rel = 1.0 if flow_m3h is None else float(flow_m3h) / q_n
    speed = _snap(speed, SPEED_GRID_RPM, "speed_rpm", "rpm")
    flow = _snap(flow_rel, FLOW_GRID_REL, "flow_m3h / nominal flow", "[-]") * q_n
    return OperatingPoint(speed, flow)


def plant_levels(severity: float) -> tuple[float, ...]:
    """Severity levels a ramp to ``severity`` passes: grid values below it, then itself."""
    below = tuple(g for g in SEVERITY_GRID if g < severity - 1e-9)
    return (*below, float(severity))


def grid_keys(states: Sequence[str] = FAULT_STATES) -> list[VariantKey]:
    """All grid variants of ``states``: reference once, every fault at every grid severity."""
    keys = [REFERENCE] if "reference" in states else []
    return keys + [(s, g) for s in states if s != "reference" for g in SEVERITY_GRID]


def build_variants(params: RigParams, op: OperatingPoint, keys: Sequence[VariantKey],
                   progress: bool | None = None) -> list[DiscreteModalModel]:
    """Models of ``keys`` at one operating point, each built once (memory + disk cache).

    Parameters
    ----------
    params : RigParams
        Base parameter set (all variants share its physical coordinates).
    op : OperatingPoint
        Operating point (use :func:`snap_operating_point`).
    keys : sequence of (str, float)
        ``(state, severity)`` pairs.
    progress : bool, optional
        Show a tqdm bar on stderr; default when at least 8 models are requested, and
        only if building takes longer than 0.5 s (cold cache).
    """
    show = len(keys) >= _PROGRESS_MIN if progress is None else progress
    # the builder (python-control, matplotlib) and tqdm load here, not on import: the grids
    # above are read by argument checks that must stay fast
    from tqdm import tqdm

    from amb_env.model.build import build_model

    bar = tqdm(keys, desc=f"models {params.name} @ {op.speed_rpm:.0f} rpm", unit="model",
               file=sys.stderr, disable=not show, delay=0.5, leave=False)
    out = []
    for state, sev in bar:
        out.append(build_model(params, state, sev if state != "reference" else 1.0,
                               speed_rpm=op.speed_rpm, flow_m3h=op.flow_m3h))
    return out
