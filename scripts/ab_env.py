"""Same-run A/B of the native vector env's step time: this checkout against a baseline.

Usage::

    git worktree add /tmp/base <commit>
    python scripts/ab_env.py --baseline /tmp/base [--num-envs 64] [--num-workers 2]
        [--rounds 20] [--steps 60] [--env-id ID] [--kwargs JSON] [--kwargs-b JSON] [--json]
    python scripts/ab_env.py --compare-ideal [--prepare] [--num-envs 32] [--num-workers 1]

``--kwargs`` are the candidate's env kwargs, ``--kwargs-b`` the baseline's (default: the
candidate's); without ``--baseline`` both sides run this checkout, so the A/B compares
two configurations. ``--compare-ideal`` is ``--env-id amb_env/AMBPump-v1 --kwargs-b
'{"ideal": true}'``: the fleet world against the ideal world, lazy model builds included.
``--prepare`` first builds every variant a fleet world can draw
(:func:`amb_env.envs.world.prepare_fleet`), so the rounds time its steady state, as a
long training run sees it.

The host's speed changes by phase (up to 2x on the project's VM), so two timings taken
minutes apart do not compare. This script starts one server process per checkout (each
imports its own ``amb_env`` through ``PYTHONPATH``, builds the env, resets it with seed
0 and warms it up for 200 steps), then asks them in turn, alternating the order every
round, for the mean step time [ms] over ``--steps`` steps with zero actions. Both see
the same phases. It prints the 25th percentile and the median of each and their
ratios (candidate / baseline: below 1 is faster).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import IO

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import (  # noqa: E402
    CliError,
    check,
    check_env_kwargs,
    int_range,
    json_object,
    main_guard,
    parser,
    positive_int,
)

#: ids with a native vector entry point: the ideal world and the fleet world
ENV_IDS = ("amb_env/AMBPump-v0", "amb_env/AMBPump-v1")
#: ``AMBPump-v1``'s registered kwargs (as in ``amb_env.FLEET_KWARGS``; not imported: the checks stay light)
FLEET_KWARGS = {"unit": "random", "flow_range_rel": (0.5, 1.3), "temperature_range_c": (10.0, 60.0)}

SERVER = """
import sys, time, numpy as np, gymnasium as gym, amb_env
import json
n, w = int(sys.argv[1]), int(sys.argv[2])
if sys.argv[6] == "1":  # --prepare: every variant of the fleet world in memory (and on disk) first
    from amb_env.envs.config import EnvConfig
    from amb_env.envs.resources import plant_params
    try:
        from amb_env.envs.world import prepare_fleet
    except ImportError:  # a baseline checkout from before prepare_fleet
        def prepare_fleet(cfg, params): return 0
    kw = {**(amb_env.FLEET_KWARGS if sys.argv[4].endswith("-v1") else {}), **json.loads(sys.argv[5])}
    cfg = EnvConfig(rig=sys.argv[3], **kw)
    t = time.perf_counter()
    print(f"prepared {prepare_fleet(cfg, plant_params(cfg))} variants in {time.perf_counter() - t:.1f} s",
          file=sys.stderr)
v = gym.make_vec(sys.argv[4], num_envs=n, vectorization_mode="vector_entry_point",
                 rig=sys.argv[3], num_workers=w, **json.loads(sys.argv[5]))
v.reset(seed=0)
a = np.zeros(n, dtype=np.int64)
for _ in range(200):
    v.step(a)
print("ready", flush=True)
cache = getattr(getattr(v, "_batch", None), "variants", None)  # fleet worlds: the lazy variant cache
for line in sys.stdin:
    k = int(line)
    b0, h0 = (cache.builds, cache.hits) if cache else (0, 0)
    t = time.perf_counter()
    for _ in range(k):
        v.step(a)
    dt = (time.perf_counter() - t) / k * 1e3
    print(json.dumps([dt, cache.builds - b0 if cache else 0, cache.hits - h0 if cache else 0]), flush=True)
