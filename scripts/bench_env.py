"""Benchmark the environments: single-env steps/s through ``gym.make`` and native vector env.

Usage: ``python scripts/bench_env.py [--json] [--steps N] [--num-envs 64] [--rig A] [--new-unit-only]``.

* ``env_steps_per_s``: ``gym.make("amb_env/AMBPump-v0")`` (with every wrapper ``make``
  adds: passive checker, order enforcing), random actions, autoreset by hand; median of
  5 repeats.
* ``vector_env_steps_per_s``: ``gym.make_vec(..., vectorization_mode="vector_entry_point",
  num_workers=W)`` with ``num_envs`` sub-environments in ``W`` worker processes (default one
  per core, at most 2), total env-steps/s; median of 5 repeats.
  ``vector_env_steps_per_s_in_process`` is the same with ``num_workers=1``.
* ``vector_env_step_ms``: percentiles and mean of the per-step wall time [ms] over 300
  steps after 30 warm-up steps (same env as above); ``minor_faults_per_step``: page
  faults of the calling process (shard 0) per step over the same steps
  (:func:`amb_env.envs.process.keep_heap`).
* ``sync_vector_env_steps_per_s``: the same through Gymnasium's ``SyncVectorEnv`` (the named
  peer: what a user gets without the native vector env), and the same-run ratio.
* ``construct_s``: time of the first ``gym.make`` in a fresh process, with an empty model
  cache (``cold``) and again with the cache it left (``warm``).
* ``new_unit_first_episode_s``: ``AMBPump-v1``, the first episode (reset + 60 steps) of a
  unit never built before, with an empty temporary ``AMB_ENV_CACHE``, in a fresh process
  after ``gym.make`` (detectors built) and one warm-up episode of the cached nominal
  model; median over 3 units (``..._max``: the slowest), each with a ramped fault, the
  most variants an episode builds (reference + every grid level of the ramp).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))  # a checkout

from scripts._cli import int_range, main_guard, parser, positive_int  # noqa: E402

CONSTRUCT = ("import time, os; t = time.perf_counter(); import gymnasium as gym, amb_env; "
             "gym.make('amb_env/AMBPump-v0', rig='{rig}'); print(time.perf_counter() - t)")


def construct_times(rig: str) -> dict[str, float]:
    """First ``gym.make`` in a fresh process: cold cache, then warm."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, AMB_ENV_CACHE=cache)
        out = {}
        for label in ("cold", "warm"):
            proc = subprocess.run([sys.executable, "-c", CONSTRUCT.format(rig=rig)], env=env,
                                  capture_output=True, text=True, check=True)
            out[label] = float(proc.stdout.strip().splitlines()[-1])
        return out


def single_rate(rig: str, steps: int, repeats: int = 5) -> float:
    import gymnasium as gym

    env = gym.make("amb_env/AMBPump-v0", rig=rig)
    env.reset(seed=0)
    env.action_space.seed(0)
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
        rates.append(steps / (time.perf_counter() - t))
    return float(np.median(rates))


def vector_rate(rig: str, num_envs: int, steps: int, mode: str, repeats: int = 5, **kwargs) -> float:
    import gymnasium as gym

    venv = gym.make_vec("amb_env/AMBPump-v0", num_envs=num_envs, vectorization_mode=mode, rig=rig, **kwargs)
    venv.reset(seed=0)
    venv.action_space.seed(0)
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(steps):
            venv.step(venv.action_space.sample())
        rates.append(steps * num_envs / (time.perf_counter() - t))
    venv.close()
    return float(np.median(rates))


NEW_UNIT = """
import json, os, sys, tempfile, time
import gymnasium as gym, amb_env
env = gym.make("amb_env/AMBPump-v1", rig=sys.argv[1])
env.reset(seed=0, options=dict(unit=None))
for _ in range(60):
    env.step(0)
os.environ["AMB_ENV_CACHE"] = tempfile.mkdtemp()  # build_model reads it per call
out = []
for k, uid in enumerate((9001, 9002, 9003)):
    t = time.perf_counter()
    env.reset(seed=k, options=dict(unit=uid, fault="wear", severity=0.6, ramp_s=0.5, onset_s=0.2))
    for _ in range(60):
        env.step(0)
    out.append(time.perf_counter() - t)
print(json.dumps(out))
"""


