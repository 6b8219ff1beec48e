"""Severity study in the fleet world: nominal, baseline_normalized, oracle, calibrated_twin, per head.

Usage::

    python scripts/benchmark_severity.py --rig A [--json] [--seed S] [--eval-seed S2] [--episodes N]
        [--train-episodes M] [--oracle-train-episodes M2] [--strategies nominal,baseline_normalized,oracle]
        (also calibrated_twin)
        [--heads ensemble,ensemble_logit,bank] [--windows 1,8] [--plot-head "ensemble w=1"]
        [--executor local|dask] [--address tcp://HOST:PORT] [--workers W] [--out DIR]

The supervised classifier and the severity heads of ``agents.severity_study`` trained per
strategy (``agents.severity_bench``: ``nominal`` and ``baseline_normalized`` on ``M`` fleet
training episodes, training seeds of ``S``; ``oracle`` per unit on ``M2`` episodes of the true
unit with the bank on it; ``calibrated_twin`` the same on each unit's twin from its 20 s
identification record), scored on ``N`` evaluation episodes of set ``S2`` (default ``S``):
severity MAE (all, s >= 0.3, per fault) and 90 % interval coverage on settled, correctly
diagnosed fault blocks, per head and causal running-median window. ``--out`` (default
``results/severity_rig<R>``) receives severity.json, severity_vs_true.png (the ``--plot-head``
of every strategy) and the episode records (resume after an interrupt). Prints a table (or,
with ``--json``, the JSON object) on stdout; progress on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import typing
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts import _cli as cli  # noqa: E402

STRATEGIES = ("nominal", "baseline_normalized", "oracle", "calibrated_twin")
HEADS = ("ensemble", "ensemble_logit", "bank")


def names(option: str, text: str, allowed: tuple[str, ...]) -> tuple[str, ...]:
    """Comma-separated names of ``allowed``, each once."""
    out = tuple(t.strip() for t in text.split(","))
    for n in out:
        cli.check(n in allowed, option, n, "is not allowed", f"use names of {allowed} separated by commas")
    cli.check(len(set(out)) == len(out), option, text, "repeats a name", "give each once")
    return out


def windows(text: str) -> tuple[int, ...]:
    """``--windows``: comma-separated integers 1..40 (blocks of the running median), each once."""
    out = tuple(typing.cast(int, cli.as_option("--windows", cli.int_range(1, 40), t.strip())) for t in text.split(","))
    cli.check(len(set(out)) == len(out), "--windows", text, "repeats a value", "give each once")
    return out


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = cli.parser(__doc__.split("\n\n")[0])
    ap.add_argument("--rig", default="A", choices=("A", "B"))
    ap.add_argument("--json", action="store_true", help="print only the JSON object on stdout")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--seed", type=cli.seed_int, default=0, help="set seed of the training episodes")
    ap.add_argument("--eval-seed", type=cli.seed_int, default=None, help="set seed of the evaluation episodes")
    ap.add_argument("--episodes", type=cli.int_range(8, 100_000), default=32, help="evaluation episodes")
    ap.add_argument("--train-episodes", type=cli.int_range(16, 100_000), default=128,
                    help="fleet training episodes (>= 16: a held-out quarter calibrates the intervals)")
    ap.add_argument("--oracle-train-episodes", type=cli.int_range(16, 100_000), default=64,
                    help="training episodes per unit of the oracle")
    ap.add_argument("--strategies", default=",".join(STRATEGIES[:3]), help=f"comma-separated, of {STRATEGIES}")
    ap.add_argument("--heads", default=",".join(HEADS), help=f"severity heads, comma-separated, of {HEADS}")
    ap.add_argument("--windows", default="1", help="running-median windows [blocks], comma-separated")
    ap.add_argument("--plot-head", default=None, help='head of the plot, "<head> w=<window>" (default: the first)')
    cli.add_sweep_options(ap)
    ap.add_argument("--out", type=cli.writable_dir, default=None, help="output directory")
    a = ap.parse_args(argv)
    cli.check_sweep_options(a)
    a.strategies = names("--strategies", a.strategies, STRATEGIES)
    a.heads = names("--heads", a.heads, HEADS)
    a.windows = windows(a.windows)
    if a.plot_head is None:
        a.plot_head = f"{a.heads[0]} w={a.windows[0]}"
    rows = [f"{h} w={w}" for h in a.heads for w in a.windows]
    cli.check(a.plot_head in rows, "--plot-head", a.plot_head, "is not one of the run's heads",
              f"use one of {rows}")
    if a.out is None:
        a.out = cli.as_option("--out", cli.writable_dir, f"results/severity_rig{a.rig}")
    return a


if __name__ == "__main__":
    cli.precheck(parse_args)

from agents.report import severity_plot  # noqa: E402
from agents.severity_bench import public_severity, run_severity_study  # noqa: E402
from amb_env._io import atomic_write_text  # noqa: E402


def _f(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def table_text(res: dict) -> str:
    """One line per strategy and head: MAE s >= 0.3 (all), per fault, coverage, blocks."""
    lines = []
    for s, rows in res["strategies"].items():
        lines.append(f"{s}: accuracy {_f(rows['accuracy'])}")
        for name, m in rows.items():
            if name == "accuracy":
                continue
            mae, cov, n = m["severity_mae"], m["severity_interval_coverage"], m["severity_blocks"]
            per = " / ".join(_f(mae[f]) for f in ("dry_run", "wear", "loose_nut"))
            lines.append(f"  {name:20s} MAE s>=0.3 {_f(mae['s_ge_0.3'])} ({_f(mae['all'])})  {per}  coverage "
                         f"{_f(cov['all'])} ({_f(cov['s_ge_0.3'])})  blocks {n['all']} ({n['s_ge_0.3']})  "
                         f"err~s corr {_f(m['error_severity_corr'])}")
    return "\n".join(lines)


@cli.main_guard
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    out = Path(a.out)
    res = run_severity_study(a.rig, a.seed, a.eval_seed, a.train_episodes, a.episodes,
                             {"executor": a.executor, "workers": a.workers, "address": a.address,
                              "progress": not a.no_progress}, a.strategies, a.heads, a.windows,
                             a.oracle_train_episodes, out)
    points = {s: rows[a.plot_head]["_severity_points"] for s, rows in res["strategies"].items()
              if rows[a.plot_head]["severity_blocks"]["all"]}
    if points:
        severity_plot(points, out / "severity_vs_true.png")
    res["plot_head"] = a.plot_head
    text = json.dumps(public_severity(res), allow_nan=False, default=str)
    atomic_write_text(out / "severity.json", text)
    summary = (f"rig {a.rig}, seed {a.seed}, eval seed {res['eval_seed_set']}: {res['wall_time_s']:.1f} s; "
               f"outputs in {out}")
    print(text if a.json else f"{table_text(res)}\n\n{summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
