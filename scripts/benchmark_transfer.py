"""Transfer benchmark: which strategy diagnoses a pump unit it was not trained on, at what cost.

Usage::

    python scripts/benchmark_transfer.py --rig A --units N [--unit-start K] --episodes-per-unit E --seed S
        [--strategies nominal fleet_randomized baseline_normalized calibrated_twin oracle]
        [--agents FILE ...]
        [--conditions main off_range [effects]] [--effects NAME ...]
        [--train-episodes M] [--fleet-units K] [--fleet-train-episodes F]
        [--processes P] [--executor local|dask] [--address tcp://HOST:PORT] [--workers W] [--out DIR] [--json]

Every strategy (:mod:`agents.transfer.strategies`) commissions a detector set for each of
the first ``N`` units of the fleet's test split, from what it may use of the unit (nothing,
one 20 s healthy commissioning record, or the truth), its headline detector chosen before
evaluation on held-out training data (:mod:`agents.transfer.select`), and is scored on the same ``E``
evaluation episodes of that unit (seeds of ``S``, disjoint from training and commissioning)
per condition: ``main`` (flow 0.7-1.3 Qn, 10-40 degC, the training range), ``off_range``
(0.5 Qn, 60 degC) and, on request, ``effects`` (one condition per catalog effect hidden in
the unit at a mid value). Prints a table (or, with ``--json``, one JSON object with ``strategies``,
``commissioning_s``, ``units``, ``wall_time_s``; per strategy and condition ``gap_closed`` and
``ratio_to_oracle`` against the best nominal and oracle detectors picked after evaluation, and
``gap_closed_headline`` and ``ratio_to_oracle_headline`` against their headlines, chosen by the
same rule before evaluation: :mod:`agents.transfer.aggregate`); writes results.json, results.csv,
per_unit.csv, accuracy_false_alarms.png and gap_closed_per_unit.png to ``--out`` (default
``results/transfer_rig<R>``), with the
episode records and per-unit results there (an interrupted run resumes; a rerun with other
``--agents`` reuses every strategy's saved results and scores only the agents not yet scored).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts import _cli as cli  # noqa: E402

#: Strategy names (tests check them against agents.transfer.strategies: STRATEGIES and PLANNED).
STRATEGY_CHOICES = ("nominal", "fleet_randomized", "baseline_normalized", "calibrated_twin", "oracle")
DEFAULT_STRATEGIES = ("nominal", "fleet_randomized", "baseline_normalized", "calibrated_twin", "oracle")
CONDITION_CHOICES = ("main", "off_range", "effects")
#: agents.transfer.worlds.DEFAULT_EFFECTS (checked by the tests).
DEFAULT_EFFECTS = ("computation_delay", "eddy_current_lag", "amplifier_bandwidth", "housing_mode",
                   "sensor_noncollocation")
#: Largest --train-episodes: the calibration episodes start at this training index
#: (agents.transfer.worlds.CALIBRATION_OFFSET, checked by the tests).
MAX_TRAIN_EPISODES = 50_000
#: Largest --seed: evaluation seeds are seed * 100000 + i below 10**9 (agents.episodes).
MAX_SEED = 9_999


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = cli.parser(__doc__.split("\n\n")[0])
    ap.add_argument("--rig", default="A", choices=("A", "B"))
    ap.add_argument("--units", type=cli.int_range(1, 1000), default=8, help="test-split units evaluated")
    ap.add_argument("--unit-start", type=cli.int_range(0, 1000), default=0,
                    help="skip this many test-split units first: several processes with the same options and --out "
                         "can share the units (per-unit results go to the same run folder), and a last run over "
                         "all of them resumes every unit and writes the tables")
    ap.add_argument("--episodes-per-unit", type=cli.positive_int, default=20, help="evaluation episodes per unit")
    ap.add_argument("--seed", type=cli.int_range(0, MAX_SEED), default=0, help="episode-set seed")
    ap.add_argument("--strategies", nargs="+", default=list(DEFAULT_STRATEGIES), choices=STRATEGY_CHOICES)
    ap.add_argument("--conditions", nargs="+", default=["main", "off_range"], choices=CONDITION_CHOICES,
                    help="main, off_range and/or effects (one condition per --effects entry: a new oracle bank "
                         "per unit and effect, about a minute each)")
    ap.add_argument("--effects", nargs="+", default=list(DEFAULT_EFFECTS),
                    help="effect specs NAME[:k=v,...] of the effects condition (default: mid values)")
    ap.add_argument("--train-episodes", type=cli.int_range(16, MAX_TRAIN_EPISODES), default=48,
                    help="training episodes of a single-plant strategy (nominal, oracle)")
    ap.add_argument("--fleet-units", type=cli.int_range(1, 10_000), default=12, help="training-split units")
    ap.add_argument("--fleet-train-episodes", type=cli.int_range(16, 100_000), default=96,
                    help="training episodes over the fleet")
    ap.add_argument("--episode-blocks", type=cli.int_range(20, 100_000), default=None,
                    help="blocks per episode (default 40)")
    ap.add_argument("--agents", nargs="*", default=[],
                    help="saved agents (*.agent files) trained on the fleet's training split, e.g. "
                         "scripts/train_agent.py --env-kwargs '{\"unit\": \"random\", ...}'; scored as rows of "
                         "fleet_randomized")
    ap.add_argument("--processes", type=cli.int_range(1, 64), default=1,
                    help="units computed in parallel processes (after the one-off training, which runs once); "
                         "the results do not depend on it; 2 on this 2-core machine")
    ap.add_argument("--executor", default="local", choices=("local", "dask"))
    ap.add_argument("--address", default=None, help="Dask scheduler, e.g. tcp://127.0.0.1:8786")
    ap.add_argument("--workers", type=cli.nonneg_int, default=0,
                    help="worker processes (local pool or LocalCluster); 0: roll out in this process, which keeps "
                         "every unit's bank in memory (fastest on a busy 2-core machine)")
    ap.add_argument("--out", type=cli.writable_dir, default=None,
                    help="output directory (default results/transfer_rig<R>)")
    ap.add_argument("--json", action="store_true", help="print only the JSON object on stdout")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    for p in map(Path, a.agents):
        cli.as_option("--agents", cli.readable_file, str(p))
    cli.check(not a.agents or "fleet_randomized" in a.strategies, "--agents", " ".join(a.agents),
              "saved agents are scored as rows of fleet_randomized, which is not in --strategies",
              "add fleet_randomized to --strategies")
    for need in ("nominal", "oracle"):
        cli.check(need in a.strategies, "--strategies", " ".join(a.strategies), f"{need!r} is needed for gap_closed",
                  f"add {need}")
    cli.check(len(set(a.strategies)) == len(a.strategies), "--strategies", " ".join(a.strategies),
              "a strategy is repeated", "give each once")
    cli.check_executor(a.executor, a.address)
    cli.check_effects(a.effects, "--effects")
    if a.out is None:
        a.out = cli.as_option("--out", cli.writable_dir, f"results/transfer_rig{a.rig}")
    return a


if __name__ == "__main__":
    cli.precheck(parse_args)

from agents import AgentFileError, IncompatibleSpaceError, load_agent  # noqa: E402
from agents.benchmark import env_kwargs_for  # noqa: E402
from agents.episodes import get_env  # noqa: E402
from agents.transfer import TransferContext, conditions  # noqa: E402
from agents.transfer.report import public, table_text, write_plots, write_tables  # noqa: E402
from agents.transfer.run import agent_key, check_agent_names, run_transfer  # noqa: E402
from agents.transfer.worlds import OPERATING_MODEL, TRAIN_WORLD  # noqa: E402
from amb_env.model.fleet import unit_ids  # noqa: E402


def load_fleet_agents(ctx: TransferContext, paths: list[str]) -> dict:
    """The ``--agents``, loaded and checked against the fleet world's observation space (before any
    episode is rolled out); their file keys go to ``ctx.agent_keys`` (a rerun reuses what they scored)."""
    if not paths:
        return {}
    space = get_env(ctx.env(TRAIN_WORLD, "random")).observation_space
    out = {}
    for p in paths:
        try:
            ag = load_agent(p, observation_space=space)
        except (AgentFileError, IncompatibleSpaceError, OSError, ValueError) as e:
            raise cli.CliError("--agents", p, f"cannot be used ({e})",
                               "pass an *.agent file that scripts/train_agent.py wrote with the benchmark's "
                               "env kwargs") from None
        cli.check(ag.name not in out, "--agents", p, f"a second agent named {ag.name!r}", "give each agent once")
        try:
            check_agent_names([ag.name])
        except ValueError as e:
            raise cli.CliError("--agents", p, str(e), "save the agent under another name") from None
        out[ag.name] = ag
        ctx.agent_keys[ag.name] = agent_key(p)
    return out


@cli.main_guard
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    out = Path(a.out)
    base_env = dict(env_kwargs_for(a.rig, a.episode_blocks), operating_model=OPERATING_MODEL)
    ctx = TransferContext(rig=a.rig, seed=a.seed, base_env=base_env,
                          train_episodes=a.train_episodes, fleet_units=tuple(unit_ids("train", a.fleet_units)),
                          fleet_train_episodes=a.fleet_train_episodes,
                          sweep=cli.sweep_options(a, out, not a.no_progress))
    ctx.agents = load_fleet_agents(ctx, a.agents)
    res = run_transfer(ctx, tuple(a.strategies), conditions(tuple(a.conditions), tuple(a.effects)),
                       unit_ids("test", a.units, a.unit_start), a.episodes_per_unit, out, progress=not a.no_progress,
                       processes=a.processes)
    res["executor"] = a.executor
    write_tables(res, out)
    write_plots(res, out)
    if a.json:
        print(json.dumps(public(res), allow_nan=False))
    else:
        print(table_text(res))
        print(f"\n{a.units} units x {a.episodes_per_unit} episodes, rig {a.rig}, seed {a.seed}: "
              f"{res['wall_time_s']:.1f} s; outputs in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
