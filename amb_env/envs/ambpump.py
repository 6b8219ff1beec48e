"""Gymnasium environment: diagnose faults of an AMB centrifugal pump, block by block."""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from amb_env.channels import ALL_STATES, FAULT_STATES
from amb_env.envs.config import EnvConfig
from amb_env.envs.core import BLOCK, FS, PumpBatch
from amb_env.envs.costs import DIAGNOSES
from amb_env.envs.features import FeatureMap
from amb_env.envs.process import tune_process
from amb_env.envs.render import Renderer
from amb_env.envs.resources import load_resources
from amb_env.envs.scoring import check_action, check_open


class AMBPumpEnv(gym.Env):
    """Fault diagnosis of a centrifugal pump held by active magnetic bearings.

    ## Description

    The pump is one of the two test rigs of Schaede, Butzek & Rinderknecht, *Model Based
    Fault-Detection and -Diagnosis using Active Magnetic Bearings*: an elastic rotor
    (Timoshenko FE, 96 DOF) in two radial magnetic bearings under decentralised digital
    PID control at 10 kHz, with the annular seal at the impeller and the housing mode.
    A multisine test signal is added to every axis's current reference. Each step
    simulates one 500-sample block (50 ms) and asks for a diagnosis of that block. At a
    random onset a fault (``dry_run``, ``wear`` or ``loose_nut``) may appear, abruptly or
    as a ramp, and change the plant (the displacement stays continuous).

    ## Observation Space

    A ``Dict`` of float32 boxes (the ``features`` kwarg selects entries; ``flatten=True``
    gives one ``Box`` of their concatenation, in the order below):

    * ``multi_model`` (16,) in [-10, 10]: ``log(std / 0.3 um)`` of the balanced residual
      of each identified bank model (reference, dry_run, wear, loose_nut; entry
      ``4 i + a`` is model ``i``, axis ``a``), paper Fig. 8/9;
    * ``transfer_factor`` (16,) in [-20, 20]: Goertzel transfer factors at the two
      significant frequencies on 4 axes, relative to the reference magnitude, as
      ``[Re, Im]`` (``tf_format="re_im"``) or ``[|T|, angle/pi]`` (``"mag_phase"``);
    * ``raw`` (12, 500 / raw_decimation) in [-100, 100]: the block's test signal
      (/ amplitude), displacements (/ 10 um) and currents (/ 1 A), block-averaged;
    * ``current_factor`` (16,) in [-20, 20] (opt-in): the test signal's transfer factors to
      the measured coil currents at the same two frequencies [A/A], in ``tf_format``;
    * ``coil_impedance`` (16,) in [-20, 20] (opt-in): each coil's impedance relative to the
      detectors' model, ``L' / L``, at the same two frequencies, in ``tf_format`` (1 on the
      model; :mod:`amb_env.envs.features`).

    ## Action Space

    ``Discrete(4)``: the diagnosis of the block, 0 reference, 1 dry_run, 2 wear,
    3 loose_nut. ``AMBPumpActive-v0`` uses ``MultiDiscrete([4, n_tone_sets])``: the
    diagnosis and the tone pair of the next block's test signal (see
    :data:`amb_env.envs.active.TONE_SETS`). Only integers are actions: a Python or numpy
    integer or a 0-d integer array (``Discrete``), an integer vector (``MultiDiscrete``);
    bools, floats, strings and lists raise ``ValueError`` naming the space
    (:func:`amb_env.envs.scoring.check_action`).

    ## Rewards

    Minus the cost of the diagnosis (``costs`` kwarg, :class:`~amb_env.envs.costs.CostConfig`):
    ``false_alarm`` (1.0) for a fault called in reference operation, ``missed_fault``
    (1.0) for a fault called reference, ``wrong_class`` (0.5) for the wrong fault, plus
    ``delay_per_s`` (0.5) per second since onset for every wrong block after an onset.
    A correct diagnosis costs 0.

    ## Starting State

    ``reset`` draws, with ``self.np_random``: the speed (grid of 250 rpm in
    ``speed_range_rpm``), whether there is a fault (probability ``1 - p_no_fault``), its
    type (``fault_menu``), severity (grid of 0.1 in ``severity_range``), onset
    (``onset_range_s``) and course (ramped with probability ``p_incipient`` over
    ``ramp_range_s``). ``reset(options={"fault", "severity", "onset_s", "ramp_s",
    "speed_rpm"})`` forces any of them. In the fleet world (v1) it then draws the pump
    unit (``unit="random"``: one of the first ``fleet_size`` units of ``fleet_split``), the
    flow (grid 0.1 x nominal in ``flow_range_rel`` x nominal) and the water temperature
    (grid of 10 degC in ``temperature_range_c``); ``options`` keys ``"unit"`` (id or unit
    file), ``"flow_m3h"`` and ``"temperature_c"`` force them (the ideal world refuses them).
    Each key is checked before any draw (unknown keys, types, grid values raise
    ``ValueError``, :meth:`EnvConfig.check_options`). The rotor starts in the periodic
    steady state of the test signal.

    ## Episode End

    Truncation after ``episode_blocks`` steps (default 60 = 3 s). ``terminated`` is
    always False (no real end: a pump runs on).

    ## Arguments

    ``rig`` ("A" | "B"), ``episode_blocks``, ``fault_menu``, ``p_no_fault``,
    ``severity_range``, ``speed_range_rpm``, ``onset_range_s``, ``p_incipient``,
    ``ramp_range_s``, ``test_amplitude_a`` [A], ``test_seed``, ``noise_scale`` (scales
    sensor noise, runout and hydraulic force; 0 = off), ``features``, ``flatten``,
    ``tf_format``, ``raw_decimation``, ``average_blocks`` (blocks in the synchronous
    average of the features, default 4), ``costs`` (dict), ``model`` (path of an augmented
    model from ``scripts/discrepancy.py``, or of a unit JSON: detectors built on that unit),
    ``blas_threads`` (cap on BLAS threads, process-wide, default 1; ``None`` leaves it),
    ``malloc_tuning`` (default True: glibc keeps freed heap memory, process-wide,
    :func:`amb_env.envs.process.keep_heap`),
    ``render_mode`` ("rgb_array" | "ansi"). Every kwarg is type- and range-checked
    (:data:`amb_env.envs.config.FIELD_CHECKS`); a range must contain a point of the model
    grid; an unknown kwarg raises ``TypeError`` naming the closest one. After ``close()``,
    ``step`` and ``reset`` raise ``RuntimeError``.

    The plant's world (defaults: the ideal world of v0; v1 registers ``unit="random"``,
    ``flow_range_rel=(0.5, 1.3)``, ``temperature_range_c=(10, 60)``): ``unit`` (``None``:
    the nominal model, or the ``model`` file's; an id ``>= 0`` of
    :func:`amb_env.model.fleet.unit`, 0 = nominal; ``"random"``: a unit per episode; or
    the path of a unit JSON from ``Unit.save``), ``fleet_split`` ("train" | "test", disjoint
    ids), ``fleet_size`` (default 8: more units generalise better, but every unit x
    speed x flow x temperature x variant is its own exact model, see
    :mod:`amb_env.envs.world`),
    ``tolerance_scale`` (1.0; 0 = every unit nominal), ``flow_range_rel`` (x nominal flow),
    ``temperature_range_c`` [degC], ``operating_model`` (``"first_order"``, the default:
    flow and temperature through first-order models in the seal and added-mass
    coefficients, :mod:`amb_env.model.op_sensitivity`, checked on every channel block;
    ``"exact"``: an exact build per operating point, 60-90 ms each; ``docs/fleet_world.md``),
    ``ideal`` (True: the v0 world whatever the fleet kwargs
    say). The detectors stay built on the nominal model (or ``model``): in v1 the plant
    differs from the model they know, as in a real fleet.
    ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` also takes
    ``num_workers`` (default 1): the batch is split over that many worker processes, one
    per core, with the same trajectories (:mod:`amb_env.envs.sharded`).

    ``info`` holds the ground truth: ``state``, ``state_index``, ``severity``,
    ``fault_severity``, ``onset_s`` (-1 without fault), ``time_since_onset_s`` (-1 before
    the onset),
    ``speed_rpm``, ``episode_fault``, ``time_s``, ``unit_id`` (0 for the nominal model; a
    unit file's own id), ``flow_m3h``, ``temperature_c``, ``block``, and the block's
    actuator margins (:mod:`amb_env.sim.limits`): ``coil_current_margin`` (``1 - max |i| /
    i_lim``, both coils of each push-pull pair in ``[0, i_max]``), ``voltage_margin``
    (``1 - max |R i + L di/dt| / u_max``) and ``actuator_in_range`` (both ``>= 0``; an
    episode that leaves the range also warns once, ``ActuatorLimitWarning``: the signals
    are then a linear extrapolation).

    ## Version History

    * v1: the fleet world: a pump unit per episode from the rig's tolerance table
      (plant != the detectors' nominal model), flow 0.5-1.3 x nominal and water at
      10-60 degC drawn per episode, unit disturbances (unbalance grade and phase,
      runout). ``ideal=True`` gives v0's world exactly.
    * v0: initial version: the ideal world (the plant is the nominal model at nominal
      flow and 20 degC).
    """

    metadata = {"render_modes": ["rgb_array", "ansi"], "render_fps": 20}

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}: allowed values are {self.metadata['render_modes']}")
        self.cfg = EnvConfig.from_kwargs(kwargs)
        tune_process(self.cfg.blas_threads, self.cfg.malloc_tuning)
        self.render_mode = render_mode
        res = load_resources(self.cfg)
        self._batch = PumpBatch(self.cfg, res.params, 1, test_block=res.test_block)
        self._features = FeatureMap(self.cfg, res.extractor, res.test_block, n_runs=1)
        dict_space = self._features.space()
        self.observation_space = spaces.flatten_space(dict_space) if self.cfg.flatten else dict_space
        self._dict_space = dict_space
        self.action_space = self._make_action_space()
        self._renderer = Renderer(self.cfg) if render_mode else None
        self._last: dict[str, Any] | None = None
        self._closed = False

    def _make_action_space(self) -> spaces.Space:
        return spaces.Discrete(len(FAULT_STATES) + int(self.cfg.unknown_action))

    # ----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        check_open(self, "reset", getattr(self, "_closed", False))
        super().reset(seed=seed)
        start_episodes(self._batch, self._features, np.array([0]), [self.np_random], options)
        self._blocks = 0
        out = self._batch.step()
        obs, info = self._observe(out)
        return obs, info

    def step(self, action):
        check_open(self, "step", getattr(self, "_closed", False))
        if getattr(self, "_truth_now", None) is None:
            raise RuntimeError(f"{type(self).__name__}.step before reset: call reset() first")
        action = check_action(action, self.action_space)
        diagnosis = self._diagnosis(action)
        truth = self._truth_now
        cost = self.cfg.costs.cost(truth["state"], np.array([diagnosis]), truth["time_since_onset_s"],
                                   self.cfg.novel_states)
        self._apply_action(action)
        out = self._batch.step()
        self._blocks += 1
        obs, info = self._observe(out)
        info["diagnosis"] = DIAGNOSES[diagnosis]
        info["scored_state"] = ALL_STATES[int(truth["state"][0])]
        if self._renderer is not None:
            self._renderer.record(out, obs, diagnosis, info)
        truncated = self._blocks >= self.cfg.episode_blocks
        return obs, -float(cost[0]), False, truncated, info

    def _diagnosis(self, action: int | np.ndarray) -> int:
        """The diagnosis of a checked action (:func:`~amb_env.envs.scoring.check_action`)."""
        return int(action)

    def _apply_action(self, action) -> None:
        """Hook for the active variant (choose the next block's tones)."""

    def _observe(self, out: dict[str, np.ndarray]):
        feats = self._features.compute(out["u_test"], out["x"], out.get("i"), np.array([0]))
        self._truth_now = out
        obs: dict[str, np.ndarray] | np.ndarray = {k: v[0] for k, v in feats.items()}
        if self.cfg.flatten:  # flatten of a Dict space is an ndarray (gymnasium types it as any space's)
            obs = cast(np.ndarray, spaces.flatten(self._dict_space, obs)).astype(np.float32)
        info = truth_info(out, 0, self._blocks)
        return obs, info

    def render(self):
        if self.render_mode is None:
            return None
        if self._renderer is None:
            self._renderer = Renderer(self.cfg)
        return self._renderer.render(self.render_mode)

    def close(self) -> None:
        """Release the renderer; afterwards ``step`` and ``reset`` raise ``RuntimeError``."""
        if self._renderer is not None:
            self._renderer.close()
        self._closed = True


