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
import zipfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts import _cli as cli  # noqa: E402

#: Options that change the trained model; recorded in ``train_options.json`` and compared on ``--resume``.
RESULT_OPTIONS = ("algo", "rig", "seed", "n_envs", "gamma", "episode_blocks", "env_kwargs")
MANIFEST = "train_options.json"


def _callbacks():
    """The callback classes (SB3 imported here, after the argument checks)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from amb_env._io import atomic_write_bytes

    class TqdmCallback(BaseCallback):
        """Progress bar on stderr over the total timesteps."""

        def __init__(self, total: int) -> None:
            super().__init__()
            self.total = total
            self.bar: Any = None  # tqdm, from the start of training

        def _on_training_start(self) -> None:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=self.num_timesteps, file=sys.stderr, unit="step")

        def _on_step(self) -> bool:
            self.bar.update(self.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    class TimeBudgetCallback(BaseCallback):
        """Stop training after ``minutes`` of wall time (0 = no limit)."""

        def __init__(self, minutes: float) -> None:
            super().__init__()
            self.limit = minutes * 60.0
            self.t0 = time.perf_counter()

        def _on_step(self) -> bool:
            return not (self.limit > 0 and time.perf_counter() - self.t0 > self.limit)

    class AtomicCheckpoint(BaseCallback):
        """``checkpoints/model_<steps>_steps.zip`` every ``every`` calls, written atomically."""

        def __init__(self, every: int, folder: Path) -> None:
            super().__init__()
            self.every, self.folder = every, folder

        def _on_step(self) -> bool:
            if self.n_calls % self.every == 0:
                import io

                buf = io.BytesIO()
                self.model.save(buf)
                atomic_write_bytes(self.folder / f"model_{self.num_timesteps}_steps.zip", buf.getvalue())
            return True

    return TqdmCallback, TimeBudgetCallback, AtomicCheckpoint


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = cli.parser(__doc__.split("\n\n")[0])
    ap.add_argument("--algo", required=True, choices=("ppo", "a2c", "dqn"))
    ap.add_argument("--rig", default="A", choices=("A", "B"))
    ap.add_argument("--timesteps", type=cli.positive_int, default=200_000)
    ap.add_argument("--seed", type=cli.seed_int, default=0)
    ap.add_argument("--n-envs", type=cli.int_range(1, 1024), default=16)
    ap.add_argument("--out", required=True, type=cli.writable_dir)
    ap.add_argument("--tensorboard", action="store_true")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--gamma", type=cli.finite_float(0.0, 1.0), default=0.0)
    ap.add_argument("--episode-blocks", type=cli.positive_int, default=None)
    ap.add_argument("--env-kwargs", type=cli.json_object, default=None, help="extra gym.make kwargs as JSON")
    ap.add_argument("--checkpoint-every", type=cli.positive_int, default=50_000)
    ap.add_argument("--eval-episodes", type=cli.positive_int, default=40)
    ap.add_argument("--eval-seed", type=cli.seed_int, default=0)
    ap.add_argument("--workers", type=cli.nonneg_int, default=2)
    ap.add_argument("--time-budget-min", type=cli.finite_float(0.0, unit="min"), default=0.0,
                    help="stop training after this wall time (0: no limit)")
    ap.add_argument("--torch-threads", type=cli.int_range(1, 256), default=1)
    return ap.parse_args(argv)


def options(a: argparse.Namespace) -> dict:
    """The options that change the trained model (:data:`RESULT_OPTIONS`)."""
    return {k: getattr(a, k) for k in RESULT_OPTIONS}


def checkpoints(out: Path) -> list[Path]:
    """``checkpoints/model_<n>_steps.zip`` in ``out``, newest first."""
    found = [(int(m.group(1)), p) for p in (out / "checkpoints").glob("model_*_steps.zip")
             if (m := re.match(r"model_(\d+)_steps", p.stem))]
    return [p for _, p in sorted(found, reverse=True)]


def _intact(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as z:
            return z.testzip() is None
    except (OSError, zipfile.BadZipFile):
        return False


def check_resume(a: argparse.Namespace) -> list[Path]:
    """Checkpoints a ``--resume`` may continue from (intact ones, newest first).

    Refuses (:class:`scripts._cli.CliError`) checkpoints of a run with other :data:`RESULT_OPTIONS`
    or without a record of its options; a damaged checkpoint is skipped with a warning.
    Without ``--resume`` an ``--out`` holding checkpoints is refused (they would mix).
    """
    found = checkpoints(a.out)
    if not found:
        return []
    if not a.resume:
        raise cli.CliError("--out", a.out, f"holds checkpoints of an earlier run ({found[0].name})",
                       "give --resume to continue it, or a new --out")
    try:
        saved = json.loads((a.out / MANIFEST).read_text())
    except (OSError, ValueError):
        raise cli.CliError("--resume", a.out, f"no readable {MANIFEST} records the options of its checkpoints",
                       "start a new --out (without --resume)") from None
    for k, v in options(a).items():
        if saved.get(k) != v:
            raise cli.CliError(f"--{k.replace('_', '-')}", v, f"the checkpoints in {a.out} were trained with "
                           f"{saved.get(k)!r}", "give the same value to resume, or a new --out")
    intact = [p for p in found if _intact(p)]
    for p in sorted(set(found) - set(intact)):
        print(f"warning: checkpoint {p} is damaged; skipped", file=sys.stderr)
    return intact


def make_model(a: argparse.Namespace, venv, out: Path, ckpts: list[Path]):
    """A new model, or the newest loadable checkpoint of ``ckpts``."""
    from agents.sb3_agents import algo_class

    cls = algo_class(a.algo)
    tb = str(out / "tb") if a.tensorboard else None
    for ckpt in ckpts:
        try:
            model = cls.load(ckpt, env=venv, device="cpu", tensorboard_log=tb)
        except Exception as exc:  # noqa: BLE001 (a damaged file: fall back to an older one)
            print(f"warning: checkpoint {ckpt} cannot be loaded ({type(exc).__name__}: {exc}); skipped",
                  file=sys.stderr)
            continue
        print(f"resuming from {ckpt}", file=sys.stderr)
        return model
    kw: dict = {"gamma": a.gamma, "seed": a.seed, "device": "cpu", "tensorboard_log": tb, "verbose": 0}
    if a.algo == "ppo":
        kw.update(n_steps=max(2048 // a.n_envs, 8), batch_size=256, n_epochs=10, learning_rate=3e-4)
    elif a.algo == "dqn":
        kw.update(learning_starts=1000, buffer_size=100_000, exploration_fraction=0.3, train_freq=4)
    return cls("MultiInputPolicy", venv, **kw)


def evaluate(a: argparse.Namespace, agent, env_kw: dict) -> dict:
    """Held-out evaluation (seed set ``--eval-seed``), with the always-reference floor."""
    from agents import AlwaysReference
    from agents.benchmark import records, score
    from agents.episodes import get_env
    from agents.report import public

    sweep = {"out_dir": Path(a.out) / "eval_cache", "executor": "local", "workers": a.workers, "progress": True}
    batch = records(env_kw, a.eval_episodes, a.eval_seed, False, sweep)
    space = get_env(env_kw).observation_space
    floor = AlwaysReference("always_reference", space)
    return public({"detectors": score({agent.name: agent, "always_reference": floor}, batch, space)})


@cli.main_guard
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    ckpts = check_resume(a)
    import torch

    from agents.benchmark import env_kwargs_for
    from agents.episodes import train_seed
    from agents.sb3_agents import SB3Agent, make_native_vec_env
    from amb_env._io import atomic_write_bytes, atomic_write_text

    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / MANIFEST, json.dumps(options(a), indent=1) + "\n")
    torch.set_num_threads(a.torch_threads)
    env_kw = env_kwargs_for(a.rig, a.episode_blocks, a.env_kwargs)
    cli.check_env_kwargs(env_kw)
    venv = make_native_vec_env(env_kw, a.n_envs, train_seed(a.seed, 0))
    model = make_model(a, venv, out, ckpts)
    remaining = max(a.timesteps - model.num_timesteps, 0)
    Tqdm, Budget, Checkpoint = _callbacks()
    ckpt = Checkpoint(max(a.checkpoint_every // a.n_envs, 1), out / "checkpoints")
    t0 = time.perf_counter()
    callbacks = [Tqdm(a.timesteps), ckpt, Budget(a.time_budget_min)]
    model.learn(remaining, callback=callbacks, reset_num_timesteps=not a.resume, tb_log_name=a.algo)
    wall = time.perf_counter() - t0
    atomic_write_bytes(out / "model.zip", _zip(model))
    agent = SB3Agent(a.algo, model, a.algo)
    agent.save(out / f"{a.algo}.agent")
    venv.close()
    res = evaluate(a, agent, env_kw)
    res.update(algo=a.algo, rig=a.rig, timesteps=int(model.num_timesteps), train_wall_time_s=wall,
               steps_per_s=remaining / max(wall, 1e-9), seed=a.seed, eval_seed=a.eval_seed, env_kwargs=env_kw)
    atomic_write_text(out / "eval.json", json.dumps(res, indent=1, allow_nan=False) + "\n")
    m = res["detectors"][a.algo]
    print(json.dumps({"algo": a.algo, "timesteps": res["timesteps"], "train_wall_time_s": round(wall, 1),
                      "accuracy": m["accuracy"], "macro_f1": m["macro_f1"],
                      "always_reference_accuracy": res["detectors"]["always_reference"]["accuracy"]}))
    return 0


def _zip(model) -> bytes:
    import io

    buf = io.BytesIO()
    model.save(buf)
    return buf.getvalue()


if __name__ == "__main__":
    sys.exit(main())
