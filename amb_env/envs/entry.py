"""Gymnasium's ``vector_entry_point`` of ``amb_env/AMBPump-v0``: one batch, or process shards."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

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
    """
    if not (isinstance(num_workers, int) and 1 <= num_workers <= max(1, int(num_envs))):
        raise ValueError(f"num_workers = {num_workers!r}: must be an int in 1..num_envs ({num_envs})")
    if num_workers == 1:
        return AMBPumpVectorEnv(num_envs=num_envs, **kwargs)
    return ShardedVectorEnv(num_envs=int(num_envs), num_workers=num_workers, **kwargs)
