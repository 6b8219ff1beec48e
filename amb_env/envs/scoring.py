"""Scoring of diagnoses, shared by the in-process and the sharded vector environments."""

from __future__ import annotations

import numpy as np

from amb_env.channels import FAULT_STATES
from amb_env.envs.config import EnvConfig


def check_actions(actions, num_envs: int) -> np.ndarray:
    """The diagnoses as an int64 array of shape (num_envs,), each in 0..3."""
    a = np.asarray(actions, dtype=np.int64).reshape(num_envs)
    if np.any((a < 0) | (a >= len(FAULT_STATES))):
        raise ValueError(f"actions = {actions!r}: each must be in 0..{len(FAULT_STATES) - 1}")
    return a


def diagnosis_reward(cfg: EnvConfig, truth: dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
    """Reward of the diagnoses ``actions`` of the blocks whose ground truth is ``truth``
    (``state`` or ``state_index``, and ``time_since_onset_s``): minus the cost."""
    state = truth["state_index"] if "state_index" in truth else truth["state"]
    return -cfg.costs.cost(state, actions, truth["time_since_onset_s"])


def add_diagnosis(infos: dict, actions: np.ndarray) -> None:
    """The ``"diagnosis"`` info (and its mask) of a vector step."""
    infos["diagnosis"] = actions.copy()
    infos["_diagnosis"] = np.ones(actions.size, bool)
