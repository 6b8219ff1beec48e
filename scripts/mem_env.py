"""Memory of a long native-vector-env run: RSS every few thousand steps.

Usage: ``python scripts/mem_env.py [--env-steps 1000000] [--num-envs 64]``. Prints
``env_steps rss_mb elapsed_s`` lines; a flat RSS after the first steps means no growth.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import int_range, main_guard, parser, positive_int  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


@main_guard
def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--env-steps", type=positive_int, default=1_000_000)
    ap.add_argument("--num-envs", type=int_range(1, 4096), default=64)
    args = ap.parse_args(argv)
    import gymnasium as gym
    import numpy as np

    import amb_env  # noqa: F401
    venv = gym.make_vec("amb_env/AMBPump-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    steps = args.env_steps // args.num_envs + 1
    t = time.time()
    for k in range(steps):
        venv.step(np.zeros(args.num_envs, dtype=int))
        if k in (100, 1000) or k % 3000 == 0:
            print(k * args.num_envs, round(rss_mb(), 1), round(time.time() - t, 1), flush=True)
    print(steps * args.num_envs, round(rss_mb(), 1), round(time.time() - t, 1), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
