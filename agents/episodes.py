"""Seeded episode sets and recorded roll-outs of ``amb_env/AMBPump-v0``.

Seeds
-----
Evaluation episode ``i`` of a set with seed ``S`` is reset with seed
``S * SEED_STRIDE + i`` (below :data:`TRAIN_SEED_BASE`); training episodes (fitting the
baselines, the supervised classifier and the SB3 agents) use
``TRAIN_SEED_BASE + S * SEED_STRIDE + i``. The two ranges are disjoint, so an evaluation
never sees a training episode. Episode ``i`` forces the state ``i % k`` of the episode
menu, ``("reference", *fault_menu, *unknown_menu)`` of the env kwargs (by default the
balanced set reference, dry_run, wear, loose_nut); severity, onset, course and speed are
drawn by the environment from the seed.

Test-only faults (``unknown_menu``: the component faults, or a menu fault held out for a
leave-one-out) never enter training: :func:`episode_specs` refuses a training set whose
env kwargs have an ``unknown_menu``, so a training set holds only ``fault_menu`` faults,
on training seeds.

Recording
---------
In ``AMBPump-v0`` the action only changes the reward, never the plant, so one roll-out
per episode serves every detector: :func:`rollout` records the observation of every
diagnosed block and its ground truth, and agents are scored on the recording.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from amb_env._io import atomic_write_bytes

FAULT_STATES = ("reference", "dry_run", "wear", "loose_nut")
#: Every simulated state (:data:`amb_env.channels.ALL_STATES`): the menu, then the test-only faults.
ALL_STATES = (*FAULT_STATES, "sensor_gain_drift", "amplifier_degradation", "coil_short")
SEED_STRIDE = 100_000
TRAIN_SEED_BASE = 1_000_000_000
ENV_ID = "amb_env/AMBPump-v0"
TRUTH_KEYS = ("state", "severity", "fault_severity", "onset_s", "time_since_onset_s", "speed_rpm",
              "episode_fault", "time_s")

#: Default environment configuration of benchmarks and training (rig is added per call).
DEFAULT_ENV_KWARGS: dict[str, Any] = {
    "episode_blocks": 40,
    "speed_range_rpm": (2000.0, 3000.0),
    "severity_range": (0.2, 1.0),
    "onset_range_s": (0.25, 1.0),
    "features": ("multi_model", "transfer_factor"),
}


def eval_seed(seed: int, i: int) -> int:
    """Reset seed of evaluation episode ``i`` of the set ``seed``."""
    s = int(seed) * SEED_STRIDE + int(i)
    if not (0 <= i < SEED_STRIDE and 0 <= s < TRAIN_SEED_BASE):
        raise ValueError(f"evaluation seed {seed}, episode {i}: need 0 <= seed < "
                         f"{TRAIN_SEED_BASE // SEED_STRIDE} and 0 <= episode < {SEED_STRIDE}")
    return s


def train_seed(seed: int, i: int) -> int:
    """Reset seed of training episode ``i`` of the set ``seed`` (disjoint from :func:`eval_seed`)."""
    return TRAIN_SEED_BASE + eval_seed(seed, i)


def episode_menu(env_kwargs: Mapping[str, Any]) -> tuple[str, ...]:
    """States the episodes of a set cycle through: reference, ``fault_menu``, ``unknown_menu``."""
    def names(key: str, default: tuple[str, ...]) -> tuple[str, ...]:
        v = env_kwargs.get(key, default)
        return (v,) if isinstance(v, str) else tuple(v or ())

    return ("reference", *names("fault_menu", FAULT_STATES[1:]), *names("unknown_menu", ()))


def episode_fault(i: int, menu: tuple[str, ...] = FAULT_STATES) -> str:
    """Forced state of episode ``i`` (balanced over ``menu``, default the four states)."""
    return menu[int(i) % len(menu)]


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode to roll out: index, reset seed, forced options and env kwargs."""

    index: int
    seed: int
    options: dict
    env_kwargs: dict


