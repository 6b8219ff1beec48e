"""Train an SB3 agent (PPO, A2C or DQN) on ``amb_env/AMBPump-v0``.

Usage::

    python scripts/train_agent.py --algo ppo --rig A --timesteps 200000 --seed 0 --n-envs 16
        --out runs/ppo_A [--tensorboard] [--resume] [--eval-episodes 40] [--gamma 0.0]

Training runs on the native vector env (``vectorization_mode="vector_entry_point"``) through
:class:`agents.sb3_agents.GymnasiumVecEnv`, first reset with the training seed
``agents.episodes.train_seed(seed, 0)`` (sub-env ``i`` gets ``+ i``; later episodes continue
each sub-env's generator, all in the training range). The default discount is 0: the
diagnosis does not change the plant, so each block is a contextual-bandit decision.

Outputs in ``--out``: ``checkpoints/model_<steps>_steps.zip`` (every ``--checkpoint-every``
steps), ``model.zip`` (final SB3 model), ``<algo>.agent`` (for ``benchmark_detectors.py
--agents``), ``eval.json`` (metrics on the held-out evaluation episodes of ``--eval-seed``,
never a training seed, with always-reference alongside) and TensorBoard logs with
``--tensorboard``. ``--resume`` continues from the newest checkpoint up to ``--timesteps``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback  # noqa: E402

from agents import AlwaysReference  # noqa: E402
from agents.benchmark import env_kwargs_for, records, score  # noqa: E402
from agents.episodes import get_env, train_seed  # noqa: E402
from agents.report import public  # noqa: E402
from agents.sb3_agents import SB3Agent, algo_class, make_native_vec_env  # noqa: E402
from amb_env._io import atomic_write_text  # noqa: E402


class TqdmCallback(BaseCallback):
    """Progress bar on stderr over the total timesteps."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total
        self.bar: Any | None = None  # tqdm (untyped), from the start of training

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.total, initial=self.num_timesteps, file=sys.stderr, unit="step")

    def _on_step(self) -> bool:
        if self.bar is not None:
            self.bar.update(self.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


class TimeBudgetCallback(BaseCallback):
    """Stop training after ``minutes`` of wall time (0 = no limit)."""

    def __init__(self, minutes: float) -> None:
        super().__init__()
        self.limit = minutes * 60.0
        self.t0 = time.perf_counter()

    def _on_step(self) -> bool:
        return not (self.limit > 0 and time.perf_counter() - self.t0 > self.limit)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", required=True, choices=("ppo", "a2c", "dqn"))
    ap.add_argument("--rig", default="A", choices=("A", "B"))
    ap.add_argument("--timesteps", type=int, default=200_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-envs", type=int, default=16)
    ap.add_argument("--out", required=True)
    ap.add_argument("--tensorboard", action="store_true")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--gamma", type=float, default=0.0)
    ap.add_argument("--episode-blocks", type=int, default=None)
    ap.add_argument("--env-kwargs", type=json.loads, default=None, help="extra gym.make kwargs as JSON")
    ap.add_argument("--checkpoint-every", type=int, default=50_000)
    ap.add_argument("--eval-episodes", type=int, default=40)
    ap.add_argument("--eval-seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--time-budget-min", type=float, default=0.0, help="stop training after this wall time")
    ap.add_argument("--torch-threads", type=int, default=1)
    return ap.parse_args(argv)


def latest_checkpoint(out: Path) -> Path | None:
    """Newest ``checkpoints/model_<n>_steps.zip`` in ``out``."""
    found = [(int(m.group(1)), p) for p in (out / "checkpoints").glob("model_*_steps.zip")
             if (m := re.match(r"model_(\d+)_steps", p.stem))]
    return max(found)[1] if found else None


def make_model(a: argparse.Namespace, venv, out: Path):
    cls = algo_class(a.algo)
    tb = str(out / "tb") if a.tensorboard else None
    ckpt = latest_checkpoint(out) if a.resume else None
    if ckpt is not None:
        print(f"resuming from {ckpt}", file=sys.stderr)
        return cls.load(ckpt, env=venv, device="cpu", tensorboard_log=tb)
    kw: dict = {"gamma": a.gamma, "seed": a.seed, "device": "cpu", "tensorboard_log": tb, "verbose": 0}
    if a.algo == "ppo":
        kw.update(n_steps=max(2048 // a.n_envs, 8), batch_size=256, n_epochs=10, learning_rate=3e-4)
    elif a.algo == "dqn":
        kw.update(learning_starts=1000, buffer_size=100_000, exploration_fraction=0.3, train_freq=4)
    return cls("MultiInputPolicy", venv, **kw)


def evaluate(a: argparse.Namespace, agent: SB3Agent, env_kw: dict) -> dict:
    """Held-out evaluation (seed set ``--eval-seed``), with the always-reference floor."""
    sweep = {"out_dir": Path(a.out) / "eval_cache", "executor": "local", "workers": a.workers, "progress": True}
    batch = records(env_kw, a.eval_episodes, a.eval_seed, False, sweep)
    space = get_env(env_kw).observation_space
    floor = AlwaysReference("always_reference", space)
    return public({"detectors": score({agent.name: agent, "always_reference": floor}, batch, space)})


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    import torch

    torch.set_num_threads(a.torch_threads)
    env_kw = env_kwargs_for(a.rig, a.episode_blocks, a.env_kwargs)
    venv = make_native_vec_env(env_kw, a.n_envs, train_seed(a.seed, 0))
    model = make_model(a, venv, out)
    remaining = max(a.timesteps - model.num_timesteps, 0)
    ckpt = CheckpointCallback(max(a.checkpoint_every // a.n_envs, 1), str(out / "checkpoints"), "model")
    t0 = time.perf_counter()
    callbacks = [TqdmCallback(a.timesteps), ckpt, TimeBudgetCallback(a.time_budget_min)]
    model.learn(remaining, callback=callbacks, reset_num_timesteps=not a.resume, tb_log_name=a.algo)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    agent = SB3Agent(a.algo, model, a.algo)
    agent.save(out / f"{a.algo}.agent")
    venv.close()
    res = evaluate(a, agent, env_kw)
    res.update(algo=a.algo, rig=a.rig, timesteps=int(model.num_timesteps), train_wall_time_s=wall,
               steps_per_s=remaining / max(wall, 1e-9), seed=a.seed, eval_seed=a.eval_seed, env_kwargs=env_kw)
    atomic_write_text(out / "eval.json", json.dumps(res, indent=1) + "\n")
    m = res["detectors"][a.algo]
    print(json.dumps({"algo": a.algo, "timesteps": res["timesteps"], "train_wall_time_s": round(wall, 1),
                      "accuracy": m["accuracy"], "macro_f1": m["macro_f1"],
                      "always_reference_accuracy": res["detectors"]["always_reference"]["accuracy"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