def new_unit_first_episode(rig: str) -> dict[str, float]:
    """First episode of never-built units in a fresh process (module docstring)."""
    proc = subprocess.run([sys.executable, "-c", NEW_UNIT, rig], capture_output=True, text=True, check=True)
    t = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"new_unit_first_episode_s": float(np.median(t)), "new_unit_first_episode_s_max": float(max(t))}


def vector_step_ms(rig: str, num_envs: int, num_workers: int, steps: int = 300, warmup: int = 30) -> dict:
    """Per-step wall time of the native vector env [ms]: percentiles over ``steps`` steps
    after ``warmup`` (shows the steady step apart from the periodic chunked noise
    generation and the synchronous autoresets, which the mean includes)."""
    import gymnasium as gym

    venv = gym.make_vec("amb_env/AMBPump-v0", num_envs=num_envs, vectorization_mode="vector_entry_point",
                        rig=rig, num_workers=num_workers)
    venv.reset(seed=0)
    a = np.zeros(num_envs, dtype=np.int64)
    for _ in range(warmup):
        venv.step(a)
    t = np.empty(steps)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for k in range(steps):
        t0 = time.perf_counter()
        venv.step(a)
        t[k] = time.perf_counter() - t0
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
    venv.close()
    return {"p10": float(np.percentile(t, 10) * 1e3), "median": float(np.median(t) * 1e3),
            "p90": float(np.percentile(t, 90) * 1e3), "mean": float(t.mean() * 1e3),
            "minor_faults_per_step": faults / steps}


@main_guard
def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--rig", choices=["A", "B"], default="A")
    ap.add_argument("--steps", type=positive_int, default=400, help="single-env steps per repeat")
    ap.add_argument("--num-envs", type=int_range(1, 4096), default=64)
    ap.add_argument("--num-workers", type=int_range(1, 64), default=min(2, os.cpu_count() or 1),
                    help="worker processes of the native vector env (default: one per core, at most 2)")
    ap.add_argument("--no-construct", action="store_true", help="skip the cold/warm construction timing")
    ap.add_argument("--new-unit-only", action="store_true", help="time only new_unit_first_episode_s")
    args = ap.parse_args(argv)
    import amb_env  # noqa: F401

    print("timing the first episode of a new unit ...", file=sys.stderr)
    new_unit = new_unit_first_episode(args.rig)
    if args.new_unit_only:
        print(json.dumps(new_unit) if args.json else "\n".join(f"{k:30s} {v}" for k, v in new_unit.items()))
        return 0

    construct = {} if args.no_construct else construct_times(args.rig)
    print("timing single env ...", file=sys.stderr)
    single = single_rate(args.rig, args.steps)
    print("timing native vector env ...", file=sys.stderr)
    vec_steps = max(10, args.steps // 8)
    native = vector_rate(args.rig, args.num_envs, vec_steps, "vector_entry_point", num_workers=args.num_workers)
    print("timing native vector env, in-process ...", file=sys.stderr)
    native_1 = (native if args.num_workers == 1 else
                vector_rate(args.rig, args.num_envs, vec_steps, "vector_entry_point", num_workers=1))
    print("per-step times of the native vector env ...", file=sys.stderr)
    step_ms = vector_step_ms(args.rig, args.num_envs, args.num_workers)
    print("timing SyncVectorEnv ...", file=sys.stderr)
    sync = vector_rate(args.rig, args.num_envs, max(3, vec_steps // 4), "sync", repeats=3)
    out = {
        "env_steps_per_s": single,
        "vector_env_steps_per_s": native,
        "vector_env_steps_per_s_in_process": native_1,
        "num_workers": args.num_workers,
        "vector_env_step_ms": step_ms,
        "sync_vector_env_steps_per_s": sync,
        "ratio_native_vs_sync": native / sync,
        "num_envs": args.num_envs,
        "samples_per_step": 500,
        "construct_s": construct,
        **new_unit,
        "rig": args.rig,
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:30s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