def episode_specs(n: int, seed: int, env_kwargs: dict, train: bool = False) -> list[EpisodeSpec]:
    """The ``n`` episodes of a seeded evaluation (or training) set.

    Raises
    ------
    ValueError
        ``train`` with an ``unknown_menu`` in ``env_kwargs``: test-only faults never enter
        training (module docstring).
    """
    if train and env_kwargs.get("unknown_menu"):
        raise ValueError(f"unknown_menu = {env_kwargs['unknown_menu']!r} in a training set: test-only faults "
                         "never enter training; train with fault_menu only and evaluate with unknown_menu")
    f = train_seed if train else eval_seed
    kw = dict(env_kwargs)
    menu = episode_menu(kw)
    return [EpisodeSpec(i, f(seed, i), {"fault": episode_fault(i, menu)}, kw) for i in range(int(n))]


_ENVS: dict[str, Any] = {}


def get_env(env_kwargs: dict):
    """This process's environment for ``env_kwargs`` (built once, then reused)."""
    import gymnasium as gym

    import amb_env  # noqa: F401  (registers the ids)

    key = repr(sorted(env_kwargs.items()))
    if key not in _ENVS:
        _ENVS[key] = gym.make(ENV_ID, **env_kwargs)
    return _ENVS[key]


def rollout(spec: EpisodeSpec) -> dict[str, np.ndarray | np.int64]:
    """Roll out one episode and record every diagnosed block.

    Parameters
    ----------
    spec : EpisodeSpec

    Returns
    -------
    dict
        ``obs/<key>`` (T, ...) float32 observations, the :data:`TRUTH_KEYS` (T,) ground
        truth of each block, plus ``index`` and ``seed``.
    """
    env = get_env(spec.env_kwargs)
    obs, info = env.reset(seed=spec.seed, options=spec.options)
    T = int(spec.env_kwargs.get("episode_blocks", 60))
    rec: dict[str, list] = {f"obs/{k}": [] for k in obs}
    rec.update({k: [] for k in TRUTH_KEYS})
    for _ in range(T):
        for k, v in obs.items():
            rec[f"obs/{k}"].append(np.asarray(v, np.float32))
        for k in TRUTH_KEYS:
            v = info[k]
            rec[k].append(ALL_STATES.index(v) if k in ("state", "episode_fault") else float(v))
        obs, _, _, _, info = env.step(0)
    out: dict[str, np.ndarray | np.int64] = {k: np.asarray(v) for k, v in rec.items()}
    out["index"], out["seed"] = np.int64(spec.index), np.int64(spec.seed)
    return out


def save_record(path: str | Path, rec: Mapping[str, np.ndarray | np.int64]) -> None:
    """Persist one episode record atomically (``.npz``)."""
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, **{k.replace("/", "__"): v for k, v in rec.items()})
    atomic_write_bytes(path, buf.getvalue())


def load_record(path: str | Path) -> dict[str, np.ndarray]:
    """Read a record written by :func:`save_record`."""
    with np.load(path) as z:
        return {k.replace("__", "/"): z[k] for k in z.files}


def stack_records(recs: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stack records (sorted by episode index) into (E, T, ...) arrays."""
    recs = sorted(recs, key=lambda r: int(r["index"]))
    return {k: np.stack([r[k] for r in recs]) for k in recs[0]}


def obs_of(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The observation entries of a record or stacked batch, without the ``obs/`` prefix."""
    return {k[4:]: v for k, v in batch.items() if k.startswith("obs/")}


def flat_blocks(batch: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(observations, truth) of every block of a stacked batch, as (E*T, ...) arrays."""
    E, T = batch["state"].shape
    obs = {k: v.reshape(E * T, *v.shape[2:]) for k, v in obs_of(batch).items()}
    truth = {k: batch[k].reshape(E * T) for k in TRUTH_KEYS}
    return obs, truth
