"""Worlds, seeds and data of the transfer benchmark: what a strategy may see of a unit.

Operating ranges
----------------
Training and the main condition draw per episode a flow in :data:`TRAIN_WORLD`'s
0.7-1.3 x nominal and a water temperature in 10-40 degC (speed 2000-3000 rpm as in the
detector benchmark). The ``off_range`` condition runs at 0.5 x nominal flow and 60 degC:
the brief asks for 0.4 Qn and 70 degC, but the plant variants are built on the model's
grids (flow 0.5-1.3 Qn, :data:`amb_env.model.variants.FLOW_GRID_REL`; water 10-60 degC,
:data:`amb_env.envs.config.TEMPERATURE_GRID_C`), so their ends are the nearest points the
model supports, both outside the training range.

Seeds (``S`` = the benchmark seed)
----------------------------------
* evaluation episode ``i`` of every unit: :func:`agents.episodes.eval_seed` ``(S, i)``;
* training episode ``i`` of a strategy: :func:`agents.episodes.train_seed` ``(S, i)``;
* the commissioning record of unit ``u``: :func:`commission_seed` ``(S, u)``, in
  ``[COMMISSION_SEED_BASE, 2**32)``, disjoint from both;
* calibration episode ``i`` of a strategy (healthy episodes of its own training plant that set
  the alarm threshold of ``supervised_np``, :mod:`agents.alarm_threshold`):
  :func:`agents.episodes.train_seed` ``(S, CALIBRATION_OFFSET + i)``, training seeds disjoint
  from the training episodes'.

The commissioning record
------------------------
:data:`COMMISSION_BLOCKS` = 400 blocks of 50 ms (20 s) of healthy operation with the
monitoring test signal (the environment's multisine, 0.25 A per axis) at
:data:`COMMISSION_POINT`: 2500 rpm, nominal flow, 20 degC. It is the only record of an
evaluation unit ``baseline_normalized`` receives; it has no faulty block.

The identification record
-------------------------
``calibrated_twin`` receives instead one raw 20 s healthy record at the same point with the
zippered identification multisine (:mod:`agents.transfer.twin`), seed
:func:`identification_seed`. Each commissioning strategy thus sees exactly one healthy
20 s record of the unit; none sees a faulty one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.episodes import SEED_STRIDE, EpisodeSpec, episode_fault, eval_seed, stack_records, train_seed
from agents.sweep import run_episodes

#: World of the training episodes and of the main condition (fleet-world kwargs).
TRAIN_WORLD: dict[str, Any] = {"flow_range_rel": (0.7, 1.3), "temperature_range_c": (10.0, 40.0)}
#: World of the ``off_range`` condition: the model grid's lowest flow and hottest water.
OFF_RANGE_WORLD: dict[str, Any] = {"flow_range_rel": (0.5, 0.5), "temperature_range_c": (60.0, 60.0)}
#: Operating point of the commissioning record (speed [rpm], flow [x nominal], water [degC]).
COMMISSION_POINT: dict[str, float] = {"speed_rpm": 2500.0, "flow_rel": 1.0, "temperature_c": 20.0}
#: Duration of one block [s] (500 samples at 10 kHz).
BLOCK_S = 0.05
#: Blocks of the commissioning record (20 s).
COMMISSION_BLOCKS = 400
#: Healthy calibration episodes a strategy trained on one plant simulates on that plant
#: (:meth:`TransferContext.calibration_set`; 32 x 40 blocks: a 1 % rate is 12 blocks).
CALIBRATION_EPISODES = 32
#: Index of the first calibration episode among the training seeds (above every training episode).
CALIBRATION_OFFSET = SEED_STRIDE // 2
#: First seed of the commissioning records (above every evaluation and training seed).
COMMISSION_SEED_BASE = 2_000_000_000
#: Operating-point model of every roll-out of the benchmark (env kwarg ``operating_model``): exact
#: builds. The fleet world's first-order path pays off when one (unit, variant, speed) serves many
#: episodes; here almost every plant is a one-off (each test unit, its twin, the oracle), and on a
#: fresh unit a training episode cost 0.16-0.28 s of CPU exact against 0.55-1.05 s first order,
#: features equal to 5e-4 of their peak (rig A unit 45, 6 episodes, seed 77); on a twin of a unit
#: with a hidden eddy-current lag the first-order pieces took 8.5 s each (cProfile).
OPERATING_MODEL = "exact"
#: Effects hidden in the units of the ``effect:<name>`` conditions (at the middle of their
#: default range). Left out: ``seal_cross_coupling`` (its mid value is the nominal model's)
#: and ``gyroscopic`` (its parameter is a speed, set by the operating point).
DEFAULT_EFFECTS = ("computation_delay", "eddy_current_lag", "amplifier_bandwidth", "housing_mode",
                   "sensor_noncollocation")


def fleet_owner(train: dict[str, np.ndarray], n_units: int) -> np.ndarray:
    """Index into the fleet units of each episode (E,) of a fleet training set
    (:meth:`TransferContext.train_set`: unit ``(i // 4) % n`` in episode ``i``)."""
    return (np.arange(train["state"].shape[0]) // 4) % n_units


def identification_seed(seed: int, unit_id: int) -> int:
    """Seed of unit ``unit_id``'s identification record (disjoint from :func:`commission_seed`'s)."""
    return commission_seed(seed, unit_id) + SEED_STRIDE // 2


@dataclass(frozen=True)
class IdentificationRecord:
    """The raw identification record of a unit handed to ``"identification"`` strategies.

    Attributes
    ----------
    record : amb_env.records.MeasurementRecord
    out_dir : Path
        Where the strategy may write the unit's files (its twin).
    """

    record: Any
    out_dir: Path


def commission_seed(seed: int, unit_id: int) -> int:
    """Reset seed of unit ``unit_id``'s commissioning record in the set ``seed``."""
    s = COMMISSION_SEED_BASE + int(seed) * SEED_STRIDE + int(unit_id)
    if not (0 <= unit_id < SEED_STRIDE and 0 <= seed and s < 2**32):
        raise ValueError(f"commissioning seed of set {seed}, unit {unit_id}: need 0 <= unit < {SEED_STRIDE} "
                         f"and seed <= {(2**32 - COMMISSION_SEED_BASE) // SEED_STRIDE - 1}")
    return s


@dataclass(frozen=True)
class Condition:
    """One evaluation condition: effects hidden in the unit and the episodes' world.

    Attributes
    ----------
    name : str
        ``"main"``, ``"off_range"`` or ``"effect:<effect name>"``.
    effects : tuple of str
        Effect specs switched on in the unit (:func:`amb_env.model.fleet.with_effects`).
    world : dict
        ``flow_range_rel`` and ``temperature_range_c`` of the evaluation episodes.
    """

    name: str
    effects: tuple[str, ...]
    world: dict[str, Any]


def conditions(names: tuple[str, ...], effects: tuple[str, ...] = DEFAULT_EFFECTS) -> list[Condition]:
    """The conditions ``names`` (``"main"``, ``"off_range"``, ``"effects"``: one per effect)."""
    out: list[Condition] = []
    for n in names:
        if n == "main":
            out.append(Condition("main", (), dict(TRAIN_WORLD)))
        elif n == "off_range":
            out.append(Condition("off_range", (), dict(OFF_RANGE_WORLD)))
        elif n == "effects":
            out += [Condition(f"effect:{e}", (e,), dict(TRAIN_WORLD)) for e in effects]
        else:
            raise ValueError(f"condition {n!r}: allowed values are ('main', 'off_range', 'effects')")
    return out


@dataclass
class TransferContext:
    """Everything a strategy may use besides its unit's data, and the audit of what it got.

    Attributes
    ----------
    rig : str
    seed : int
        Benchmark seed (training seeds :func:`agents.episodes.train_seed`).
    base_env : dict
        Environment kwargs common to every episode (rig, blocks, features, speeds).
    train_episodes : int
        Training episodes of a strategy trained on one plant (nominal, oracle).
    fleet_units : tuple of int
        Training-split unit ids of the fleet strategies.
    fleet_train_episodes : int
        Training episodes over the fleet (unit ``fleet_units[(i // 4) % n]`` in episode ``i``).
    sweep : dict
        :func:`agents.sweep.run_episodes` options (out_dir, executor, workers, progress).
    audit : list of dict
        One entry per episode set handed out: purpose, unit, seeds, states, who got it.
    cache : dict
        Episode sets shared between strategies (the fleet training set).
    agents : dict
        Saved agents trained elsewhere on the fleet's training split (``--agents``, e.g. PPO),
        scored as extra rows of ``fleet_randomized`` (never its headline).
    agent_keys : dict
        Name -> content key of each saved agent (:func:`agents.transfer.run.agent_key` of its
        file): a unit's diagnoses by that agent are saved under it and reused by a rerun with the
        same file; an agent without a key is scored again on every run.
    """

    rig: str
    seed: int
    base_env: dict[str, Any]
    train_episodes: int
    fleet_units: tuple[int, ...]
    fleet_train_episodes: int
    sweep: dict[str, Any]
    audit: list[dict[str, Any]] = field(default_factory=list)
    cache: dict[str, Any] = field(default_factory=dict)
    agents: dict[str, Any] = field(default_factory=dict)
    agent_keys: dict[str, str] = field(default_factory=dict)

    def env(self, world: dict[str, Any], unit: object = None, model: str | None = None) -> dict[str, Any]:
        """Environment kwargs: the base, a world, the simulated ``unit`` and the detectors' ``model``."""
        kw = dict(self.base_env, unit=unit, **world)
        if model is not None:
            kw["model"] = model
        return kw

    def rollouts(self, specs: list[EpisodeSpec], purpose: str, who: str, desc: str) -> dict[str, np.ndarray]:
        """Stacked records of ``specs`` (rolled out or resumed), logged in :attr:`audit`."""
        recs = stack_records(run_episodes(specs, desc=desc, **self.sweep))
        units = sorted({str(s.options.get("unit", s.env_kwargs.get("unit"))) for s in specs})
        seeds = [s.seed for s in specs]
        self.audit.append({"who": who, "purpose": purpose, "units": units, "episodes": len(specs),
                           "seed_range": [min(seeds), max(seeds)],
                           "states": sorted(int(v) for v in np.unique(recs["state"]))})
        return recs

    def train_set(self, env_kw: dict[str, Any], who: str, fleet: bool = False) -> dict[str, np.ndarray]:
        """Training episodes (training seeds, balanced faults) on ``env_kw``'s plant, or over the
        fleet (``fleet``: :attr:`fleet_train_episodes`, unit ``fleet_units[(i // 4) % n]`` in episode
        ``i``, so every unit sees every fault)."""
        n = self.fleet_train_episodes if fleet else self.train_episodes
        kw = dict(env_kw)
        if fleet:
            kw.update(unit="random", fleet_split="train", fleet_size=len(self.fleet_units))  # forced per episode
        specs = [EpisodeSpec(i, train_seed(self.seed, i), {"fault": episode_fault(i)} | (
            {"unit": self.fleet_units[(i // 4) % len(self.fleet_units)]} if fleet else {}), kw) for i in range(n)]
        return self.rollouts(specs, "train", who, f"{who} training")

    def calibration_set(self, env_kw: dict[str, Any], who: str) -> dict[str, np.ndarray]:
        """:data:`CALIBRATION_EPISODES` healthy episodes on ``env_kw``'s plant (the strategy's own
        training plant, never an evaluation unit's truth unless the strategy may use it), at
        training seeds after the training episodes'."""
        if self.train_episodes > CALIBRATION_OFFSET:
            raise ValueError(f"train_episodes = {self.train_episodes}: the calibration episodes start at training "
                             f"episode {CALIBRATION_OFFSET}; use at most {CALIBRATION_OFFSET} training episodes")
        specs = [EpisodeSpec(i, train_seed(self.seed, CALIBRATION_OFFSET + i), {"fault": "reference"}, dict(env_kw))
                 for i in range(CALIBRATION_EPISODES)]
        return self.rollouts(specs, "calibration", who, f"{who} alarm calibration")

    def commissioning_record(self, unit: object, unit_id: int, who: str,
                             model: str | None = None) -> dict[str, np.ndarray]:
        """The healthy commissioning record of a unit (module docstring), shape (1, T, ...)."""
        p = COMMISSION_POINT
        kw = dict(self.base_env, unit=unit, episode_blocks=COMMISSION_BLOCKS,
                  speed_range_rpm=(p["speed_rpm"], p["speed_rpm"]), flow_range_rel=(p["flow_rel"], p["flow_rel"]),
                  temperature_range_c=(p["temperature_c"], p["temperature_c"]))
        if model is not None:
            kw["model"] = model
        spec = EpisodeSpec(0, commission_seed(self.seed, unit_id), {"fault": "reference"}, kw)
        return self.rollouts([spec], "commissioning", who, f"commissioning unit {unit_id}")

    def eval_set(self, world: dict[str, Any], unit: object, model: str | None, n: int,
                 who: str) -> dict[str, np.ndarray]:
        """The ``n`` evaluation episodes of a unit (evaluation seeds), detectors on ``model``."""
        kw = self.env(world, unit, model)
        specs = [EpisodeSpec(i, eval_seed(self.seed, i), {"fault": episode_fault(i)}, kw) for i in range(n)]
        return self.rollouts(specs, "evaluation", who, f"evaluation {who}")


def eval_sets(ctx: TransferContext, world: dict[str, Any], unit: str, models: list[str | None], n: int,
              desc: str) -> dict[str | None, dict[str, np.ndarray]]:
    """The ``n`` evaluation episodes of a unit with the features of every bank in ``models``.

    The plant, scenario and disturbances of episode ``i`` are the same for every bank
    (evaluation seed ``i``); only the features differ. Each bank's set is rolled out
    (or resumed) once."""
    return {m: ctx.eval_set(world, unit, m, n, f"{desc} ({'own' if m else 'nominal'} bank)") for m in models}


def unit_file(out_dir: Path, rig: str, unit_id: int, effects: tuple[str, ...]) -> Path:
    """Write (once) the JSON of test unit ``unit_id`` with ``effects`` on; returns its path."""
    from amb_env.model.fleet import unit, with_effects

    tag = "_".join(e.split(":")[0] for e in effects)
    path = out_dir / "units" / f"unit_{rig}_{unit_id}{'_' + tag if tag else ''}.json"
    if not path.exists():
        with_effects(unit(rig, unit_id, 1.0), effects).save(path)
    return path
