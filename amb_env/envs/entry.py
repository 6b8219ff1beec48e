"""Gymnasium's ``vector_entry_point`` of ``amb_env/AMBPump-v0``: one batch, or process shards."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from amb_env.envs.config import integer
from amb_env.envs.sharded import ShardedVectorEnv
from amb_env.envs.vector import AMBPumpVectorEnv


def make_vector_env(num_envs: int = 1, num_workers: int = 1, **kwargs: Any) -> gym.vector.VectorEnv:
    """The ``vector_entry_point``: one in-process batch, or ``num_workers`` process shards.

    Parameters
    ----------
    num_envs : int
        Number of sub-environments.
    num_workers : int
        1 (default): one :class:`AMBPumpVectorEnv` in this process. ``W > 1``: a
        :class:`~amb_env.envs.sharded.ShardedVectorEnv` of ``W`` worker processes, each
        stepping its share of the batch on its own core (same trajectories).
    **kwargs
        The environment's kwargs.

    Raises
    ------
    ValueError
        ``num_envs`` not an integer >= 1 or ``num_workers`` not an integer in 1..num_envs
        (bools refused), or any bad environment kwarg.
    """
    num_envs = integer("num_envs", num_envs, 1)
    num_workers = integer("num_workers", num_workers, 1, num_envs)
    if num_workers == 1:
        return AMBPumpVectorEnv(num_envs=num_envs, **kwargs)
    return ShardedVectorEnv(num_envs=num_envs, num_workers=num_workers, **kwargs)
