"""Benchmark every baseline and saved agent on one seeded, held-out episode set.

Usage::

    python scripts/benchmark_detectors.py --rig A --episodes 40 --seed 0 [--json]
        [--agents DIR_OR_FILE ...] [--executor local|dask] [--address tcp://HOST:PORT]
        [--workers K] [--out DIR] [--train-episodes M] [--supervised-train-episodes M2]
        [--episode-blocks T]

Baselines (always_reference, minimum_residual, nearest_mean, ci_multi_model,
ci_transfer_factor on ``M`` training episodes; supervised on ``M2``, default ``3 M``;
training seeds), then every detector is scored on the ``N`` evaluation episodes of ``S`` (seeds
disjoint from training, see :mod:`agents.episodes`). Prints a results table (or, with
``--json``, one JSON object with ``detectors``: name -> metrics) on stdout; progress on
stderr. ``--out`` (default ``results/benchmark_rig<R>``) receives results.json/.csv,
breakdown.csv, confusion.png, accuracy_vs_severity.png, delay_hist.png, the fitted
baselines (``agents/*.agent``) and the per-episode records (resume after an interrupt).
Saved agents are loaded first; a file that would run code when loaded (a pickle ``*.agent`` of
an earlier version: ``--trust-pickle``) or does not fit the environment stops the run (exit 2).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts import _cli as cli  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = cli.parser(__doc__.split("\n\n")[0])
    ap.add_argument("--rig", default="A", choices=("A", "B"))
    ap.add_argument("--episodes", type=cli.positive_int, default=40, help="evaluation episodes")
    ap.add_argument("--seed", type=cli.seed_int, default=0, help="episode-set seed (evaluation and training sets)")
    ap.add_argument("--train-episodes", type=cli.positive_int, default=60, help="training episodes for the baselines")
    ap.add_argument("--supervised-train-episodes", type=cli.positive_int, default=None,
                    help="training episodes of the supervised classifier (default 3 x --train-episodes)")
    ap.add_argument("--episode-blocks", type=cli.int_range(1, 100_000), default=None,
                    help="blocks per episode (default 40)")
    ap.add_argument("--agents", nargs="*", default=[], help="saved agents (*.agent files or directories)")
    cli.add_sweep_options(ap)
    ap.add_argument("--out", type=cli.writable_dir, default=None,
                    help="output directory (default results/benchmark_rig<R>)")
    ap.add_argument("--env-kwargs", type=cli.json_object, default=None,
                    help='extra gym.make kwargs as JSON, e.g. \'{"speed_range_rpm": [2500, 2500]}\'')
    ap.add_argument("--world", default="ideal", choices=("ideal", "fleet"),
                    help="evaluation world: 'ideal' (plant = the nominal model) or 'fleet' (AMBPump-v1's world: "
                         "a random unit, flow and temperature per episode); the detectors are always built and "
                         "trained on the nominal model")
    ap.add_argument("--json", action="store_true", help="print only the JSON object on stdout")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--trust-pickle", action="store_true",
                    help="also load *.agent pickle files of earlier versions: unpickling runs arbitrary code from "
                         "the file, use only for files from a trusted source (then save them again)")
    a = ap.parse_args(argv)
    for p in map(Path, a.agents):
        cli.check(p.exists(), "--agents", p, "no such file or directory", "check the path")
        if p.is_file():
            cli.as_option("--agents", cli.readable_file, str(p))
    cli.check_sweep_options(a)
    if a.out is None:
        a.out = cli.as_option("--out", cli.writable_dir, f"results/benchmark_rig{a.rig}")
    cli.check_env_overrides(a.rig, a.episode_blocks, a.env_kwargs)
    cli.check(a.world == "ideal" or not (a.env_kwargs or {}).get("ideal"), "--world", a.world,
              "the --env-kwargs set ideal=true, which would turn the fleet world back into the ideal one",
              "drop ideal from --env-kwargs, or use --world ideal")
    return a


if __name__ == "__main__":
    cli.precheck(parse_args)

from agents import AgentFileError, IncompatibleSpaceError  # noqa: E402
from agents.benchmark import env_kwargs_for, run_benchmark  # noqa: E402
from agents.report import public, table_text, write_plots, write_tables  # noqa: E402


@cli.main_guard
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    cli.check_env_kwargs(env_kwargs_for(a.rig, a.episode_blocks, a.env_kwargs))
    out = Path(a.out)
    try:
        res = run_benchmark(rig=a.rig, episodes=a.episodes, seed=a.seed, train_episodes=a.train_episodes,
                            agents=a.agents, out_dir=out, executor=a.executor, workers=a.workers,
                            address=a.address, episode_blocks=a.episode_blocks, progress=not a.no_progress,
                            env_overrides=a.env_kwargs, supervised_train_episodes=a.supervised_train_episodes,
                            trust_pickle=a.trust_pickle, world=a.world)
    except (AgentFileError, IncompatibleSpaceError) as e:
        print(f"--agents: {e}", file=sys.stderr)
        return 2
    write_tables(res, out)
    write_plots(res, out)
    if a.json:
        print(json.dumps(public(res), allow_nan=False))
    else:
        print(table_text(res))
        print(f"\n{a.episodes} episodes, rig {a.rig}, seed {a.seed}: {res['wall_time_s']:.1f} s; outputs in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
