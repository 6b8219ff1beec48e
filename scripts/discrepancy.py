"""Model-measurement discrepancy workflow (issue 6): locate, name, add, show.

Usage: python scripts/discrepancy.py --measured FILE --rig A [--nominal-without N1,N2]
       --out DIR --json

``--out`` receives the output set (``augmented_model.json``, ``report.json``,
``report.md``, ``frf.png``, ``zmap.png``, ``gap.png``) as a whole: it is built in a
temporary sibling directory and swapped in at the end, so a failure leaves a previous set
intact. ``--out`` must be new, empty or hold only a previous set.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts._cli import CliError, as_option, main_guard, parser, readable_file, writable_dir  # noqa: E402

if TYPE_CHECKING:
    from amb_env.records import MeasurementRecord

RECORD_SUFFIXES = (".npz", ".mat", ".csv")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--measured", required=True, type=readable_file, help="record (.npz, .mat, .csv)")
    ap.add_argument("--rig", required=True, choices=("A", "B"))
    ap.add_argument("--nominal-without", default="", help="effects off in the nominal model")
    ap.add_argument("--out", required=True, type=writable_dir, help="output directory")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object")
    return ap.parse_args(argv)


def validate(a) -> tuple[list[str], MeasurementRecord]:
    """Check every option; returns the effect names and the record (read, not yet analysed)."""
    if a.measured.suffix.lower() not in RECORD_SUFFIXES:
        raise CliError("--measured", a.measured, f"extension {a.measured.suffix or '(none)'!r} is not a "
                       "record format", f"give a {', '.join(RECORD_SUFFIXES)} file")
    from amb_env.discrepancy.report import check_output_dir
    from amb_env.model.effects import get_effect
    from amb_env.records import RecordError, read_record

    names = [n.strip() for n in a.nominal_without.split(",") if n.strip()]
    for n in names:
        try:
            get_effect(n)
        except ValueError as exc:
            raise CliError("--nominal-without", n, str(exc)) from None
    try:
        check_output_dir(a.out)
    except ValueError as exc:
        raise CliError("--out", a.out, str(exc).split(": ", 1)[-1]) from None
    # the new set is built in a sibling of --out, then renamed: its parent must take files
    as_option("--out", writable_dir, str(a.out.resolve().parent))
    try:
        rec = read_record(a.measured)
    except RecordError as exc:
        raise CliError("--measured", a.measured, str(exc)) from None
    return names, rec


@main_guard
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    names, rec = validate(a)
    from amb_env.discrepancy.frf import ExcitationError
    from amb_env.discrepancy.report import public
    from amb_env.discrepancy.workflow import run_workflow

    try:
        res = public(run_workflow(rec, a.rig, names, a.out))
    except ExcitationError as exc:
        raise CliError("--measured", a.measured, str(exc)) from None
    keys = ("disagreement", "named_effects", "unexplained", "gap_before", "gap_after",
            "gap_reduction", "augmented_model")
    if a.json:
        print(json.dumps({k: res[k] for k in keys}, allow_nan=False))
    else:
        print(f"gap {res['gap_before']:.3g} -> {res['gap_after']:.3g}; named "
              f"{[e['name'] for e in res['named_effects']]}; unexplained {res['unexplained']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
