"""Blind study of the discrepancy workflow (issue 6): hidden effects drawn by seed.

Usage::

    .venv/bin/python scripts/discrepancy_study.py --draws 42 --none 10 --pairs 10 \\
        --outside 10 --seed 0 --workers 2 --out results/discrepancy_study.jsonl --json

Each finished case is appended to ``--out`` (JSON lines) at once, so an interrupted
study resumes where it stopped (cases already in the file are skipped). Prints the
summary (top-1 accuracy, parameter error, gap reduction, rates, confusion matrix).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from amb_env.discrepancy.study import draw_case, run_case, summarise  # noqa: E402


def _cases(a: argparse.Namespace) -> list[dict]:
    counts = {"single": a.draws, "none": a.none, "pair": a.pairs, "outside": a.outside}
    return [draw_case(k, i, a.seed) for k, n in counts.items() for i in range(n)]


def _key(case: dict) -> tuple:
    return case["kind"], case["index"], case["seed"]


def _load(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # a line cut by an interruption
            continue
    return rows


def _init_worker() -> None:
    from amb_env.envs.process import exit_with_parent

    exit_with_parent()  # a killed study leaves no worker behind
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except ImportError:
        pass


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=42, help="single-effect draws")
    ap.add_argument("--none", type=int, default=10, help="draws without a hidden effect")
    ap.add_argument("--pairs", type=int, default=10, help="two-effect draws")
    ap.add_argument("--outside", type=int, default=10, help="out-of-catalog draws")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=20.0, help="record length [s]")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("results/discrepancy_study.jsonl"))
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    a = ap.parse_args(argv)
    from tqdm import tqdm

    a.out.parent.mkdir(parents=True, exist_ok=True)
    wanted = _cases(a)
    keys = {_key(c) for c in wanted}
    done = [r for r in _load(a.out) if _key(r) in keys]
    have = {_key(r) for r in done}
    todo = [c for c in wanted if _key(c) not in have]
    with ProcessPoolExecutor(max(1, a.workers), initializer=_init_worker) as pool, \
            a.out.open("a") as fh:
        futs = [pool.submit(run_case, c, a.duration) for c in todo]
        for fut in tqdm(as_completed(futs), total=len(futs), desc="study", file=sys.stderr,
                        initial=0, unit="case"):
            row = fut.result()
            fh.write(json.dumps(row, allow_nan=True) + "\n")
            fh.flush()
            done.append(row)
    summary = summarise(done)
    print(json.dumps(summary, indent=None if a.json else 2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
