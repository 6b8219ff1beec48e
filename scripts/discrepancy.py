"""Model-measurement discrepancy workflow (issue 6): locate, name, add, show.

Usage: python scripts/discrepancy.py --measured FILE --rig A [--nominal-without N1,N2]
       --out DIR [--resample] [--max-bytes N] --json

The record is checked against the rig first (sample rate, test signal on the 20 Hz grid,
amplitudes within the air gap and the bias current); ``--resample`` resamples a record
taken at another rate to the rig's 10 kHz instead of refusing it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from amb_env.discrepancy.frf import ExcitationError  # noqa: E402
from amb_env.discrepancy.report import public  # noqa: E402
from amb_env.discrepancy.workflow import run_workflow  # noqa: E402
from amb_env.model.effects import get_effect  # noqa: E402
from amb_env.records import RecordError, read_record  # noqa: E402
from amb_env.records.schema import MAX_BYTES  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--measured", required=True, help="record (.npz, .mat, .csv)")
    ap.add_argument("--rig", required=True, choices=("A", "B"))
    ap.add_argument("--nominal-without", default="", help="effects off in the nominal model")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object")
    ap.add_argument("--resample", action="store_true",
                    help="resample a record at another sample rate to the rig's (scipy resample_poly)")
    ap.add_argument("--max-bytes", type=int, default=MAX_BYTES,
                    help=f"cap on the record's declared size [bytes] (default {MAX_BYTES})")
    a = ap.parse_args(argv)
    names = [n.strip() for n in a.nominal_without.split(",") if n.strip()]
    try:
        for n in names:
            get_effect(n)
        rec = read_record(a.measured, max_bytes=a.max_bytes)
        res = public(run_workflow(rec, a.rig, names, a.out, resample=a.resample, source=a.measured))
    except (ValueError, RecordError, ExcitationError) as e:
        print(f"discrepancy: error: {e}", file=sys.stderr)
        return 2
    keys = ("disagreement", "named_effects", "unexplained", "gap_before", "gap_after",
            "gap_reduction", "augmented_model", "frequencies_hz", "resampled_from_hz")
    if a.json:
        print(json.dumps({k: res[k] for k in keys}, allow_nan=False))
    else:
        f = res["frequencies_hz"]
        print(f"gap {res['gap_before']:.3g} -> {res['gap_after']:.3g}; named "
              f"{[e['name'] for e in res['named_effects']]}; unexplained {res['unexplained']}; "
              f"evaluated at {len(f)} frequencies {f[0]:g}..{f[-1]:g} Hz")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
