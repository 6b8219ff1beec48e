"""Common agent interface: SB3-style ``predict``, observation-space checks, save/load."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.agent_file import FORMAT_VERSION, UnsafeAgentFileError, read_agent_file, read_pickle_agent, write_agent_file

__all__ = ["FORMAT_VERSION", "Agent", "IncompatibleSpaceError", "UnsafeAgentFileError", "as_batch", "read_saved",
           "signature_diff", "space_signature"]


class IncompatibleSpaceError(ValueError):
    """An agent was asked to act on an observation space it was not built for."""


def space_signature(space: spaces.Space) -> dict[str, Any]:
    """JSON-able description of an observation space (keys, shapes, dtypes, bounds)."""
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": {k: space_signature(v) for k, v in space.spaces.items()}}
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
                "low": float(np.min(space.low)), "high": float(np.max(space.high))}
    return {"type": type(space).__name__, "repr": repr(space)}


def signature_diff(want: dict, have: dict, path: str = "obs") -> list[str]:
    """Human-readable differences between two :func:`space_signature` results."""
    if want.get("type") != have.get("type"):
        return [f"{path}: {want.get('type')} expected, environment has {have.get('type')}"]
    if want["type"] != "Dict":
        return [f"{path}.{k}: {want.get(k)!r} expected, environment has {have.get(k)!r}"
                for k in sorted(set(want) | set(have)) if want.get(k) != have.get(k)]
    out = []
    for k in sorted(set(want["spaces"]) | set(have["spaces"])):
        if k not in have["spaces"]:
            out.append(f"{path}[{k!r}]: missing from the environment")
        elif k not in want["spaces"]:
            out.append(f"{path}[{k!r}]: not known to the agent")
        else:
            out += signature_diff(want["spaces"][k], have["spaces"][k], f"{path}[{k!r}]")
    return out


def as_batch(obs: Any) -> tuple[Any, bool]:
    """Batch a single observation; return (batched obs, was_single)."""
    if isinstance(obs, dict):
        first = next(iter(obs.values()))
        single = np.ndim(first) == 1
        return ({k: np.atleast_2d(np.asarray(v)) for k, v in obs.items()} if single
                else {k: np.asarray(v) for k, v in obs.items()}), single
    a = np.asarray(obs)
    return np.atleast_2d(a), a.ndim == 1


class Agent:
    """Base of all agents: ``predict`` on single or batched observations.

    Subclasses implement :meth:`_act` (batched obs → actions, state) and may override
    :meth:`_state_dict` / :meth:`_load_state` for persistence.

    Parameters
    ----------
    name : str
        Display name (benchmark key).
    observation_space : gymnasium.spaces.Space
        The space the agent was built for; :meth:`check_space` compares against it.
    """

    kind = "agent"
    #: Observation entries the agent needs (Dict spaces); empty = the whole space must match.
    needs: tuple[str, ...] = ()
    #: Environment-code fingerprint an agent read by :func:`agents.load_agent` was saved with
    #: (set there only; no default).
    env_code: str | None

    def __init__(self, name: str, observation_space: spaces.Space | dict) -> None:
        self.name = name
        self.signature = (observation_space if isinstance(observation_space, dict)
                          else space_signature(observation_space))
        #: Optional heads (:mod:`agents.heads`): ``"unknown"`` (an unknown score and its
        #: threshold) and ``"severity"`` (estimate and 90 % interval), set by
        #: :func:`agents.open_set.fit_heads`; saved with the agent.
        self.heads: dict[str, Any] = {}

    # -- acting ----------------------------------------------------------------------
    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True, details: bool = False) -> Any:
        """Diagnose single or batched observations.

        Parameters
        ----------
        observation : dict or ndarray
            One observation or a batch (leading dimension).
        state : optional
            Agent memory returned by the previous call (``None`` at the start).
        episode_start : array_like of bool, optional
            True where a new episode starts (memory is cleared there).
        deterministic : bool
            Baselines are always deterministic.
        details : bool
            Also return the heads' outputs (:meth:`details`) as a third element.

        Returns
        -------
        action : ndarray of int, shape (n,), or int for a single observation
        state : Any
        details : dict of ndarray, only with ``details=True``
        """
        obs, single = as_batch(observation)
        n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
        if episode_start is not None and state is not None:
            state = self._clear_state(state, np.asarray(episode_start, bool).reshape(n))
        act, state = self._act(obs, state)
        act = np.asarray(act, np.int64).reshape(n)
        if not details:
            return (act[0] if single else act), state
        info = self.details(obs, act)
        if single:
            info = {k: v[0] for k, v in info.items()}
        return (act[0] if single else act), state, info

    def details(self, obs: dict[str, np.ndarray], diagnosis: np.ndarray) -> dict[str, np.ndarray]:
        """The heads' outputs for batched ``obs`` diagnosed ``diagnosis`` (n,).

        Returns
        -------
        dict
            With an ``"unknown"`` head: ``unknown_score`` (float) and ``unknown`` (bool: score
            above the threshold chosen on training data). With a ``"severity"`` head:
            ``severity``, ``severity_low``, ``severity_high`` [-] of the diagnosed fault
            (its 90 % interval; NaN for a ``reference`` diagnosis). Empty without heads.
        """
        out: dict[str, np.ndarray] = {}
        if "unknown" in self.heads:
            out["unknown_score"] = self.heads["unknown"].score(obs)
            out["unknown"] = out["unknown_score"] > self.heads["unknown"].threshold
        if "severity" in self.heads:
            out["severity"], out["severity_low"], out["severity_high"] = self.heads["severity"].interval(
                obs, diagnosis)
        return out

    def _act(self, obs: Any, state: Any) -> tuple[np.ndarray, Any]:
        raise NotImplementedError

    def _clear_state(self, state: Any, starts: np.ndarray) -> Any:
        return state

    # -- spaces ----------------------------------------------------------------------
    def check_space(self, observation_space: spaces.Space | dict) -> None:
        """Raise :class:`IncompatibleSpaceError` unless the agent can act on this space."""
        have = (observation_space if isinstance(observation_space, dict)
                else space_signature(observation_space))
        want = self.signature
        if self.needs and want.get("type") == "Dict" and have.get("type") == "Dict":
            want = {"type": "Dict", "spaces": {k: want["spaces"][k] for k in self.needs}}
            have = {"type": "Dict", "spaces": {k: v for k, v in have["spaces"].items() if k in self.needs}}
        diff = signature_diff(want, have)
        if diff:
            raise IncompatibleSpaceError(
                f"agent {self.name!r} ({self.kind}) was built for another observation space "
                f"(an older or differently configured environment): " + "; ".join(diff)
                + ". Re-train or re-fit it on this environment.")

    # -- persistence -----------------------------------------------------------------
    def _state_dict(self) -> dict[str, Any]:
        """Parameters as arrays, bytes and JSON values (:func:`agents.agent_file.pack`)."""
        return {}

    def _load_state(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`_state_dict` (arrays and JSON values read from a file)."""

    def _load_legacy_state(self, state: dict[str, Any]) -> None:
        """State unpickled from a format-1 file (may hold the objects themselves)."""
        self._load_state(state)

    def save(self, path: str | Path) -> Path:
        """Save to ``path`` atomically in the pickle-free format of :mod:`agents.agent_file`."""
        from agents.sweep import env_code_fingerprint

        meta = {"kind": self.kind, "name": self.name, "observation_space": self.signature,
                "env_code": env_code_fingerprint()}
        state = self._state_dict()
        if self.heads:
            state["_heads"] = {k: h.state() for k, h in self.heads.items()}
        return write_agent_file(path, meta, state)


def read_saved(path: str | Path, trust_pickle: bool = False) -> tuple[dict, dict, bool]:
    """``(meta, state, legacy)`` of a file written by :meth:`Agent.save`.

    Parameters
    ----------
    path : path
    trust_pickle : bool
        Also read pickle files of format 1 (earlier versions; ``legacy`` is then True).
        Unpickling RUNS ARBITRARY CODE FROM THE FILE: only for files from a trusted source.

    Raises
    ------
    agents.agent_file.UnsafeAgentFileError
        A pickle without ``trust_pickle`` (or an object array, or a pickled member).
    agents.agent_file.AgentFileError
        Not a complete agent file.
    """
    try:
        meta, state = read_agent_file(path)
    except UnsafeAgentFileError:
        if not trust_pickle or Path(path).read_bytes().startswith(b"PK"):
            raise
        meta, state = read_pickle_agent(path)
        return meta, state, True
    return meta, state, False
