"""Benchmark the detectors' unknown scores: out-of-menu component faults and leave-one-out.

Usage::

    python scripts/benchmark_unknown.py --rig A [--json] [--world fleet|ideal] [--episodes N]
        [--unknown-episodes K] [--seed S] [--train-episodes M] [--supervised-train-episodes M2]
        [--episode-blocks T] [--env-kwargs JSON] [--executor local|dask] [--address tcp://HOST:PORT]
        [--workers W] [--out DIR] [--strategies nominal,baseline_normalized,oracle] [--aggregate-blocks 1,8,16]
        [--eval-seed S2] [--study-only] [--no-severity]

The baselines (minimum_residual, nearest_mean, ci_multi_model, ci_transfer_factor on ``M``
training episodes, supervised on ``M2``, default ``3 M``; training seeds, menu faults only)
get their unknown heads (threshold at a 2 % false-unknown rate on held-out training
episodes). They are scored on ``N`` known evaluation episodes of seed ``S`` against ``K``
episodes of the test-only component faults (sensor_gain_drift, amplifier_degradation,
coil_short; evaluation seeds of set ``S + 1``), and, leave-one-out, each menu fault held
out of the heads' training. ``--world fleet`` (default) is the fleet world of
``AMBPump-v1`` (a random training unit, flow and temperature per episode), with the
detectors on the nominal model; ``--world ideal`` the ideal world of v0. Prints a table
(or, with ``--json``, one JSON object with ``detectors``: name -> ``unknown_auroc``,
``unknown_recall_at_2pct``, ``leave_one_out`` ...) on stdout; progress on stderr. ``--out``
(default ``results/unknown_rig<R>``) receives unknown.json and the per-episode records (the same folder as
benchmark_detectors.py --out reuses its training and evaluation records)
(resume after an interrupt). ``--strategies`` / ``--aggregate-blocks``: the full-vector
study of :mod:`agents.unknown_study` (the unknown scores on every feature, coil impedance
included, per block and over the last ``k`` settled blocks: as observed, re-centred on each
unit's commissioning record, and ``oracle``, one head per true unit); ``--strategies none``
skips it, ``--study-only`` runs only it, ``--no-severity`` leaves out its severity part.
``--eval-seed``: the evaluation sets' seed (default ``--seed``), so a run can keep the
training episodes of one set and report on fresh evaluation episodes. Component-fault episodes whose loop
is unstable (a degraded amplifier on some rig B units) are left out and listed in
``unstable_episodes``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts import _cli as cli  # noqa: E402

WORLDS = ("fleet", "ideal")
STUDY_STRATEGIES = ("nominal", "baseline_normalized", "oracle")
#: Training units of the fleet-world study (``agents.unknown_study.FLEET_UNITS``; not imported: the checks stay light).
STUDY_UNITS = 8
#: Study strategies that need each episode's unit (the fleet world).
FLEET_STRATEGIES = ("baseline_normalized", "oracle")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = cli.parser(__doc__.split("\n\n")[0])
    ap.add_argument("--rig", default="A", choices=("A", "B"))
    ap.add_argument("--world", default="fleet", choices=WORLDS, help="fleet (AMBPump-v1's world) or ideal (v0)")
    ap.add_argument("--json", action="store_true", help="print only the JSON object on stdout")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--episodes", type=cli.int_range(4, 100_000), default=24, help="known evaluation episodes")
    ap.add_argument("--unknown-episodes", type=cli.int_range(3, 100_000), default=24,
                    help="evaluation episodes of the component faults")
    ap.add_argument("--seed", type=cli.seed_int, default=0, help="episode-set seed")
    ap.add_argument("--train-episodes", type=cli.int_range(16, 100_000), default=32,
                    help="training episodes of the baselines (>= 16: a held-out quarter calibrates the threshold)")
    ap.add_argument("--supervised-train-episodes", type=cli.int_range(16, 100_000), default=None,
                    help="training episodes of the supervised classifier and of the study (default 3 x "
                         "--train-episodes, at least the study's four rounds over the units: 128 in the fleet world)")
    ap.add_argument("--episode-blocks", type=cli.int_range(30, 100_000), default=None,
                    help="blocks per episode (default 40; >= 30 so that faults settle)")
    cli.add_sweep_options(ap)
    ap.add_argument("--out", type=cli.writable_dir, default=None,
                    help="output directory (default results/unknown_rig<R>)")
    ap.add_argument("--env-kwargs", type=cli.json_object, default=None,
                    help='extra gym.make kwargs as JSON (on top of --world), e.g. \'{"fleet_size": 4}\'')
    ap.add_argument("--strategies", default="nominal,baseline_normalized",
                    help="strategies of the full-vector study, comma-separated (nominal, baseline_normalized, "
                         "oracle), or none")
    ap.add_argument("--aggregate-blocks", default="1,8,16",
                    help="settled blocks averaged by the study's score, comma-separated integers 1..30")
    ap.add_argument("--eval-seed", type=cli.seed_int, default=None,
                    help="set seed of the evaluation episodes, known and novel (default --seed; training "
                         "episodes always use the training seeds of --seed)")
    ap.add_argument("--study-only", action="store_true",
                    help="only the full-vector study (no detector heads, no leave-one-out)")
    ap.add_argument("--no-severity", action="store_true",
                    help="leave out the study's severity part (a supervised classifier per strategy)")
    a = ap.parse_args(argv)
    cli.check_sweep_options(a)
    a.strategies = parse_strategies(a.strategies, a.world)
    cli.check(not (a.study_only and not a.strategies), "--study-only", "with --strategies none",
              "leaves nothing to run", "drop --study-only or name a strategy")
    a.aggregate_blocks = parse_blocks(a.aggregate_blocks)
    # the study cross-fits its threshold over four rounds of every state on every training unit
    least = 4 * 4 * (STUDY_UNITS if a.world == "fleet" else 1) if a.strategies else 16
    if a.supervised_train_episodes is None:
        a.supervised_train_episodes = max(3 * a.train_episodes, least)
    cli.check(a.supervised_train_episodes >= least, "--supervised-train-episodes", a.supervised_train_episodes,
              f"is fewer than the study's four rounds of 4 states x {least // 16} units",
              f"use at least {least}, or --strategies none")
    for key in ("unknown_menu", "fault_menu"):
        cli.check(key not in (a.env_kwargs or {}), "--env-kwargs", key, "is set by the benchmark",
                  "drop it: the menus are the benchmark's (menu faults, then the component faults)")
    if a.out is None:
        a.out = cli.as_option("--out", cli.writable_dir, f"results/unknown_rig{a.rig}")
    cli.check_env_overrides(a.rig, a.episode_blocks, world_kwargs(a.world, a.env_kwargs))
    return a


def parse_strategies(text: str, world: str) -> tuple[str, ...]:
    """``--strategies``: names of :data:`STUDY_STRATEGIES`, comma-separated, each once; ``none``: ()."""
    if text.strip() == "none":
        return ()
    names = tuple(t.strip() for t in text.split(","))
    for n in names:
        cli.check(n in STUDY_STRATEGIES, "--strategies", n, "is not a strategy",
                  f"use names of {STUDY_STRATEGIES} separated by commas, or none")
    cli.check(len(set(names)) == len(names), "--strategies", text, "repeats a name", "give each once")
    for n in FLEET_STRATEGIES:
        cli.check(world == "fleet" or n not in names, "--strategies", text,
                  f"{n} needs the fleet world", "use --world fleet or --strategies nominal")
    return names


def parse_blocks(text: str) -> tuple[int, ...]:
    """``--aggregate-blocks``: comma-separated integers 1..30 (a settled stretch is at most ~30 blocks)."""
    out = []
    for t in text.split(","):
        t = t.strip()
        cli.check(t.isdigit() and 1 <= int(t) <= 30, "--aggregate-blocks", t, "is not an integer in 1..30",
                  "e.g. --aggregate-blocks 1,8,20")
        out.append(int(t))
    cli.check(len(set(out)) == len(out), "--aggregate-blocks", text, "repeats a value", "give each once")
    return tuple(out)


def world_kwargs(world: str, extra: dict | None) -> dict:
    """The env-kwarg overrides of ``--world`` and ``--env-kwargs`` (JSON lists)."""
    kw: dict = {}
    if world == "fleet":
        kw = {"unit": "random", "flow_range_rel": [0.5, 1.3], "temperature_range_c": [10.0, 60.0]}
    return {**kw, **(extra or {})}


if __name__ == "__main__":
    cli.precheck(parse_args)

from agents.report import public  # noqa: E402
from agents.unknown_benchmark import run_unknown_benchmark  # noqa: E402
from amb_env._io import atomic_write_text  # noqa: E402


def table_text(res: dict) -> str:
    """Plain-text table: one row per detector (out of menu, then leave-one-out AUROC per fault)."""
    faults = ("dry_run", "wear", "loose_nut")
    head = ["detector", "AUROC", "recall@2%", "FUR(train thr)"] + [f"LOO {f[:4]} AUROC" for f in faults]
    rows = []
    for n, m in res["detectors"].items():
        loo = m["leave_one_out"]
        rows.append([n, m["unknown_auroc"], m["unknown_recall_at_2pct"], m["false_unknown_rate"],
                     *[loo[f]["unknown_auroc"] for f in faults]])
    txt = [[str(c) if not isinstance(c, float) else f"{c:.3f}" for c in r] for r in [head, *rows]]
    w = [max(len(r[i]) for r in txt) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in txt]
    study = res.get("study") or {}

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    for st in STUDY_STRATEGIES:
        for key, m in study.get(st, {}).items():
            if key.startswith("leave_one_out"):
                per = ", ".join(f"{n} {f(v['unknown_auroc'])}/{f(v['unknown_recall_at_2pct'])}" for n, v in m.items())
                lines.append(f"study {st} {key}: AUROC/recall@2% {per}")
            elif "k=" in key:
                per = ", ".join(f"{n[:6]} {f(v['unknown_auroc'])}/{f(v['unknown_recall_at_2pct'])}"
                                for n, v in m["by_fault"].items())
                lines.append(f"study {st} {m['head']} {key.split()[-1]}: AUROC {f(m['unknown_auroc'])}, "
                             f"recall@2% {f(m['unknown_recall_at_2pct'])} ({per})")
            elif key == "severity":
                lines.append(f"study {st} severity MAE s>=0.3 {f(m['severity_mae'].get('s_ge_0.3'))}, coverage "
                             f"{f(m['severity_interval_coverage'].get('all'))}")
    lines += [f"unstable (left out): episode {u['index']} {u['fault']}: {u['message'][:80]}"
              for u in res.get("unstable_episodes", [])]
    return "\n".join(lines)


@cli.main_guard
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    out = Path(a.out)
    res = run_unknown_benchmark(rig=a.rig, episodes=a.episodes, unknown_episodes=a.unknown_episodes, seed=a.seed,
                                train_episodes=a.train_episodes, out_dir=str(out), executor=a.executor,
                                workers=a.workers, address=a.address, episode_blocks=a.episode_blocks,
                                progress=not a.no_progress, env_overrides=world_kwargs(a.world, a.env_kwargs),
                                supervised_train_episodes=a.supervised_train_episodes,
                                strategies=a.strategies, aggregate_blocks=a.aggregate_blocks,
                                eval_seed_set=a.eval_seed, detectors=not a.study_only,
                                severity=not a.no_severity)
    res["world"] = a.world
    res["detector_model"] = "nominal"
    text = json.dumps(public(res), allow_nan=False, default=str)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "unknown.json", text)
    summary = f"rig {a.rig}, {a.world} world, seed {a.seed}: {res['wall_time_s']:.1f} s; outputs in {out}"
    print(text if a.json else f"{table_text(res)}\n\n{summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