v.close()
"""


def pipes(proc: subprocess.Popen) -> tuple[IO[str], IO[str]]:
    """``(stdin, stdout)`` of a server started by :func:`start`."""
    if proc.stdin is None or proc.stdout is None:
        raise RuntimeError(f"env server {proc.args!r} has no stdin/stdout pipes")
    return proc.stdin, proc.stdout


def start(path: Path, args: argparse.Namespace, kwargs: dict) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(path))
    proc = subprocess.Popen([sys.executable, "-c", SERVER, str(args.num_envs), str(args.num_workers), args.rig,
                             args.env_id, json.dumps(kwargs), "1" if args.prepare else "0"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=path, env=env)
    if pipes(proc)[1].readline().strip() != "ready":
        raise RuntimeError(f"the env server of {path} did not start (see its error above)")
    return proc


def check_sides(args: argparse.Namespace, here: Path) -> None:
    """Resolve ``--compare-ideal`` and the default baseline; check it and both sides' kwargs.

    Raises :class:`CliError` when both sides would be the same, when the baseline is no
    checkout, when a kwargs object holds a key the script sets itself, or (for a side that
    runs this checkout) when :class:`~amb_env.envs.config.EnvConfig` refuses the kwargs on
    top of ``--env-id``'s.
    """
    if args.compare_ideal:
        args.env_id, args.kwargs_b = ENV_IDS[1], {**args.kwargs, "ideal": True}
    check(args.baseline is not None or args.kwargs_b is not None, "--baseline", "(missing)",
          "both sides would run the same checkout and kwargs", "give --baseline DIR, --kwargs-b JSON or "
          "--compare-ideal")
    local_b = args.baseline is None
    args.baseline = here if args.baseline is None else args.baseline
    if not (args.baseline / "amb_env" / "__init__.py").is_file():
        raise CliError("--baseline", args.baseline, "no amb_env package there",
                       "make one with `git worktree add DIR COMMIT`")
    sides = [("--kwargs", args.kwargs, True), ("--kwargs-b", args.kwargs_b, local_b)]
    for option, kw, local in sides:
        if kw is None:
            continue
        own = sorted(set(kw) & {"rig", "num_envs", "num_workers"})
        check(not own, option, json.dumps(kw), f"sets {own[0] if own else ''!r}, which the script sets",
              "use --rig / --num-envs / --num-workers")
        if local and kw:  # a baseline checkout may have other kwargs: its server reports them
            check_env_kwargs({**(FLEET_KWARGS if args.env_id == ENV_IDS[1] else {}), "rig": args.rig, **kw},
                             option)


@main_guard
def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", type=Path, help="checkout of the baseline commit (default: this checkout)")
    ap.add_argument("--env-id", choices=ENV_IDS, default=ENV_IDS[0], help=f"registered id (default {ENV_IDS[0]})")
    ap.add_argument("--kwargs", type=json_object, default={}, help="candidate env kwargs, a JSON object")
    ap.add_argument("--kwargs-b", type=json_object, default=None, help="baseline env kwargs (default: --kwargs)")
    ap.add_argument("--compare-ideal", action="store_true",
                    help="AMBPump-v1 against AMBPump-v1 with ideal=True, both in this checkout")
    ap.add_argument("--prepare", action="store_true",
                    help="build every variant of a fleet world before the warm-up (its steady state; "
                         "amb_env.envs.world.prepare_fleet)")
    ap.add_argument("--num-envs", type=int_range(1, 4096), default=64)
    ap.add_argument("--num-workers", type=int_range(1, 64), default=2)
    ap.add_argument("--rig", choices=["A", "B"], default="A")
    ap.add_argument("--rounds", type=positive_int, default=20)
    ap.add_argument("--steps", type=positive_int, default=60, help="steps per round and checkout")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    check_sides(args, here)
    kw_b = args.kwargs if args.kwargs_b is None else args.kwargs_b
    procs = {"candidate": start(here, args, args.kwargs), "baseline": start(args.baseline.resolve(), args, kw_b)}
    times: dict[str, list[float]] = {k: [] for k in procs}
    variants = {k: [0, 0] for k in procs}  # variants built and found in memory while timed (fleet worlds)
    try:
        for r in range(args.rounds):
            for name in (("candidate", "baseline") if r % 2 == 0 else ("baseline", "candidate")):
                stdin, stdout = pipes(procs[name])
                stdin.write(f"{args.steps}\n")
                stdin.flush()
                ms, builds, hits = json.loads(stdout.readline())
                times[name].append(float(ms))
                variants[name][0] += builds
                variants[name][1] += hits
            print(f"round {r + 1}/{args.rounds}", file=sys.stderr)
    finally:
        for p in procs.values():
            pipes(p)[0].close()
            p.wait(timeout=60)
    stats: dict[str, float] = {}
    for name, t in times.items():
        stats[f"{name}_step_ms_p25"] = float(np.percentile(t, 25))
        stats[f"{name}_step_ms_median"] = float(np.median(t))
        stats[f"{name}_variant_builds_per_step"] = variants[name][0] / (args.rounds * args.steps)
        stats[f"{name}_variant_hit_rate"] = variants[name][1] / max(1, sum(variants[name]))
    stats["ratio_p25"] = stats["candidate_step_ms_p25"] / stats["baseline_step_ms_p25"]
    stats["ratio_median"] = stats["candidate_step_ms_median"] / stats["baseline_step_ms_median"]
    stats["candidate_env_steps_per_s_p25"] = args.num_envs / stats["candidate_step_ms_p25"] * 1e3
    out: dict[str, object] = {"num_envs": args.num_envs, "num_workers": args.num_workers, "rig": args.rig,
                              "rounds": args.rounds, "steps": args.steps, "baseline": str(args.baseline),
                              "env_id": args.env_id, "kwargs": args.kwargs, "kwargs_b": kw_b, **stats}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"step time [ms], p25 / median over {args.rounds} rounds of {args.steps} steps, "
          f"{args.num_envs} envs on {args.num_workers} worker(s):")
    for name in times:
        print(f"  {name:9s} {out[f'{name}_step_ms_p25']:.3f} / {out[f'{name}_step_ms_median']:.3f}")
    print(f"  ratio     {out['ratio_p25']:.3f} / {out['ratio_median']:.3f} (candidate / baseline)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
