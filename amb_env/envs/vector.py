"""Native vector environment on the batched simulator (``vector_entry_point``).

``gym.make_vec("amb_env/AMBPump-v0", num_envs=N, vectorization_mode="vector_entry_point")``
steps ``N`` episodes in one :class:`~amb_env.envs.core.PumpBatch`: one BLAS-batched
simulation and one batched feature computation per step. Sub-environment ``i`` reset
with seed ``s + i`` gives exactly the trajectory of a single ``AMBPump-v0`` reset with
``s + i``. Autoreset is ``SAME_STEP``: a truncated sub-environment is reset inside
``step``, which returns the new episode's first observation; the last observation and
info of the finished episode are in ``infos["final_obs"]`` / ``infos["final_info"]``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from amb_env.channels import FAULT_STATES
from amb_env.envs.ambpump import start_episodes, truth_infos
from amb_env.envs.config import EnvConfig, integer
from amb_env.envs.core import PumpBatch
from amb_env.envs.features import FeatureMap
from amb_env.envs.process import tune_process
from amb_env.envs.resources import load_resources
from amb_env.envs.scoring import add_diagnosis, check_actions, check_open, diagnosis_reward

SIGNALS = ("u_test", "x", "i")  # the block's signals in a batch step (the rest is ground truth)


class AMBPumpVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` pump episodes simulated as one batch (see module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        kwargs.pop("render_mode", None)
        self.num_envs = integer("num_envs", num_envs, 1)
        self.cfg = EnvConfig.from_kwargs(kwargs)
        tune_process(self.cfg.blas_threads, self.cfg.malloc_tuning)
        res = load_resources(self.cfg)
        self._batch = PumpBatch(self.cfg, res.params, self.num_envs, test_block=res.test_block)
        self._features = FeatureMap(self.cfg, res.extractor, res.test_block, n_runs=self.num_envs)
        self._dict_space = self._features.space()
        self.single_observation_space = (spaces.flatten_space(self._dict_space) if self.cfg.flatten
                                         else self._dict_space)
        self._n_actions = len(FAULT_STATES) + int(self.cfg.unknown_action)
        self.single_action_space = spaces.Discrete(self._n_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._blocks = np.zeros(self.num_envs, dtype=np.int64)
        self._out: dict[str, np.ndarray] | None = None

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        check_open(self, "reset", self.closed)
        seeds = seed if isinstance(seed, list | tuple) else [None if seed is None else seed + i
                                                             for i in range(self.num_envs)]
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset: {len(seeds)} seeds for num_envs = {self.num_envs}")
        self._rngs = [seeding.np_random(s)[0] for s in seeds]
        runs = np.arange(self.num_envs)
        start_episodes(self._batch, self._features, runs, self._rngs, options)
        self._blocks[:] = 0
        out = self._batch.step()
        return self._observe(out)

    def step(self, actions):
        check_open(self, "step", self.closed)
        if self._out is None:
            raise RuntimeError("AMBPumpVectorEnv.step before reset: call reset() first")
        a = check_actions(actions, self.num_envs, self._n_actions)
        reward = diagnosis_reward(self.cfg, self._out, a)
        obs, truncated, infos = self.advance()
        add_diagnosis(infos, a)
        return obs, reward, np.zeros(self.num_envs, dtype=bool), truncated, infos

    def advance(self):
        """Advance every sub-environment one block, autoresetting finished episodes.

        The diagnosis never acts on the plant, so this is :meth:`step` without the action:
        ``(obs, truncated, infos)`` (no ``"diagnosis"`` info). A sharded vector env runs
        its workers ahead with it.
        """
        out = self._batch.step()
        self._blocks += 1
        done = self._blocks >= self.cfg.episode_blocks
        obs, infos = self._observe(out)
        if np.any(done):
            obs, infos = self._autoreset(np.flatnonzero(done), obs, infos)
        return obs, done.copy(), infos

    def _autoreset(self, runs: np.ndarray, obs, infos):
        final_obs = np.empty(self.num_envs, dtype=object)
        final_info = np.empty(self.num_envs, dtype=object)
        for r in runs:
            final_obs[r] = _index(obs, r)
            final_info[r] = {k: v[r] for k, v in infos.items() if not k.startswith("_")}
        start_episodes(self._batch, self._features, runs, [self._rngs[r] for r in runs], None)
        self._blocks[runs] = 0
        out = self._batch.step(runs)  # the new episodes' first block, these runs only
        new_obs, new_infos = self._observe(out, runs)
        obs = _assign(obs, new_obs, runs)
        for k, v in new_infos.items():
            if not k.startswith("_"):
                infos[k][runs] = v
        infos["final_obs"], infos["_final_obs"] = final_obs, np.isin(np.arange(self.num_envs), runs)
        infos["final_info"], infos["_final_info"] = final_info, infos["_final_obs"].copy()
        return obs, infos

    def _observe(self, out: dict[str, np.ndarray], runs: np.ndarray | None = None):
        """Observations and infos of the advanced runs (all, or ``runs`` in that order)."""
        feats = self._features.compute(out["u_test"], out["x"], out.get("i"), runs)
        sel = np.arange(self.num_envs) if runs is None else runs
        truth = {k: v for k, v in out.items() if k not in SIGNALS}  # the last blocks' ground truth
        if runs is None:
            self._out = truth
        elif self._out is None:  # runs are only given by the autoreset of step, after reset
            raise RuntimeError("AMBPumpVectorEnv: partial observation before reset: call reset() first")
        else:
            for k in self._out:
                self._out[k][runs] = truth[k]
        obs: dict[str, np.ndarray] | np.ndarray = feats
        if self.cfg.flatten:
            # spaces.flatten of a Dict of Boxes, for the whole batch at once
            obs = np.concatenate([feats[k].reshape(sel.size, -1) for k in self._dict_space.spaces], axis=1)
            obs = obs.astype(np.float32)
        # state names as object arrays: a fixed-width str array would truncate a longer
        # name written into it at an autoreset
        infos = truth_infos(out, self._blocks[sel])
        for k in list(infos):
            infos[f"_{k}"] = np.ones(sel.size, bool)
        return obs, infos


def _index(obs, r: int):
    return {k: v[r].copy() for k, v in obs.items()} if isinstance(obs, dict) else obs[r].copy()


def _assign(obs, new, runs: np.ndarray):
    if isinstance(obs, dict):
        for k in obs:
            obs[k][runs] = new[k]
        return obs
    obs[runs] = new
    return obs
