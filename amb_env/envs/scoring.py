"""Actions and scoring of diagnoses, shared by the single, the in-process vector and the
sharded vector environments.

Valid actions are integers, never bools, floats or strings: a Python or numpy integer
scalar or a 0-d integer array for ``Discrete``; an integer array (or a list/tuple of
integers) of the space's shape for ``MultiDiscrete`` and for the vector envs' batch of
diagnoses. Anything else raises ``ValueError`` naming the action space.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from amb_env.channels import FAULT_STATES
from amb_env.envs.config import EnvConfig, is_int

_MEANING = ", ".join(f"{k} {s}" for k, s in enumerate(FAULT_STATES))


def _describe(value: object) -> str:
    kind = type(value).__name__
    if isinstance(value, np.ndarray):
        kind = f"ndarray of dtype {value.dtype}, shape {value.shape}"
    text = repr(value)
    return f"{text if len(text) <= 80 else text[:77] + '...'} ({kind})"


def check_action(action: Any, space: spaces.Space) -> int | np.ndarray:
    """A single env's action checked against its ``Discrete`` or ``MultiDiscrete`` space.

    Returns
    -------
    int or ndarray
        The diagnosis (``Discrete``), or the int64 vector (``MultiDiscrete``).
    """
    if isinstance(space, spaces.Discrete):
        scalar = is_int(action) or (isinstance(action, np.ndarray) and action.shape == ()
                                    and action.dtype.kind in "iu")
        if scalar and 0 <= int(action) - int(space.start) < int(space.n):
            return int(action)
        raise ValueError(f"action = {_describe(action)}: must be an integer in {space} "
                         f"({_MEANING}); not a bool, float, str or list")
    if not isinstance(space, spaces.MultiDiscrete):
        raise TypeError(f"check_action: unsupported action space {space}")
    a = _int_array(action)
    if a is None or a.shape != space.shape or np.any(a < 0) or np.any(a >= space.nvec):
        raise ValueError(f"action = {_describe(action)}: must be an integer vector in {space} "
                         f"(0 <= action < {space.nvec.tolist()}); not bools or floats")
    return a


def _int_array(value: object) -> np.ndarray | None:
    """``value`` as an int64 array if it is an integer array or a list/tuple of integers."""
    if isinstance(value, list | tuple):
        return np.array(value, dtype=np.int64) if all(is_int(v) for v in value) else None
    if isinstance(value, np.ndarray) and value.dtype.kind in "iu":
        return value.astype(np.int64, copy=False)
    return None


def check_open(env: object, what: str, closed: bool) -> None:
    """Raise ``RuntimeError`` for ``env.<what>()`` on a closed environment."""
    if closed:
        vector = hasattr(env, "num_envs")
        raise RuntimeError(f"{type(env).__name__}.{what} after close(): a closed {'vector ' if vector else ''}"
                           f"environment cannot be used again; make a new one with "
                           f"{'gym.make_vec' if vector else 'gym.make'}")


def check_actions(actions: object, num_envs: int) -> np.ndarray:
    """The vector envs' diagnoses as an int64 array of shape (num_envs,), each in 0..3.

    Raises
    ------
    ValueError
        Not an integer array of that shape (bools, floats, strings), or an element out of
        range (named by its index).
    """
    a = _int_array(actions)
    if a is None or a.shape != (num_envs,):
        raise ValueError(f"actions = {_describe(actions)}: must be an integer array of shape ({num_envs},), "
                         f"the action space MultiDiscrete([{len(FAULT_STATES)}] * {num_envs}), one diagnosis per "
                         f"sub-environment ({_MEANING})")
    bad = np.flatnonzero((a < 0) | (a >= len(FAULT_STATES)))
    if bad.size:
        raise ValueError(f"actions[{bad[0]}] = {a[bad[0]]}: each must be in 0..{len(FAULT_STATES) - 1}, "
                         f"the single action space Discrete({len(FAULT_STATES)}) ({_MEANING})")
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
