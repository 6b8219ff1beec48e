"""Fit each rig's shaft geometry to the paper's free-free bending modes and write it.

Usage: ``python scripts/calibrate_rotor.py [--rig A|B|all]``. Writes
``amb_env/model/data/rig_{a,b}_geometry.json`` (element and disk tables, SI units) and prints
the achieved frequencies against the paper's.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import main_guard, parser  # noqa: E402


@main_guard
def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--rig", choices=["A", "B", "all"], default="all")
    args = ap.parse_args(argv)
    from amb_env.model.calibration import geometry_path, write_geometry

    for rig in ("A", "B") if args.rig == "all" else (args.rig,):
        res = write_geometry(rig)
        got = ", ".join(f"{f:.1f}" for f in res["free_free_bending_hz"])
        err = max(abs(e) for e in res["rel_error"])
        print(f"rig {rig}: {got} Hz (paper {res['target_hz']}), max rel. error {err:.2e}, "
              f"params {res['params']} -> {geometry_path(rig)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
