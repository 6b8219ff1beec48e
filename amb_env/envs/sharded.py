"""Native vector environment sharded over processes (``num_workers`` > 1).

``gym.make_vec("amb_env/AMBPump-v0", num_envs=N, vectorization_mode="vector_entry_point",
num_workers=W)`` splits the ``N`` sub-environments into ``W`` contiguous shards, each an
:class:`~amb_env.envs.vector.AMBPumpVectorEnv` (one batched simulation per shard and
step). Shard 0 runs in the calling process, shards 1 .. W-1 in worker processes.
Sub-environment ``i`` still gets seed ``s + i`` and gives exactly the trajectory of a
single ``AMBPump-v0`` reset with ``s + i``; the result does not depend on ``W``.

Workers run ahead. The diagnosis (the action) only sets the reward: it never acts on
the plant. So a worker does not wait for the actions: after a reset it simulates up to
``depth`` blocks ahead of the caller (:meth:`AMBPumpVectorEnv.advance`), and each
``step`` of the caller grants it one block more (a ``"credit"``). The caller computes the
workers' rewards from the actions and the ground truth of their previous blocks. The
shards thus step in parallel without waiting on each other every block, and the worker
keeps simulating while the caller's policy chooses the next actions. Every answer
carries the reset count (``epoch``), so that blocks computed ahead before a ``reset``
are dropped.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from amb_env.envs.config import integer
from amb_env.envs.process import exit_with_parent
from amb_env.envs.scoring import add_diagnosis, check_actions, check_open, diagnosis_reward
from amb_env.envs.vector import AMBPumpVectorEnv


def _worker(conn, num_envs: int, kwargs: dict, depth: int) -> None:
    """Serve one shard (protocol in the module docstring).

    Commands in: ``("reset", payload)``, ``("credit", None)``, ``("close", None)``.
    Answers out: ``(status, epoch, value)`` with status ``"ok"`` or ``"error"``.
    """
    try:
        exit_with_parent()  # a forked worker holds both pipe ends: it would outlive a kill -9
        env = AMBPumpVectorEnv(num_envs=num_envs, **kwargs)
        conn.send(("ok", 0, (env.single_observation_space, env.single_action_space)))
    except Exception as exc:  # construction errors (bad kwargs) go to the parent as they are
        conn.send(("error", 0, (exc, traceback.format_exc())))
        conn.close()
        return
    epoch, budget = 0, 0  # budget: blocks the parent has room for
    while True:
        if budget > 0 and not conn.poll():
            try:
                conn.send(("ok", epoch, env.advance()))
            except Exception as exc:
                conn.send(("error", epoch, (exc, traceback.format_exc())))
                budget = 0
                continue
            budget -= 1
            continue
        try:
            name, payload = conn.recv()
        except (EOFError, OSError):  # the parent went away: stop quietly
            break
        if name == "credit":
            budget += 1
        elif name == "reset":
            epoch = payload.pop("epoch")
            try:
                conn.send(("ok", epoch, env.reset(**payload)))
                budget = depth
            except Exception as exc:
                conn.send(("error", epoch, (exc, traceback.format_exc())))
                budget = 0
        elif name == "close":
            env.close()
            conn.send(("ok", epoch, None))
            break
    conn.close()


def shard_sizes(num_envs: int, num_workers: int) -> list[int]:
    """Contiguous shard sizes, as equal as possible, largest first."""
    base, extra = divmod(num_envs, num_workers)
    return [base + (1 if w < extra else 0) for w in range(num_workers)]


class ShardedVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` pump episodes in ``num_workers`` processes (see module docstring).

    Parameters
    ----------
    num_envs : int
        Total number of sub-environments.
    num_workers : int
        Shards (at most ``num_envs``): this process plus ``num_workers - 1`` worker
        processes; one per core is the useful maximum.
    depth : int
        Blocks a worker may compute ahead of the caller (>= 1).
    **kwargs
        The environment's kwargs (:class:`~amb_env.envs.config.EnvConfig`).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int, num_workers: int, depth: int = 2, **kwargs: Any) -> None:
        num_envs = integer("num_envs", num_envs, 1)
        num_workers = integer("num_workers", num_workers, 1, num_envs)
        depth = integer("depth", depth, 1)
        kwargs.pop("render_mode", None)
        self.num_envs, self.depth = num_envs, depth
        self.sizes = shard_sizes(self.num_envs, num_workers)
        self.offsets = np.cumsum([0, *self.sizes])
        # fork where there is one (as Gymnasium's AsyncVectorEnv): spawn would re-import the
        # user's main module, which breaks scripts without a ``__main__`` guard
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context("spawn")
        self._conns, self._procs = [], []
        for size in self.sizes[1:]:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, size, kwargs, depth), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        self._closed, self._epoch = False, 0
        self._truth: list[dict | None] = [None] * len(self._conns)  # workers' last ground truth
        try:  # shard 0, here, built while the workers build theirs
            self._local = AMBPumpVectorEnv(num_envs=self.sizes[0], **kwargs)
        except Exception:
            self.close(terminate=True)
            raise
        self._gather()
        self.single_observation_space = self._local.single_observation_space
        self.single_action_space = self._local.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def _gather(self) -> list:
        """Receive one answer of the current epoch per worker (older ones, computed ahead
        before a reset, are dropped); re-raise the first worker error here."""
        answers = []
        for conn in self._conns:
            status, epoch, value = conn.recv()
            while epoch != self._epoch:
                status, epoch, value = conn.recv()
            answers.append((status, value))
        for status, value in answers:
            if status == "error":
                exc, tb = value
                self.close(terminate=True)
                exc.add_note(f"raised in a worker of ShardedVectorEnv:\n{tb}")
                raise exc
        return [value for _, value in answers]

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        check_open(self, "reset", self._closed)
        if isinstance(seed, list | tuple):
            if len(seed) != self.num_envs:
                raise ValueError(f"reset: {len(seed)} seeds for num_envs = {self.num_envs}")
            seeds: list[int | None] = list(seed)
        else:
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        self._local.cfg.check_options(options)  # refuse bad options here, before any shard resets
        self._epoch += 1
        for w, conn in enumerate(self._conns, start=1):
            conn.send(("reset", dict(seed=seeds[self.offsets[w] : self.offsets[w + 1]], options=options,
                                     epoch=self._epoch)))
        parts = [self._local.reset(seed=seeds[: self.offsets[1]], options=options), *self._gather()]
        self._truth = [info for _, info in parts[1:]]
        return _concat_obs([p[0] for p in parts]), _concat_infos([p[1] for p in parts], self.sizes)

    def step(self, actions):
        check_open(self, "step", self._closed)
        truths = [t for t in self._truth if t is not None]
        if len(truths) < len(self._truth):
            raise RuntimeError("ShardedVectorEnv.step before reset: call reset() first")
        a = check_actions(actions, self.num_envs, self._local._n_actions)
        for conn in self._conns:  # room for one more block ahead
            conn.send(("credit", None))
        parts = [self._local.step(a[: self.offsets[1]])]
        for w, (obs, truncated, info) in enumerate(self._gather(), start=1):
            aw = a[self.offsets[w] : self.offsets[w + 1]]
            reward = diagnosis_reward(self._local.cfg, truths[w - 1], aw)
            self._truth[w - 1] = info
            add_diagnosis(info, aw)
            parts.append((obs, reward, np.zeros(aw.size, bool), truncated, info))
        obs = _concat_obs([p[0] for p in parts])
        reward, terminated, truncated = (np.concatenate([p[k] for p in parts]) for k in (1, 2, 3))
        return obs, reward, terminated, truncated, _concat_infos([p[4] for p in parts], self.sizes)

    def close(self, terminate: bool = False, **kwargs: Any) -> None:
        """Stop the workers (politely, unless ``terminate``)."""
        if getattr(self, "_closed", True):
            return
        self._closed = self.closed = True
        if getattr(self, "_local", None) is not None:
            self._local.close()
        for conn, proc in zip(self._conns, self._procs, strict=True):
            if not terminate and proc.is_alive():
                try:
                    conn.send(("close", None))
                    while conn.recv()[2] is not None:  # drop blocks computed ahead
                        pass
                except (BrokenPipeError, EOFError, OSError):
                    pass
            conn.close()
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()

    def __del__(self) -> None:
        self.close(terminate=True)


def _concat_obs(parts: list):
    if isinstance(parts[0], dict):
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return np.concatenate(parts)


def _concat_infos(parts: list[dict], sizes: list[int]) -> dict:
    """Merge per-shard vector infos; a key missing in a shard is masked off there."""
    keys = list(dict.fromkeys(k for p in parts for k in p))
    out = {}
    for k in keys:
        like = next(p[k] for p in parts if k in p)
        out[k] = np.concatenate([p[k] if k in p else _blank(like, n) for p, n in zip(parts, sizes, strict=True)])
    return out


def _blank(like: np.ndarray, n: int) -> np.ndarray:
    if like.dtype == bool:
        return np.zeros(n, bool)
    if like.dtype == object:
        return np.empty(n, object)
    return np.zeros(n, like.dtype)
