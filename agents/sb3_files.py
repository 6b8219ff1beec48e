"""Stable-Baselines3 models in agent files: SB3's own zip, loaded without unpickling anything.

SB3's zip (``model.save``) holds the network weights as ``.pth`` members, which SB3 reads with
``torch.load(weights_only=True)`` (tensors and plain containers only), and a ``data`` JSON
whose non-JSON entries (policy class, spaces, schedules, buffers, DQN's ``train_freq``, A2C's
``policy_kwargs`` with the optimizer class) are cloudpickled; ``BaseAlgorithm.load`` unpickles
every such entry unless ``custom_objects`` replaces it. :func:`sb3_state` therefore stores,
next to the zip, everything those entries are needed for as JSON values (the spaces, the
policy class and ``policy_kwargs`` classes by name from an allow-list, the current learning
rate and clip ranges), and :func:`load_sb3_model` passes replacements for every pickled entry
of the file's ``data``; a pickled entry without a replacement, or a zip member SB3 would read
other than ``data`` and ``.pth`` weights, is refused (:class:`~agents.agent_file.UnsafeAgentFileError`).

A model loaded this way is for prediction: schedules are constants at their value when saved,
the rollout/replay buffers and episode statistics are empty (DQN's replay buffer holds one
transition). To continue training, load the SB3 zip written by ``scripts/train_agent.py``
(``model.zip``) with SB3 directly, from a trusted source.
"""

from __future__ import annotations

import io
import json
import zipfile
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces

from agents.agent_file import AgentFileError, UnsafeAgentFileError

if TYPE_CHECKING:  # stable-baselines3 (and torch) are imported only when an SB3 agent is loaded
    from stable_baselines3.common.base_class import BaseAlgorithm

#: Zip members SB3 reads besides the ``.pth`` weights (plain text).
SB3_MEMBERS = ("data", "_stable_baselines3_version", "system_info.txt")
#: Pickled ``data`` entries replaced by None: state of training, rebuilt or unused for prediction.
RESET_ENTRIES = ("_last_obs", "_last_original_obs", "_last_episode_starts", "ep_info_buffer", "ep_success_buffer",
                 "rollout_buffer_class", "replay_buffer_class", "exploration_schedule")