def start_episodes(batch: PumpBatch, features: FeatureMap, runs: np.ndarray, rngs: list, options) -> None:
    """Draw and start new episodes for ``runs`` (plant, disturbances and feature average)."""
    batch.reset_runs(runs, rngs, options)
    features.reset_runs(runs, np.array([batch.episodes[r].scenario.speed_rpm for r in runs]),
                        [batch.controllers[r] for r in runs])


#: ``info`` keys with a float value, taken as they are from a batch step's truth
_FLOAT_INFO = ("severity", "fault_severity", "onset_s", "time_since_onset_s", "speed_rpm", "time_s",
               "flow_m3h", "temperature_c", "coil_current_margin", "voltage_margin")


def truth_info(out: dict[str, np.ndarray], r: int, block: int) -> dict[str, Any]:
    """Ground-truth ``info`` of run ``r`` from a batch step."""
    s = int(out["state"][r])
    return {
        "state": ALL_STATES[s],
        "state_index": s,
        **{k: float(out[k][r]) for k in _FLOAT_INFO},
        "episode_fault": ALL_STATES[int(out["episode_fault"][r])],
        "unit_id": int(out["unit_id"][r]),
        "actuator_in_range": bool(out["actuator_in_range"][r]),
        "block": int(block),
    }


def truth_infos(out: dict[str, np.ndarray], blocks: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`truth_info` of every run of a batch step, as vector-env arrays (same values;
    state names as object arrays, like Gymnasium's ``SyncVectorEnv``)."""
    names = np.array(ALL_STATES, dtype=object)
    s = np.asarray(out["state"], dtype=np.int64)
    return {
        "state": names[s],
        "state_index": s.copy(),
        **{k: np.array(out[k], dtype=float) for k in _FLOAT_INFO},
        "episode_fault": names[np.asarray(out["episode_fault"], dtype=np.int64)],
        "unit_id": np.asarray(out["unit_id"], dtype=np.int64).copy(),
        "actuator_in_range": np.asarray(out["actuator_in_range"], dtype=bool).copy(),
        "block": np.asarray(blocks, dtype=np.int64).copy(),
    }


__all__ = ["AMBPumpEnv", "BLOCK", "FS", "start_episodes", "truth_info", "truth_infos"]
