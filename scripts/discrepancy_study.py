"""Blind study of the discrepancy workflow (issue 6): hidden effects drawn by seed.

Usage::

    .venv/bin/python scripts/discrepancy_study.py --draws 42 --none 10 --pairs 10 \\
        --outside 10 --seed 0 --workers 2 --out results/discrepancy_study.jsonl --json

``--tolerance-scale`` (default 1) draws every truth unit from the tolerance table (0: the
ideal world of issue 6, truth = nominal + hidden effects; the workflow calibrates blind either way); ``--signal``
is the records' test signal (default ``zippered``, the identification multisine).

Each finished case is appended to ``--out`` (JSON lines) at once, so an interrupted
study resumes where it stopped (cases already in the file are skipped). The file's first
line is a header with the options that change a case's result (``--duration``, the file
format); a resume with other values is refused, naming the option, and a row that cannot
be read is recomputed with a warning. Prints the summary (top-1 accuracy, parameter
error, gap reduction, rates, confusion matrix) as valid JSON: a metric without cases is
``null``, with the reason under ``null_reasons``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts._cli import (  # noqa: E402
    CliError,
    check,
    finite_float,
    main_guard,
    nonneg_int,
    parser,
    positive_int,
    seed_int,
    writable_file,
)

#: Format of the resume file (bump when a row's meaning changes).
STUDY_FORMAT = 4
ROW_KEYS = ("kind", "index", "seed", "effects", "named", "unexplained", "gap_reduction", "seconds")


def _cases(a: argparse.Namespace) -> list[dict]:
    from amb_env.discrepancy.study import draw_case

    counts = {"single": a.draws, "none": a.none, "pair": a.pairs, "outside": a.outside}
    return [draw_case(k, i, a.seed, a.tolerance_scale) for k, n in counts.items() for i in range(n)]


def _key(case: dict) -> tuple:
    return case["kind"], case["index"], case["seed"]


def header(a: argparse.Namespace) -> dict:
    """The resume file's header: every option that changes the result of a case."""
    return {"study_header": {"format": STUDY_FORMAT, "duration": a.duration, "tolerance_scale": a.tolerance_scale,
                             "signal": a.signal}}


def load_rows(path: Path, head: dict) -> list[dict]:
    """Rows of a resume file made with the same options (refused otherwise)."""
    if not path.exists() or path.stat().st_size == 0:
        return []
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    try:
        got = json.loads(lines[0]).get("study_header")
    except (json.JSONDecodeError, AttributeError):
        got = None
    if not isinstance(got, dict):
        raise CliError("--out", path, "has no study header (an older or foreign file), so its rows "
                       "cannot be matched to these options", "give a new --out or move the file away")
    for k, v in head["study_header"].items():
        opt = {"duration": "--duration", "tolerance_scale": "--tolerance-scale", "signal": "--signal"}.get(
            k, "(file format)")
        check(got.get(k) == v, opt, v, f"the resume file {path} was made with {got.get(k)!r}",
              "give the same value or a new --out")
    rows, bad = [], 0
    for line in lines[1:]:
        try:
            row = json.loads(line)
            ok = isinstance(row, dict) and all(k in row for k in ROW_KEYS)
        except json.JSONDecodeError:  # a line cut by an interruption, or damaged
            ok = False
        if ok:
            rows.append(row)
        else:
            bad += 1
    if bad:
        print(f"warning: {path}: {bad} unreadable row(s); those cases are recomputed", file=sys.stderr)
    return rows


def json_safe(summary: dict) -> dict:
    """The summary with non-finite numbers as ``null`` and the reason in ``null_reasons``."""
    out, reasons = {}, {}
    kind_of = {"single": "single", "none": "none", "pair": "pair", "outside": "outside"}
    for k, v in summary.items():
        if isinstance(v, float) and not math.isfinite(v):
            kind = kind_of.get(k.split("_")[0])
            empty = kind is not None and summary["n"].get(kind, 0) == 0 or not sum(summary["n"].values())
            reasons[k] = (f"no {kind or ''} cases".replace("  ", " ") if empty
                          else "not finite (no case with a measurable value)")
            v = None
        out[k] = v
    out["null_reasons"] = reasons
    return out


def _init_worker() -> None:
    from amb_env.envs.process import exit_with_parent

    exit_with_parent()  # a killed study leaves no worker behind
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except ImportError:
        pass


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--draws", type=nonneg_int, default=42, help="single-effect draws")
    ap.add_argument("--none", type=nonneg_int, default=10, help="draws without a hidden effect")
    ap.add_argument("--pairs", type=nonneg_int, default=10, help="two-effect draws")
    ap.add_argument("--outside", type=nonneg_int, default=10, help="out-of-catalog draws")
    ap.add_argument("--seed", type=seed_int, default=0)
    ap.add_argument("--duration", type=finite_float(1.0, 600.0, unit="s"), default=20.0, help="record length [s]")
    ap.add_argument("--tolerance-scale", type=finite_float(0.0, 3.0), default=1.0,
                    help="truth units drawn from the tolerance table with spreads x this (0: the ideal world)")
    ap.add_argument("--signal", choices=("zippered", "multisine"), default="zippered",
                    help="test signal of the records: the identification multisine (default) or the monitoring one")
    ap.add_argument("--workers", type=positive_int, default=2)
    ap.add_argument("--out", type=writable_file, default="results/discrepancy_study.jsonl",
                    help="resume file (JSON lines)")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    a = ap.parse_args(argv)
    check(a.draws + a.none + a.pairs + a.outside >= 1, "--draws", a.draws,
          "no cases at all (--draws, --none, --pairs and --outside are all 0)", "give at least one case")
    return a


@main_guard
def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    a = parse_args(argv)
    head = header(a)
    stored = load_rows(a.out, head)
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    from amb_env.discrepancy.study import run_case, summarise

    wanted = _cases(a)
    keys = {_key(c) for c in wanted}
    done = [r for r in stored if _key(r) in keys]
    have = {_key(r) for r in done}
    # interleaved by index, so that an interrupted study has cases of every kind
    todo = sorted((c for c in wanted if _key(c) not in have), key=lambda c: (c["index"], c["kind"]))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fresh = not a.out.exists() or a.out.stat().st_size == 0
    failed = 0
    pool = ProcessPoolExecutor(a.workers, initializer=_init_worker)
    try:
        with a.out.open("a") as fh:
            if fresh:
                fh.write(json.dumps(head) + "\n")
            elif not a.out.read_bytes().endswith(b"\n"):
                fh.write("\n")  # end a line cut by an interruption before appending
            fh.flush()
            futs = {pool.submit(run_case, c, a.duration, a.signal): c for c in todo}
            for fut in tqdm(as_completed(futs), total=len(futs), desc="study", file=sys.stderr,
                            initial=0, unit="case"):
                try:
                    row = fut.result()
                except Exception as exc:  # one failing case must not stop (or silently stall) the others
                    failed += 1
                    c = futs[fut]
                    print(f"warning: case {c['kind']} {c['index']} (seed {c['seed']}) failed: {exc!r}; "
                          "not written, so a resume retries it", file=sys.stderr)
                    continue
                fh.write(json.dumps(row, allow_nan=True) + "\n")
                fh.flush()
                done.append(row)
    finally:  # an interruption cancels the queued cases instead of running them unrecorded
        pool.shutdown(wait=True, cancel_futures=True)
    summary = json_safe(summarise(done))
    summary["failed_cases"] = failed
    print(json.dumps(summary, indent=None if a.json else 2, allow_nan=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