def allowed_classes() -> dict[str, type]:
    """Classes that may appear in ``policy_kwargs`` (activations, optimizers, extractors), by dotted name."""
    import torch
    from stable_baselines3.common import torch_layers

    out = [getattr(torch.nn, n) for n in ("ReLU", "Tanh", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Identity")]
    out += [getattr(torch.optim, n) for n in ("Adam", "AdamW", "RMSprop", "SGD")]
    out += [torch_layers.FlattenExtractor, torch_layers.CombinedExtractor, torch_layers.NatureCNN]
    return {f"{c.__module__}.{c.__qualname__}": c for c in out}


def encode_kwargs(value: Any, where: str = "policy_kwargs") -> Any:
    """JSON form of ``policy_kwargs``: classes of :func:`allowed_classes` as ``{"__class__": name}``."""
    if isinstance(value, type):
        name = f"{value.__module__}.{value.__qualname__}"
        if name not in allowed_classes():
            raise TypeError(f"{where} = {name}: not among the classes that can be saved by name "
                            f"{sorted(allowed_classes())}")
        return {"__class__": name}
    if isinstance(value, dict):
        return {str(k): encode_kwargs(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [encode_kwargs(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"{where}: a {type(value).__name__} cannot be saved without pickle")


def decode_kwargs(value: Any) -> Any:
    """Inverse of :func:`encode_kwargs` (an unknown class name raises ``ValueError``)."""
    if isinstance(value, dict):
        if set(value) == {"__class__"}:
            classes = allowed_classes()
            if value["__class__"] not in classes:
                raise ValueError(f"policy_kwargs class {value['__class__']!r} is not among {sorted(classes)}")
            return classes[value["__class__"]]
        return {k: decode_kwargs(v) for k, v in value.items()}
    if isinstance(value, list):
        return [decode_kwargs(v) for v in value]
    return value


def space_to_state(space: spaces.Space) -> dict[str, Any]:
    """Exact description of a Dict / Box / Discrete / MultiDiscrete / MultiBinary space (arrays kept)."""
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": [[k, space_to_state(v)] for k, v in space.spaces.items()]}
    if isinstance(space, spaces.Box):
        return {"type": "Box", "dtype": str(space.dtype), "low": space.low, "high": space.high}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": space.nvec, "start": space.start}
    if isinstance(space, spaces.MultiBinary):
        return {"type": "MultiBinary", "n": np.asarray(space.n).tolist()}
    raise TypeError(f"a {type(space).__name__} space cannot be saved; supported: Dict, Box, Discrete, "
                    "MultiDiscrete, MultiBinary")


def space_from_state(d: dict[str, Any]) -> spaces.Space:
    """Inverse of :func:`space_to_state` (numeric dtypes only)."""
    kind = d["type"]
    if kind == "Dict":
        return spaces.Dict({str(k): space_from_state(v) for k, v in d["spaces"]})
    if kind == "Box":
        dtype = np.dtype(str(d["dtype"]))
        if dtype.kind not in "biuf":
            raise ValueError(f"Box dtype {dtype} is not numeric")
        low, high = np.asarray(d["low"], dtype), np.asarray(d["high"], dtype)
        return spaces.Box(low, high, low.shape, dtype)
    if kind == "Discrete":
        return spaces.Discrete(int(d["n"]), start=int(d["start"]))
    if kind == "MultiDiscrete":
        return spaces.MultiDiscrete(np.asarray(d["nvec"], np.int64), start=np.asarray(d["start"], np.int64))
    if kind == "MultiBinary":
        return spaces.MultiBinary(d["n"])
    raise ValueError(f"space type {kind!r} is not one of Dict, Box, Discrete, MultiDiscrete, MultiBinary")


def _schedule_value(schedule: Any, progress: float) -> float | None:
    return None if schedule is None else float(schedule(progress))


def sb3_state(model: Any, algo: str) -> dict[str, Any]:
    """Agent-file state of an SB3 model: its zip and the JSON values that replace its pickled entries."""
    buf = io.BytesIO()
    model.save(buf)
    progress = float(model._current_progress_remaining)
    tf = getattr(model, "train_freq", None)
    return {"algo": algo, "zip": buf.getvalue(), "policy": type(model.policy).__name__,
            "policy_kwargs": encode_kwargs(model.policy_kwargs),
            "observation_space": space_to_state(model.observation_space),
            "action_space": space_to_state(model.action_space),
            "learning_rate": float(model.lr_schedule(progress)),
            "clip_range": _schedule_value(getattr(model, "clip_range", None), progress),
            "clip_range_vf": _schedule_value(getattr(model, "clip_range_vf", None), progress),
            "train_freq": None if tf is None else [int(tf.frequency), str(tf.unit.value)]}


def custom_objects(cls: type[BaseAlgorithm], s: dict[str, Any]) -> dict[str, Any]:
    """Replacements of every entry SB3 pickles in ``data``, from the JSON values of :func:`sb3_state`."""
    from stable_baselines3.common.utils import FloatSchedule

    policies = {c.__name__: c for c in cls.policy_aliases.values()}
    if s["policy"] not in policies:
        raise ValueError(f"policy class {s['policy']!r} is not one of {cls.__name__}'s {sorted(policies)}")
    out: dict[str, Any] = dict.fromkeys(RESET_ENTRIES)
    out.update(policy_class=policies[s["policy"]], policy_kwargs=decode_kwargs(s["policy_kwargs"]),
               observation_space=space_from_state(s["observation_space"]),
               action_space=space_from_state(s["action_space"]),
               learning_rate=float(s["learning_rate"]), lr_schedule=FloatSchedule(float(s["learning_rate"])))
    for key in ("clip_range", "clip_range_vf"):
        out[key] = None if s.get(key) is None else float(s[key])
    if s.get("train_freq") is not None:
        out["train_freq"] = (int(s["train_freq"][0]), str(s["train_freq"][1]))
    return out


def pickled_entries(blob: bytes) -> set[str]:
    """Names of the cloudpickled entries of an SB3 zip's ``data``.

    Also refuses members other than ``data``, text and ``.pth`` weights, and ``.pth`` members
    that ``torch.load(weights_only=True)`` (tensors and plain containers only) cannot read, so
    the weights are safe whatever ``torch.load`` options the installed SB3 version uses.
    """
    import pickle

    import torch

    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as zf:
            names = zf.namelist()
            other = [n for n in names if n not in SB3_MEMBERS and not n.endswith(".pth")]
            if other:
                raise UnsafeAgentFileError(f"SB3 model zip has members {other} besides data and .pth weights: refused")
            for n in names:
                if n.endswith(".pth"):
                    try:
                        torch.load(io.BytesIO(zf.read(n)), map_location="cpu", weights_only=True)
                    except pickle.UnpicklingError as e:
                        raise UnsafeAgentFileError(f"SB3 model member {n!r} holds more than tensors (it would run "
                                                   f"code when loaded): refused ({e})") from e
            data = json.loads(zf.read("data").decode("utf-8"))
    except (zipfile.BadZipFile, KeyError, UnicodeDecodeError, json.JSONDecodeError, RuntimeError, EOFError) as e:
        raise AgentFileError(f"the SB3 model zip is corrupt ({type(e).__name__}: {e})") from e
    if not isinstance(data, dict):
        raise AgentFileError("the SB3 model zip's data is not a JSON object")
    return {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}


def load_sb3_model(cls: type[BaseAlgorithm], s: dict[str, Any]) -> Any:
    """The SB3 model of an agent-file state (:func:`sb3_state`), unpickling nothing.

    Raises
    ------
    UnsafeAgentFileError
        The zip has a pickled ``data`` entry without a replacement, or an unexpected member.
    """
    blob = s["zip"]
    replace = custom_objects(cls, s)
    unsafe = sorted(pickled_entries(blob) - set(replace))
    if unsafe:
        raise UnsafeAgentFileError(f"SB3 model entries {unsafe} are pickled (cloudpickle) and this loader has no "
                                   "safe replacement for them; loading them would run code from the file: refused")
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    # prediction only: no replay memory
    extra: dict[str, Any] = {"buffer_size": 1} if issubclass(cls, OffPolicyAlgorithm) else {}
    return cls.load(io.BytesIO(blob), device="cpu", custom_objects=replace, **extra)
