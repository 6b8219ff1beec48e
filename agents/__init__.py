"""Agents for ``amb_env/AMBPump-v0``: paper baselines, a supervised classifier, SB3 agents.

Every agent has SB3's ``predict(obs, state=None, episode_start=None, deterministic=True)``
for single or batched Dict observations, ``save(path)``, and is restored with
:func:`load_agent`, which refuses an incompatible observation space
(:class:`~agents.base.IncompatibleSpaceError`) and any file that would need code from it to
run (:class:`~agents.agent_file.UnsafeAgentFileError`; format: :mod:`agents.agent_file`).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from agents.agent_file import AgentFileError, UnsafeAgentFileError
from agents.base import Agent, IncompatibleSpaceError, read_saved, space_signature
from agents.baselines import AlwaysReference, ConfidenceInterval, MinimumResidual, NearestMean, stationary_mask
from agents.supervised import SupervisedClassifier, SupervisedMLP, episode_ids

KINDS: dict[str, type[Agent]] = {c.kind: c for c in (AlwaysReference, MinimumResidual, NearestMean,
                                                      ConfidenceInterval, SupervisedClassifier, SupervisedMLP)}
#: Kinds of :class:`agents.sb3_agents.SB3Agent` (one per algorithm of ``agents.sb3_agents.ALGOS``).
SB3_KINDS = ("sb3_ppo", "sb3_a2c", "sb3_dqn")
BASELINES = ("always_reference", "minimum_residual", "nearest_mean", "ci_multi_model",
             "ci_transfer_factor", "supervised")
#: Also fitted by :func:`fit_baselines` on request, not part of the benchmark.
EXTRA_BASELINES = ("supervised_mlp",)


def load_agent(path: str | Path, observation_space=None, trust_pickle: bool = False) -> Agent:
    """Load an agent saved with ``Agent.save`` (SB3 agents included); no code from the file runs.

    Parameters
    ----------
    path : path
    observation_space : gymnasium.spaces.Space, optional
        When given, raise :class:`IncompatibleSpaceError` unless the agent can act on it.
    trust_pickle : bool
        Also load the pickle files of earlier versions (format 1). Unpickling RUNS ARBITRARY
        CODE FROM THE FILE: only for files from a trusted source; save the agent again to
        convert it.

    Raises
    ------
    UnsafeAgentFileError
        The file would need code to run (a pickle without ``trust_pickle``, an object array).
    AgentFileError
        Not a complete agent file, or an unknown kind.
    IncompatibleSpaceError
        ``observation_space`` given and not the agent's.
    """
    meta, state, legacy = read_saved(path, trust_pickle)
    kind = meta["kind"]
    if kind in SB3_KINDS:
        from agents.sb3_agents import SB3Agent

        cls: type[Agent] = SB3Agent
    elif kind in KINDS:
        cls = KINDS[kind]
    else:
        raise AgentFileError(f"{path}: unknown agent kind {kind!r}; known: {sorted(KINDS) + list(SB3_KINDS)}. "
                             "This version has no code to load it: refused")
    agent = cls.__new__(cls)
    try:
        Agent.__init__(agent, str(meta["name"]), meta["observation_space"])
        if hasattr(cls, "_init_defaults"):
            cls._init_defaults(agent)
        (agent._load_legacy_state if legacy else agent._load_state)(state)
        if isinstance(state, dict) and state.get("_heads"):
            from agents.unknown_heads import head_from_state

            agent.heads = {str(k): head_from_state(v, agent) for k, v in state["_heads"].items()}
    except AgentFileError as e:  # raised by a state loader (SB3 zip), which does not know the path
        raise type(e)(f"{path}: {e}") from e
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise AgentFileError(f"{path}: malformed {kind} agent file ({type(e).__name__}: {e}); save it again") from e
    if observation_space is not None:
        agent.check_space(observation_space)
    from agents.sweep import env_code_fingerprint

    agent.env_code = meta.get("env_code")
    if agent.env_code not in (None, env_code_fingerprint()):
        warnings.warn(f"{path}: agent {agent.name!r} was saved with another version of the environment code "
                      f"({agent.env_code} != {env_code_fingerprint()}); the observation space matches but "
                      "feature values may differ", stacklevel=2)
    return agent


def fit_baselines(observation_space, obs: dict[str, np.ndarray], truth: dict[str, np.ndarray],
                  seed: int = 0, names: tuple[str, ...] = BASELINES) -> dict[str, Agent]:
    """Fit the baselines on training blocks (flat (n, ...) observations and truth).

    The confidence-interval and nearest-mean baselines are fitted on stationary blocks
    (:func:`~agents.baselines.stationary_mask`), the supervised classifiers on every block
    (``supervised`` chooses its model family on held-out whole training episodes).
    """
    stat = stationary_mask(truth)
    so = {k: v[stat] for k, v in obs.items()}
    sl = truth["state"][stat]
    counts = np.bincount(sl, minlength=4)
    if counts.min() == 0:
        raise ValueError(f"training set has no stationary blocks of some state (counts per state {counts.tolist()});"
                         " use more or longer training episodes")
    out: dict[str, Agent] = {}
    for name in names:
        if name == "always_reference":
            out[name] = AlwaysReference(name, observation_space)
        elif name == "minimum_residual":
            out[name] = MinimumResidual(name, observation_space)
        elif name == "nearest_mean":
            out[name] = NearestMean(name, observation_space).fit(so, sl)
        elif name.startswith("ci_"):
            out[name] = ConfidenceInterval(name, observation_space, key=name[3:]).fit(so, sl)
        elif name == "supervised":
            out[name] = SupervisedClassifier(name, observation_space, seed=seed).fit(
                obs, truth["state"], groups=episode_ids(truth["time_s"]))
        elif name == "supervised_mlp":
            out[name] = SupervisedMLP(name, observation_space, seed=seed).fit(obs, truth["state"])
        else:
            raise ValueError(f"unknown baseline {name!r}; allowed values are {BASELINES + EXTRA_BASELINES}")
    return out


__all__ = ["Agent", "AgentFileError", "AlwaysReference", "BASELINES", "ConfidenceInterval", "EXTRA_BASELINES",
           "IncompatibleSpaceError", "KINDS", "MinimumResidual", "NearestMean", "SupervisedClassifier", "SupervisedMLP",
           "UnsafeAgentFileError", "fit_baselines", "load_agent", "space_signature"]
