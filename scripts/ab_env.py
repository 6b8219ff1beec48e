"""Same-run A/B of the native vector env's step time: this checkout against a baseline.

Usage::

    git worktree add /tmp/base <commit>
    python scripts/ab_env.py --baseline /tmp/base [--num-envs 64] [--num-workers 2]
        [--rounds 20] [--steps 60] [--json]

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

from scripts._cli import CliError, int_range, main_guard, parser, positive_int  # noqa: E402

SERVER = """
import sys, time, numpy as np, gymnasium as gym, amb_env
n, w = int(sys.argv[1]), int(sys.argv[2])
v = gym.make_vec("amb_env/AMBPump-v0", num_envs=n, vectorization_mode="vector_entry_point",
                 rig=sys.argv[3], num_workers=w)
v.reset(seed=0)
a = np.zeros(n, dtype=np.int64)
for _ in range(200):
    v.step(a)
print("ready", flush=True)
for line in sys.stdin:
    k = int(line)
    t = time.perf_counter()
    for _ in range(k):
        v.step(a)
    print((time.perf_counter() - t) / k * 1e3, flush=True)
v.close()
"""


def pipes(proc: subprocess.Popen) -> tuple[IO[str], IO[str]]:
    """``(stdin, stdout)`` of a server started by :func:`start`."""
    if proc.stdin is None or proc.stdout is None:
        raise RuntimeError(f"env server {proc.args!r} has no stdin/stdout pipes")
    return proc.stdin, proc.stdout


def start(path: Path, args: argparse.Namespace) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(path))
    proc = subprocess.Popen([sys.executable, "-c", SERVER, str(args.num_envs), str(args.num_workers), args.rig],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=path, env=env)
    if pipes(proc)[1].readline().strip() != "ready":
        raise RuntimeError(f"the env server of {path} did not start (see its error above)")
    return proc


@main_guard
def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", type=Path, required=True, help="checkout of the baseline commit")
    ap.add_argument("--num-envs", type=int_range(1, 4096), default=64)
    ap.add_argument("--num-workers", type=int_range(1, 64), default=2)
    ap.add_argument("--rig", choices=["A", "B"], default="A")
    ap.add_argument("--rounds", type=positive_int, default=20)
    ap.add_argument("--steps", type=positive_int, default=60, help="steps per round and checkout")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not (args.baseline / "amb_env" / "__init__.py").is_file():
        raise CliError("--baseline", args.baseline, "no amb_env package there",
                       "make one with `git worktree add DIR COMMIT`")
    here = Path(__file__).resolve().parents[1]
    procs = {"candidate": start(here, args), "baseline": start(args.baseline.resolve(), args)}
    times: dict[str, list[float]] = {k: [] for k in procs}
    try:
        for r in range(args.rounds):
            for name in (("candidate", "baseline") if r % 2 == 0 else ("baseline", "candidate")):
                stdin, stdout = pipes(procs[name])
                stdin.write(f"{args.steps}\n")
                stdin.flush()
                times[name].append(float(stdout.readline()))
            print(f"round {r + 1}/{args.rounds}", file=sys.stderr)
    finally:
        for p in procs.values():
            pipes(p)[0].close()
            p.wait(timeout=60)
    stats: dict[str, float] = {}
    for name, t in times.items():
        stats[f"{name}_step_ms_p25"] = float(np.percentile(t, 25))
        stats[f"{name}_step_ms_median"] = float(np.median(t))
    stats["ratio_p25"] = stats["candidate_step_ms_p25"] / stats["baseline_step_ms_p25"]
    stats["ratio_median"] = stats["candidate_step_ms_median"] / stats["baseline_step_ms_median"]
    stats["candidate_env_steps_per_s_p25"] = args.num_envs / stats["candidate_step_ms_p25"] * 1e3
    out: dict[str, object] = {"num_envs": args.num_envs, "num_workers": args.num_workers, "rig": args.rig,
                              "rounds": args.rounds, "steps": args.steps, "baseline": str(args.baseline), **stats}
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
