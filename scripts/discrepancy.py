"""Model-measurement discrepancy workflow (issue 6): locate, name, add, show.

Usage: python scripts/discrepancy.py --measured FILE --rig A [--nominal-without N1,N2]
       [--flow-m3h Q] [--temperature-c T] --out DIR [--resample] [--max-bytes N] --json

The unit's tolerance parameters are calibrated first (MAP, :mod:`amb_env.discrepancy.calibrate`),
then catalog effects are named only where the data need them beyond the calibration
(:mod:`amb_env.discrepancy.naming`). ``--flow-m3h`` / ``--temperature-c`` are known operating
inputs (default: the record's metadata, else calibrated over their range). Calibration
records are best made with the identification signal (``make_measurement.py --test-signal
zippered``); a monitoring multisine record determines fewer parameters (``docs/discrepancy.md``).

The record is checked against the rig before any work (sample rate, test signal on the
20 Hz grid, amplitudes within the air gap and the bias current,
:func:`amb_env.records.check_plausible`); ``--resample`` resamples a record taken at
another rate to the rig's 10 kHz instead of refusing it. ``--max-bytes`` caps the size
the record file may declare (default 2 GiB).

``--out`` receives the output set (``twin.json`` + ``twin.npz``, the calibrated twin that
``gym.make(..., model=FILE)`` and ``unit=FILE`` load; ``augmented_model.json``, ``report.json``,
``report.md``, ``frf.png``, ``zmap.png``, ``gap.png``, ``calibration.png``) as a whole: it is built in a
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

from scripts._cli import (  # noqa: E402
    CliError,
    as_option,
    finite_float,
    int_range,
    main_guard,
    parser,
    readable_file,
    writable_dir,
)

if TYPE_CHECKING:
    from amb_env.records import MeasurementRecord

RECORD_SUFFIXES = (".npz", ".mat", ".csv")
MAX_BYTES = 2 * 1024**3  # amb_env.records.MAX_BYTES (not imported: the parser stays light)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--measured", required=True, type=readable_file, help="record (.npz, .mat, .csv)")
    ap.add_argument("--rig", required=True, choices=("A", "B"))
    ap.add_argument("--nominal-without", default="", help="effects off in the nominal model")
    ap.add_argument("--out", required=True, type=writable_dir, help="output directory")
    ap.add_argument("--flow-m3h", type=finite_float(0.0, lo_open=True, unit="m^3/h"), default=None,
                    help="known flow [m^3/h] (default: the record's metadata, else calibrated)")
    ap.add_argument("--temperature-c", type=finite_float(0.0, 100.0, unit="degC"), default=None,
                    help="known water temperature [degC] (default: the record's metadata, else calibrated)")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object")
    ap.add_argument("--resample", action="store_true",
                    help="resample a record at another sample rate to the rig's (scipy resample_poly)")
    ap.add_argument("--max-bytes", type=int_range(1), default=MAX_BYTES,
                    help=f"cap on the size the record declares [bytes] (default {MAX_BYTES})")
    return ap.parse_args(argv)


def validate(a) -> tuple[list[str], MeasurementRecord]:
    """Check every option; returns the effect names and the record (read, not yet analysed)."""
    if a.measured.suffix.lower() not in RECORD_SUFFIXES:
        raise CliError("--measured", a.measured, f"extension {a.measured.suffix or '(none)'!r} is not a "
                       "record format", f"give a {', '.join(RECORD_SUFFIXES)} file")
    from amb_env.discrepancy.report import check_output_dir
    from amb_env.model.effects import get_effect
    from amb_env.model.rigs import rig
    from amb_env.records import RecordError, check_plausible, read_record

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
        rec = read_record(a.measured, max_bytes=a.max_bytes)
        check_plausible(rec, rig(a.rig), source=a.measured, resample=a.resample)  # run_workflow repeats it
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
        res = public(run_workflow(rec, a.rig, names, a.out, resample=a.resample, source=a.measured,
                                  flow_m3h=a.flow_m3h, temperature_c=a.temperature_c))
    except ExcitationError as exc:
        raise CliError("--measured", a.measured, str(exc)) from None
    keys = ("disagreement", "named_effects", "unexplained", "gap_before", "gap_after",
            "gap_reduction", "augmented_model", "frequencies_hz", "resampled_from_hz",
            "calibrated", "gap_after_calibration", "twin_model", "identified_combinations", "operating_point",
            "observation")
    if a.json:
        print(json.dumps({k: res[k] for k in keys}, allow_nan=False))
    else:
        f = res["frequencies_hz"]
        n_id = sum(r["identifiable"] for r in res["calibrated"])
        print(f"gap {res['gap_before']:.3g} -> {res['gap_after_calibration']:.3g} (calibrated, {n_id} of "
              f"{len(res['calibrated'])} parameters identified) -> {res['gap_after']:.3g}; named "
              f"{[e['name'] for e in res['named_effects']]}; unexplained {res['unexplained']}; "
              f"evaluated at {len(f)} frequencies {f[0]:g}..{f[-1]:g} Hz")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
