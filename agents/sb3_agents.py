"""Stable-Baselines3 agents (PPO, A2C, DQN) and a VecEnv adapter for the native vector env.

:class:`GymnasiumVecEnv` exposes a Gymnasium ``VectorEnv`` with ``SAME_STEP`` autoreset (as
``gym.make_vec("amb_env/AMBPump-v0", vectorization_mode="vector_entry_point")``) as an SB3
``VecEnv``: the final observation of a finished episode goes to
``infos[i]["terminal_observation"]`` and ``TimeLimit.truncated`` marks truncation, exactly
what SB3's own ``DummyVecEnv`` produces.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from agents.base import Agent
from agents.episodes import ENV_ID
from agents.sb3_files import load_sb3_model, sb3_state

ALGOS = ("ppo", "a2c", "dqn")


def algo_class(algo: str):
    """The SB3 class of ``"ppo" | "a2c" | "dqn"``."""
    import stable_baselines3 as sb3

    if algo not in ALGOS:
        raise ValueError(f"algo = {algo!r}: allowed values are {ALGOS}")
    return {"ppo": sb3.PPO, "a2c": sb3.A2C, "dqn": sb3.DQN}[algo]


class GymnasiumVecEnv(VecEnv):
    """SB3 ``VecEnv`` view of a Gymnasium ``VectorEnv`` with SAME_STEP autoreset.

    Parameters
    ----------
    venv : gymnasium.vector.VectorEnv
    seed : int, optional
        Seed of the first reset (sub-env ``i`` gets ``seed + i``).
    """

    def __init__(self, venv, seed: int | None = None) -> None:
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._seed = seed
        self._actions: np.ndarray | None = None

    def reset(self):
        obs, _ = self.venv.reset(seed=self._seed)
        self._seed = None
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs)

    def step_wait(self):
        obs, rew, term, trunc, infos = self.venv.step(self._actions)
        dones = np.logical_or(term, trunc)
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        final = infos.get("final_obs")
        for i in np.flatnonzero(dones):
            out[i]["terminal_observation"] = final[i]
            out[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
        return obs, np.asarray(rew, np.float32), dones, out

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self.venv, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        return [getattr(self.venv, method_name)(*args, **kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))


def make_native_vec_env(env_kwargs: dict, n_envs: int, seed: int) -> GymnasiumVecEnv:
    """The native vector env of ``env_kwargs`` as an SB3 VecEnv, first reset with ``seed``."""
    import gymnasium as gym

    import amb_env  # noqa: F401

    venv = gym.make_vec(ENV_ID, num_envs=n_envs, vectorization_mode="vector_entry_point", **env_kwargs)
    return GymnasiumVecEnv(venv, seed=seed)


class SB3Agent(Agent):
    """An SB3 model behind the common agent interface (save/load, space check).

    Parameters
    ----------
    name : str
    model : stable_baselines3 algorithm
    algo : {"ppo", "a2c", "dqn"}
    """

    def __init__(self, name: str, model, algo: str) -> None:
        super().__init__(name, model.observation_space)
        self.model, self.algo = model, algo
        self.kind = f"sb3_{algo}"

    def _act(self, obs, state):
        act, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(act).reshape(-1), state

    def _state_dict(self):
        return sb3_state(self.model, self.algo)

    def _load_state(self, s):
        """State of an agent file: SB3's zip loaded with every pickled entry replaced (:mod:`agents.sb3_files`)."""
        self._set_algo(s["algo"])
        self.model = load_sb3_model(algo_class(self.algo), s)

    def _load_legacy_state(self, s):
        """State of a format-1 pickle file (trusted): SB3's zip loaded as SB3 does, unpickling its entries."""
        self._set_algo(s["algo"])
        self.model = algo_class(self.algo).load(io.BytesIO(s["zip"]), device="cpu")

    def _set_algo(self, algo: str) -> None:
        if algo not in ALGOS:
            raise ValueError(f"algo = {algo!r}: allowed values are {ALGOS}")
        self.algo = algo
        self.kind = f"sb3_{algo}"
