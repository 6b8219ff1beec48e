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
from amb_env.envs.costs import UNKNOWN_ACTION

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
        extra = f", {UNKNOWN_ACTION} unknown" if int(space.n) > UNKNOWN_ACTION else ""
        raise ValueError(f"action = {_describe(action)}: must be an integer in {space} "
                         f"({_MEANING}{extra}); not a bool, float, str or list")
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


def check_actions(actions: object, num_envs: int, n_actions: int = len(FAULT_STATES)) -> np.ndarray:
    """The vector envs' diagnoses as an int64 array of shape (num_envs,), each in
    ``0..n_actions - 1`` (4 actions, or 5 with ``unknown_action=True``).

    Raises
    ------
    ValueError
        Not an integer array of that shape (bools, floats, strings), or an element out of
        range (named by its index).
    """
    a = _int_array(actions)
    meaning = _MEANING + (f", {UNKNOWN_ACTION} unknown" if n_actions > UNKNOWN_ACTION else "")
    if a is None or a.shape != (num_envs,):
        raise ValueError(f"actions = {_describe(actions)}: must be an integer array of shape ({num_envs},), "
                         f"the action space MultiDiscrete([{n_actions}] * {num_envs}), one diagnosis per "
                         f"sub-environment ({meaning})")
    bad = np.flatnonzero((a < 0) | (a >= n_actions))
    if bad.size:
        raise ValueError(f"actions[{bad[0]}] = {a[bad[0]]}: each must be in 0..{n_actions - 1}, "
                         f"the single action space Discrete({n_actions}) ({meaning})")
    return a


def diagnosis_reward(cfg: EnvConfig, truth: dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
    """Reward of the diagnoses ``actions`` of the blocks whose ground truth is ``truth``
    (``state`` or ``state_index``, and ``time_since_onset_s``): minus the cost."""
    state = truth["state_index"] if "state_index" in truth else truth["state"]
    return -cfg.costs.cost(state, actions, truth["time_since_onset_s"], cfg.novel_states)


def add_diagnosis(infos: dict, actions: np.ndarray) -> None:
    """The ``"diagnosis"`` info (and its mask) of a vector step."""
    infos["diagnosis"] = actions.copy()
    infos["_diagnosis"] = np.ones(actions.size, bool)
