"""Evaluate one agent on a seeded, held-out episode set (same metrics as the benchmark).

Usage::

    python scripts/evaluate_episodes.py --agent NAME|PATH --episodes 40 --seed 0 [--rig A]
        [--json] [--executor local|dask] [--address ...] [--workers K] [--out DIR]

``NAME`` is a baseline (``always_reference``, ``minimum_residual``, ``nearest_mean``,
``ci_multi_model``, ``ci_transfer_factor``, ``supervised``; fitted on
``--train-episodes`` training episodes) and ``PATH`` a saved ``*.agent`` file (SB3 agents
from ``train_agent.py`` included); a saved agent is refused with a clear message if its
observation space does not match the environment's, and so is any file that would run code
when loaded (exit status 2): pickle ``*.agent`` files of earlier versions load only with
``--trust-pickle``. Prints the metrics (JSON with
``--json``); evaluation seeds are ``seed * 100000 + i`` (see :mod:`agents.episodes`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts import _cli as cli  # noqa: E402

#: Baselines (agents.BASELINES, listed here to check --agent before the heavy imports).
BASELINE_NAMES = ("always_reference", "minimum_residual", "nearest_mean", "ci_multi_model",
                  "ci_transfer_factor", "supervised")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = cli.parser(__doc__.split("\n\n")[0])
    ap.add_argument("--agent", required=True, help=f"a baseline {BASELINE_NAMES} or a saved *.agent file")
    ap.add_argument("--episodes", type=cli.positive_int, default=40)
    ap.add_argument("--seed", type=cli.seed_int, default=0)
    ap.add_argument("--rig", default="A", choices=("A", "B"))
    ap.add_argument("--train-episodes", type=cli.positive_int, default=60)
    ap.add_argument("--episode-blocks", type=cli.int_range(1, 100_000), default=None)
    ap.add_argument("--executor", default="local", choices=("local", "dask"))
    ap.add_argument("--address", default=None)
    ap.add_argument("--workers", type=cli.nonneg_int, default=2)
    ap.add_argument("--out", type=cli.writable_dir, default=None, help="episode cache directory (resume); default none")
    ap.add_argument("--env-kwargs", type=cli.json_object, default=None,
                    help='extra gym.make kwargs as JSON, e.g. \'{"speed_range_rpm": [2500, 2500]}\'')
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--trust-pickle", action="store_true",
                    help="also load *.agent pickle files of earlier versions: unpickling runs arbitrary code from "
                         "the file, use only for files from a trusted source (then save them again)")
    a = ap.parse_args(argv)
    if a.agent not in BASELINE_NAMES:
        cli.check(Path(a.agent).exists(), "--agent", a.agent, "neither a baseline nor an existing file",
                  f"give one of {', '.join(BASELINE_NAMES)} or a saved *.agent file")
        cli.as_option("--agent", cli.readable_file, a.agent)
    cli.check(a.address is None or a.executor == "dask", "--address", a.address, "needs --executor dask",
              "add --executor dask or drop --address")
    cli.check_env_overrides(a.rig, a.episode_blocks, a.env_kwargs)
    return a


if __name__ == "__main__":
    cli.precheck(parse_args)

from agents import BASELINES, AgentFileError, IncompatibleSpaceError, load_agent  # noqa: E402
from agents.benchmark import env_kwargs_for, fitted_baselines, records, score  # noqa: E402
from agents.episodes import get_env  # noqa: E402
from agents.report import public, table_text  # noqa: E402


@cli.main_guard
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    env_kw = env_kwargs_for(a.rig, a.episode_blocks, a.env_kwargs)
    cli.check_env_kwargs(env_kw)
    sweep = {"out_dir": a.out, "executor": a.executor, "workers": a.workers, "address": a.address,
             "progress": True}
    if a.agent in BASELINES:
        agent = fitted_baselines(env_kw, a.train_episodes, a.seed, sweep, names=(a.agent,))[a.agent]
    elif Path(a.agent).exists():
        try:
            agent = load_agent(a.agent, trust_pickle=a.trust_pickle)
            agent.check_space(get_env(env_kw).observation_space)
        except (AgentFileError, IncompatibleSpaceError) as e:
            print(f"--agent {a.agent}: {e}", file=sys.stderr)
            return 2
    else:
        print(f"--agent {a.agent!r}: neither a baseline {BASELINES} nor an existing file", file=sys.stderr)
        return 2
    batch = records(env_kw, a.episodes, a.seed, False, sweep)
    res = public({"rig": a.rig, "episodes": a.episodes, "seed": a.seed,
                  "detectors": score({agent.name: agent}, batch, get_env(env_kw).observation_space)})
    print(json.dumps(res, allow_nan=False) if a.json else table_text(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
