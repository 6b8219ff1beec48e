"""Hostile inputs (issue 15): one table row per input, with the exception it must raise and a
fragment of the message (which names the field / kwarg / key and the fix).

Rows: records against a rig (:func:`amb_env.records.check_plausible`), record files (size
caps, misspelt fields), environment kwargs, ``reset(options=...)``, actions, use after
``close``, ``make_vec`` and augmented model files. The environments are built once per
module (lazily: the record rows build none).
"""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import scipy.io

import amb_env  # noqa: F401  (registers the ids)
from amb_env import ACTIVE_ENV_ID, ENV_ID, FLEET_ENV_ID
from amb_env.discrepancy import ModelFileError, load_augmented, run_workflow
from amb_env.discrepancy.synth import synth_record
from amb_env.model.fleet import unit
from amb_env.model.rigs import rig
from amb_env.model.twin import TwinFileError, load_twin
from amb_env.records import RecordError, RecordWarning, check_plausible, read_record, read_truth, write_record
from amb_env.records import formats as fmt
from amb_env.sim.disturbances import DisturbanceConfig, DisturbanceGenerator
from amb_env.sim.signals import make_test_signal

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(speed_range_rpm=(2500.0, 2500.0), episode_blocks=12, onset_range_s=(0.1, 0.3))


class Context:
    """What the rows act on; every member is built on first use, once per module."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp

    @cached_property
    def rec(self):
        return synth_record(rig("A"), 1.0, seed=1)

    @cached_property
    def env(self):
        env = gym.make(ENV_ID, rig="A", **SMALL)
        env.reset(seed=0)
        return env

    @cached_property
    def active(self):
        env = gym.make(ACTIVE_ENV_ID, rig="A", **SMALL)
        env.reset(seed=0)
        return env

    @cached_property
    def fleet(self):
        return gym.make(FLEET_ENV_ID, rig="A", fleet_size=2, **SMALL)

    @cached_property
    def unit_b(self) -> str:
        return str(unit("B", 3).save(self.path("unit_B_3.json")))

    @cached_property
    def venv(self):
        venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **SMALL)
        venv.reset(seed=0)
        return venv

    def path(self, name: str) -> Path:
        return self.tmp / name


@pytest.fixture(scope="module")
def ctx(tmp_path_factory):
    c = Context(tmp_path_factory.mktemp("hostile"))
    yield c
    for name in ("env", "active", "venv", "fleet"):
        if name in c.__dict__:
            c.__dict__[name].close()


@dataclass(frozen=True)
class Case:
    id: str
    run: Callable[[Context], Any]
    exc: type[BaseException]
    fragment: str


# --- records against the rig ------------------------------------------------------------------
def _with_test_signal(spec: str, **kw) -> Callable[[Context], Any]:
    def run(c: Context):
        u = make_test_signal(spec, 0.25, **kw).generate(c.rec.n_samples)
        return check_plausible(replace(c.rec, test_signal=u), rig("A"))
    return run


def _plausible(resample: bool = False, **changes) -> Callable[[Context], Any]:
    def run(c: Context):
        new = {k: (v(c.rec) if callable(v) else v) for k, v in changes.items()}
        return check_plausible(replace(c.rec, **new), rig("A"), source="r.npz", resample=resample)
    return run


def _head(c: Context, n: int):
    return replace(c.rec, **{g: getattr(c.rec, g)[:n] for g in ("test_signal", "displacement", "current")})


# --- record files -----------------------------------------------------------------------------
def _npz_member(name: str, header: dict, data: bytes, compress: bool = False) -> Callable[[Context], Any]:
    """A record .npz whose member ``name`` has a hand-written .npy header and payload."""
    def run(c: Context):
        path = c.path(f"forged_{name}.npz")
        write_record(path, c.rec)
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(buf, header)
        with zipfile.ZipFile(path, "a", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as zf:
            zf.writestr(f"{name}.npy", buf.getvalue() + data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the duplicate zip name
            return read_record(path)
    return run


def _bomb(c: Context):
    """A real deflate bomb: 8 MB of zeros in a ~8 kB member, read with a 1 MB cap."""
    path = c.path("bomb.npz")
    np.savez_compressed(path, **{**fmt._npz_payload(c.rec), "current": np.zeros((250_000, 4))})
    return read_record(path, max_bytes=1_000_000)


def _mat_bomb(c: Context):
    """A compressed .mat whose 8 MB variable inflates from ~8 kB, read with a 1 MB cap."""
    path = c.path("bomb.mat")
    scipy.io.savemat(path, {**fmt._mat_payload(c.rec), "current": np.zeros((250_000, 4))}, do_compression=True)
    return read_record(path, max_bytes=1_000_000)


def _written(ext: str, **kw) -> Callable[[Context], Any]:
    def run(c: Context):
        return read_record(write_record(c.path(f"r{ext}"), c.rec), **kw)
    return run


def _npz_payload_edit(key_from: str, key_to: str, strict: bool = False) -> Callable[[Context], Any]:
    def run(c: Context):
        payload = fmt._npz_payload(c.rec)
        payload[key_to] = payload.pop(key_from)
        path = c.path(f"renamed_{key_to}.npz")
        np.savez(path, **payload)
        with warnings.catch_warnings():
            warnings.simplefilter("error" if strict else "ignore", RecordWarning)
            return read_record(path)
    return run


def _truth(doc: dict, **kw) -> Callable[[Context], Any]:
    def run(c: Context):
        path = c.path("r.truth.json")
        path.write_text(json.dumps(doc))
        with warnings.catch_warnings():
            warnings.simplefilter("error", RecordWarning)
            return read_truth(path, **kw)
    return run


def _csv_header_key(line: str) -> Callable[[Context], Any]:
    def run(c: Context):
        path = c.path("extra_header.csv")
        path.write_text(line + fmt._csv_text(c.rec))
        with warnings.catch_warnings():
            warnings.simplefilter("error", RecordWarning)
            return read_record(path)
    return run


# --- environments -----------------------------------------------------------------------------
def _make(**kw) -> Callable[[Context], Any]:
    return lambda c: gym.make(ENV_ID, **{**SMALL, **kw})


def _reset(options: object, which: str = "env") -> Callable[[Context], Any]:
    return lambda c: getattr(c, which).reset(seed=1, options=options)


def _step(action: object, which: str = "env") -> Callable[[Context], Any]:
    return lambda c: getattr(c, which).step(action)


def _after_close(env_id: str, what: str, vector: bool = False, workers: int = 1) -> Callable[[Context], Any]:
    def run(c: Context):
        env = (gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", num_workers=workers,
                            **SMALL) if vector else gym.make(env_id, **SMALL))
        env.reset(seed=0)
        env.close()
        return env.reset(seed=0) if what == "reset" else env.step(np.zeros(2, int) if vector else 0)
    return run


def _make_vec(**kw) -> Callable[[Context], Any]:
    return lambda c: gym.make_vec(ENV_ID, vectorization_mode="vector_entry_point", **{**SMALL, **kw})


# --- augmented model files --------------------------------------------------------------------
GOOD_MODEL = {"format": "amb-fault-gym/augmented-model", "version": 1, "rig": "A", "nominal_without": [],
              "effects": [{"name": "computation_delay", "parameters": {"delay_s": 4e-5}}], "speed_rpm": 2500.0}


def _model(doc: object = None, text: str | None = None, via_env: bool = False, **changes) -> Callable[[Context], Any]:
    def run(c: Context):
        body = text if text is not None else json.dumps(doc if doc is not None else {**GOOD_MODEL, **changes})
        path = c.path(f"model_{abs(hash(body))}.json")
        path.write_text(body)
        return gym.make(ENV_ID, model=str(path), **SMALL) if via_env else load_augmented(path)
    return run


def _effect(**e) -> list[dict]:
    return [{"name": "computation_delay", "parameters": {"delay_s": 4e-5}, **e}]


# --- twin files (issue 18): read by load_twin, unit=FILE, model=FILE ----------------------------
GOOD_TWIN = {"format": "amb-fault-gym/twin", "version": 1, "rig": "A", "nominal_without": [],
             "values": {"bearing1.g0": 5.05e-4, "shaft.E": 2.08e11}, "calibrated": [], "effects": [],
             "operating_point": {"speed_rpm": 2500.0}, "source": {}, "arrays": None}


def _twin(text: str | None = None, via: str = "load", **changes) -> Callable[[Context], Any]:
    def run(c: Context):
        body = text if text is not None else json.dumps({**GOOD_TWIN, **changes})
        path = c.path(f"twin_{abs(hash(body))}.json")
        path.write_text(body)
        if via == "unit":
            return gym.make(FLEET_ENV_ID, unit=str(path), **SMALL)
        if via == "model":
            return load_augmented(path)
        return load_twin(path)
    return run


NAN = float("nan")
CASES = [
    # records against rig A: sample rate, DFT grid, amplitudes
    Case("fs-5kHz", _plausible(fs=5000.0), RecordError, "resample to 10 kHz"),
    Case("fs-irrational-resample", _plausible(resample=True, fs=10_000 / math.pi), RecordError, "not a fraction"),
    Case("test-signal-period-333", _with_test_signal("multisine", block=333), RecordError, "periodic in 333 samples"),
    Case("test-signal-prbs-1023", _with_test_signal("prbs"), RecordError, "periodic in 1023 samples"),
    Case("test-signal-10-Hz-grid", _with_test_signal("multisine", block=1000), RecordError,
         "between the excited 20 Hz bins"),
    Case("test-signal-chirp", _with_test_signal("chirp"), RecordError, "between the excited 20 Hz bins"),
    Case("displacement-um-as-m", _plausible(displacement=lambda r: r.displacement * 1e6), RecordError,
         "x the air gap g0 = 0.0005 m of rig A"),
    Case("current-mA-as-A", _plausible(current=lambda r: r.current * 1e3), RecordError, "bias current i0 = 3.5 A"),
    Case("test-signal-beyond-bias", _plausible(test_signal=lambda r: r.test_signal * 20), RecordError,
         "field 'test_signal'"),
    Case("record-too-short", lambda c: check_plausible(_head(c, 600), rig("A")), RecordError,
         "at least 1000 samples"),
    Case("workflow-checks-first", lambda c: run_workflow(replace(c.rec, fs=5000.0), "A"), RecordError,
         "field 'fs'"),
    # record files: size caps before reading, forged headers, misspelt fields
    Case("npz-header-3GB", _npz_member("bigarr", {"descr": "<f8", "fortran_order": False,
                                                  "shape": (100_000_000, 4)}, b"\0" * 64),
         RecordError, "declared size of 3200000000 bytes"),
    Case("npz-deflate-bomb", _bomb, RecordError, "the cap is 1000000 bytes"),
    Case("npz-forged-header", _npz_member("forged", {"descr": "<f8", "fortran_order": False, "shape": (2, 4)},
                                          b"\0" * 640), RecordError, "corrupt or forged"),
    Case("npz-object-member", _npz_member("obj", {"descr": "|O", "fortran_order": False, "shape": (1,)}, b"\0" * 8),
         RecordError, "pickled"),
    Case("mat-deflate-bomb", _mat_bomb, RecordError, "in total up to variable 'current' (uncompressed)"),
    Case("mat-file-size-cap", _written(".mat", max_bytes=10_000), RecordError, "found a file size of"),
    Case("csv-file-size-cap", _written(".csv", max_bytes=10_000), RecordError, "found a file size of"),
    Case("bad-max-bytes", _written(".npz", max_bytes=0), ValueError, "max_bytes = 0"),
    Case("misspelt-required-field", _npz_payload_edit("displacement", "displacment"), RecordError,
         "rename 'displacment' to 'displacement'"),
    Case("csv-unknown-header-key-warns", _csv_header_key("# operater: bob\n"), RecordWarning,
         "unknown field(s) 'operater' ignored"),
    Case("truth-unknown-key-warns", _truth({"schema": "amb-truth/1", "n_samples": 4, "segments": [
        {"start_sample": 0, "stop_sample": 4, "state": "reference"}], "extras": {}}), RecordWarning,
         "unknown key(s) 'extras' ignored"),
    Case("truth-size-cap", _truth({"schema": "amb-truth/1"}, max_bytes=10), RecordError, "the cap is 10 bytes"),
    Case("misspelt-optional-field-warns", _npz_payload_edit("metadata", "metdata", strict=True), RecordWarning,
         "'metdata' (did you mean 'metadata'?) ignored; known fields: schema, fs,"),
    # environment kwargs: types, NaN/inf, grids, unknown names
    Case("kw-noise-scale-str", _make(noise_scale="1"), ValueError, "noise_scale = '1': must be a finite number"),
    Case("kw-episode-blocks-bool", _make(episode_blocks=True), ValueError, "episode_blocks = True"),
    Case("kw-p-no-fault-nan", _make(p_no_fault=NAN), ValueError, "p_no_fault = nan"),
    Case("kw-amplitude-inf", _make(test_amplitude_a=float("inf")), ValueError, "test_amplitude_a = inf"),
    Case("kw-speed-off-grid", _make(speed_range_rpm=(2100, 2200)), ValueError,
         "contains no speed of the model grid"),
    Case("kw-severity-off-grid", _make(severity_range=(0.21, 0.29)), ValueError,
         "contains no level of the severity grid"),
    Case("kw-speed-range-str", _make(speed_range_rpm="2500"), ValueError, "speed_range_rpm = '2500'"),
    Case("kw-speed-range-str-item", _make(speed_range_rpm=("2500", 2500)), ValueError, "speed_range_rpm[0] = '2500'"),
    Case("kw-flatten-str", _make(flatten="yes"), ValueError, "flatten = 'yes': must be True or False"),
    Case("kw-raw-decimation-float", _make(raw_decimation=10.0), ValueError, "raw_decimation = 10.0"),
    Case("kw-features-current-twice", _make(features=("current_factor", "current_factor")), ValueError,
         "must be a non-empty distinct subset of ('multi_model', 'transfer_factor', 'raw', 'current_factor', "
         "'coil_impedance')"),
    Case("kw-raw-decimation-value", _make(raw_decimation=3), ValueError, "allowed values are (1, 2, 5, 10, 25, 50)"),
    Case("kw-blas-threads-bool", _make(blas_threads=True), ValueError, "blas_threads = True"),
    Case("kw-cost-str", _make(costs={"false_alarm": "1"}), ValueError, "costs['false_alarm'] = '1'"),
    Case("kw-test-seed-negative", _make(test_seed=-1), ValueError, "test_seed = -1"),
    Case("kw-fault-menu", _make(fault_menu=("wear", "flood")), ValueError, "fault_menu"),
    Case("kw-unknown-menu-name", _make(unknown_menu=("rust",)), ValueError, "unknown_menu = ('rust',)"),
    Case("kw-unknown-menu-twice", _make(unknown_menu=("coil_short", "coil_short")), ValueError, "distinct"),
    Case("kw-unknown-menu-overlap", _make(fault_menu=("wear",), unknown_menu=("wear",)), ValueError,
         "shares ['wear'] with fault_menu"),
    Case("kw-unknown-menu-int", _make(unknown_menu=3), ValueError, "unknown_menu = 3"),
    Case("kw-unknown-action-str", _make(unknown_action="yes"), ValueError, "unknown_action = 'yes'"),
    Case("kw-cost-unknown-negative", _make(costs={"unknown": -1}), ValueError, "costs['unknown'] = -1"),
    Case("kw-unknown", _make(speed_rang_rpm=(2500, 2500)), TypeError, "did you mean 'speed_range_rpm'?"),
    Case("kw-model-missing-file", _make(model="no/such/model.json"), ValueError, "no such file"),
    # fleet kwargs (the world of AMBPump-v1)
    Case("kw-unit-negative", _make(unit=-1), ValueError, "unit = -1: must be an integer >= 0"),
    Case("kw-unit-float", _make(unit=2.5), ValueError, "unit = 2.5: must be None (the nominal model)"),
    Case("kw-unit-bool", _make(unit=True), ValueError, "unit = True"),
    Case("kw-unit-missing-file", _make(unit="no/such/unit.json"), ValueError, "no such file"),
    Case("kw-fleet-split", _make(fleet_split="validation"), ValueError, "allowed values are ('train', 'test')"),
    Case("kw-fleet-size-float", _make(fleet_size=2.0), ValueError, "fleet_size = 2.0: must be an integer >= 1"),
    Case("kw-tolerance-scale-nan", _make(tolerance_scale=NAN), ValueError, "tolerance_scale = nan"),
    Case("kw-flow-range-outside", _make(flow_range_rel=(0.4, 1.0)), ValueError, "flow_range_rel[0] = 0.4"),
    Case("kw-flow-range-off-grid", _make(flow_range_rel=(0.91, 0.99)), ValueError, "contains no level of the grid"),
    Case("kw-temperature-range-str", _make(temperature_range_c="20"), ValueError, "temperature_range_c = '20'"),
    Case("kw-ideal-str", _make(ideal="yes"), ValueError, "ideal = 'yes': must be True or False"),
    Case("kw-operating-model", _make(operating_model="linear"), ValueError,
         "operating_model = 'linear': allowed values are ('first_order', 'exact')"),
    # reset options, key by key
    Case("opt-unknown-key", _reset({"faul": "wear"}), ValueError, "unknown key 'faul' (did you mean 'fault'?)"),
    Case("opt-not-a-dict", _reset([("fault", "wear")]), ValueError, "reset options = [('fault', 'wear')]"),
    Case("opt-fault-int", _reset({"fault": 1}), ValueError, "fault = 1: allowed values are ('reference'"),
    Case("opt-test-only-fault-outside-unknown-menu", _reset({"fault": "coil_short"}), ValueError,
         "fault = 'coil_short': allowed values are ('reference', 'dry_run', 'wear', 'loose_nut')"),
    Case("opt-fault-unknown", _reset({"fault": "flood"}), ValueError, "fault = 'flood'"),
    Case("opt-severity-off-grid", _reset({"fault": "wear", "severity": 0.55}), ValueError, "severity = 0.55"),
    Case("opt-severity-str", _reset({"severity": "0.5"}), ValueError, "severity = '0.5': must be a finite number"),
    Case("opt-onset-nan", _reset({"onset_s": NAN}), ValueError, "onset_s = nan"),
    Case("opt-ramp-negative", _reset({"ramp_s": -1.0}), ValueError, "ramp_s = -1.0"),
    Case("opt-speed-off-grid", _reset({"speed_rpm": 2600.0}), ValueError, "speed_rpm = 2600.0: allowed values"),
    Case("opt-world-in-ideal", _reset({"temperature_c": 40.0}), ValueError, "needs a fleet world"),
    Case("opt-unit-random", _reset({"unit": "random"}, "fleet"), ValueError, "unit = 'random'"),
    Case("opt-unit-negative", _reset({"unit": -2}, "fleet"), ValueError, "unit = -2"),
    Case("opt-unit-missing-file", _reset({"unit": "no/such.json"}, "fleet"), ValueError, "no such file"),
    Case("opt-unit-other-rig", lambda c: c.fleet.reset(seed=1, options={"unit": c.unit_b}), ValueError,
         "is a unit of rig 'B', but rig = 'A'"),
    Case("opt-flow-off-grid", _reset({"flow_m3h": 13.5}, "fleet"), ValueError, "flow_m3h = 13.5: allowed values"),
    Case("opt-flow-str", _reset({"flow_m3h": "18"}, "fleet"), ValueError, "flow_m3h = '18': must be a finite"),
    Case("opt-temperature-off-grid", _reset({"temperature_c": 70.0}, "fleet"), ValueError, "temperature_c = 70.0"),
    Case("opt-temperature-bool", _reset({"temperature_c": True}, "fleet"), ValueError, "temperature_c = True"),
    Case("opt-vector-severity-bool", _reset({"severity": True}, "venv"), ValueError, "severity = True"),
    # actions: integers only, in range, the space named
    *(Case(f"act-{name}", _step(a), ValueError, "must be an integer in Discrete(4)")
      for name, a in [("float", 2.7), ("list", [1, 3]), ("str", "1"), ("bool", True), ("out-of-range", 4),
                      ("negative", -1), ("1d-array", np.array([1])), ("np-float", np.float64(1.0)), ("none", None)]),
    *(Case(f"act-active-{name}", _step(a, "active"), ValueError, "integer vector in MultiDiscrete([4 8])")
      for name, a in [("tone-out-of-range", [1, 8]), ("float-array", np.array([1.0, 2.0])), ("scalar", 3),
                      ("bools", [True, 1]), ("3-vector", np.array([1, 2, 3]))]),
    Case("act-vector-element-out-of-range", _step(np.array([0, 5]), "venv"), ValueError, "actions[1] = 5"),
    *(Case(f"act-vector-{name}", _step(a, "venv"), ValueError, "must be an integer array of shape (2,)")
      for name, a in [("floats", [0.5, 1]), ("bools", np.array([True, False])), ("short", np.array([1])),
                      ("str", "01")]),
    # use after close
    Case("closed-step", _after_close(ENV_ID, "step"), RuntimeError, "step after close()"),
    Case("closed-reset", _after_close(ACTIVE_ENV_ID, "reset"), RuntimeError, "reset after close()"),
    Case("closed-vector-step", _after_close(ENV_ID, "step", vector=True), RuntimeError, "step after close()"),
    Case("closed-vector-reset", _after_close(ENV_ID, "reset", vector=True), RuntimeError, "reset after close()"),
    Case("closed-sharded-step", _after_close(ENV_ID, "step", vector=True, workers=2), RuntimeError,
         "ShardedVectorEnv.step after close()"),
    # make_vec
    Case("vec-num-envs-0", _make_vec(num_envs=0), ValueError, "num_envs = 0: must be an integer >= 1"),
    Case("vec-num-envs-bool", _make_vec(num_envs=True), ValueError, "num_envs = True"),
    Case("vec-num-envs-float", _make_vec(num_envs=2.5), ValueError, "num_envs = 2.5"),
    Case("vec-num-workers-0", _make_vec(num_envs=2, num_workers=0), ValueError, "num_workers = 0"),
    Case("vec-num-workers-too-many", _make_vec(num_envs=2, num_workers=3), ValueError, "num_workers = 3"),
    # augmented model files (model=FILE)
    Case("model-list", _model([]), ModelFileError, "key '(top level)': found a JSON list"),
    Case("model-list-via-env", _model([], via_env=True), ValueError, "expected a JSON object"),
    Case("model-invalid-json", _model(text="{oops"), ModelFileError, "unreadable file"),
    Case("model-no-rig", _model({k: v for k, v in GOOD_MODEL.items() if k != "rig"}), ModelFileError,
         "key 'rig': found nothing (missing)"),
    Case("model-rig-C", _model(rig="C"), ModelFileError, "key 'rig': found 'C'"),
    Case("model-format", _model(format="x"), ModelFileError, "key 'format'"),
    Case("model-unknown-key", _model(rigg="A"), ModelFileError, "key 'rigg'"),
    Case("model-nominal-without", _model(nominal_without=["flux"]), ModelFileError, "key 'nominal_without'"),
    Case("model-nominal-without-list", _model(nominal_without=[["housing_mode"]]), ModelFileError,
         "key 'nominal_without': found [['housing_mode']]"),
    Case("model-speed-str", _model(speed_rpm="2500"), ModelFileError, "key 'speed_rpm': found '2500'"),
    Case("model-effect-name-list", _model(effects=_effect(name=["x"])), ModelFileError, "effects[0].name"),
    Case("model-unknown-effect", _model(effects=_effect(name="flux_capacitor")), ModelFileError,
         "key 'effects[0].name': found 'flux_capacitor'"),
    Case("model-unknown-parameter", _model(effects=_effect(parameters={"delay_s": 4e-5, "gain": 2.0})),
         ModelFileError, "effects[0].parameters.gain': found unknown parameter"),
    Case("model-missing-parameter", _model(effects=_effect(parameters={})), ModelFileError,
         "effects[0].parameters.delay_s': found missing parameter"),
    Case("model-parameter-str", _model(effects=_effect(parameters={"delay_s": "4e-5"})), ModelFileError,
         "expected a finite number"),
    Case("model-parameter-nan", _model(text=json.dumps({**GOOD_MODEL, "effects": _effect(
        parameters={"delay_s": NAN})})), ModelFileError, "found nan"),
    Case("model-parameter-refused", _model(effects=_effect(parameters={"delay_s": -5.0})), ModelFileError,
         "parameter 'delay_s' = -5 s is outside its physical range"),
    # tonal disturbances: DisturbanceConfig fields and the rig's blade count
    Case("dist-mains-hz-0", lambda c: DisturbanceConfig(mains_hz=0.0), ValueError, "mains_hz = 0.0"),
    Case("dist-mains-sensor-list", lambda c: DisturbanceConfig(mains_sensor_m=[1e-7]), ValueError,
         "mains_sensor_m = [1e-07]: must be a tuple"),
    Case("dist-mains-current-negative", lambda c: DisturbanceConfig(mains_current_a=(-1e-3,)), ValueError,
         "amplitudes >= 0"),
    Case("dist-blade-pass-nan", lambda c: DisturbanceConfig(blade_pass_n=NAN), ValueError, "blade_pass_n = nan"),
    Case("dist-mains-incommensurate", lambda c: DisturbanceGenerator(
        rig("A"), rig("A").nominal, DisturbanceConfig(mains_hz=31.4159), 0), ValueError, "no period of at most"),
    Case("dist-blade-count-0", lambda c: DisturbanceGenerator(
        replace(rig("A"), blade_count=0), rig("A").nominal, DisturbanceConfig(), 0), ValueError,
         "RigParams.blade_count = 0"),
    Case("twin-version", _twin(version=2), TwinFileError, "key 'version' = 2"),
    Case("twin-invalid-json", _twin(text='{"format": "amb-fault-gym/twin",'), TwinFileError, "unreadable"),
    Case("twin-rig-C", _twin(rig="C"), TwinFileError, "key 'rig' = 'C'"),
    Case("twin-unknown-row", _twin(values={"bearing1.gap": 1e-3}), TwinFileError, "key 'values.bearing1.gap'"),
    Case("twin-value-str", _twin(values={"shaft.E": "2e11"}), TwinFileError, "key 'values.shaft.E'"),
    Case("twin-value-refused", _twin(values={"bearing1.g0": -1e-3}), TwinFileError, "key 'values'"),
    Case("twin-unknown-key", _twin(extra=1), TwinFileError, "key 'extra'"),
    Case("twin-effect-unknown", _twin(effects=[{"name": "flux", "parameters": {}}]), TwinFileError,
         "key 'effects[0].name'"),
    Case("twin-effect-missing-parameter", _twin(effects=[{"name": "computation_delay", "parameters": {}}]),
         TwinFileError, "key 'effects[0].parameters.delay_s'"),
    Case("twin-via-unit", _twin(via="unit", version=3), ValueError, "key 'version' = 3"),
    Case("twin-via-model", _twin(via="model", values=[1]), TwinFileError, "key 'values'"),
    # the impeller hub joint (loose_nut)
    Case("joint-looseness-above-1", lambda c: replace(rig("A").joint, looseness=1.5), ValueError,
         "HubJointParams.looseness = 1.5: must be in [0, 1]"),
    Case("joint-stiffness-nan", lambda c: replace(rig("B").joint, loose_radial_stiffness=NAN), ValueError,
         "HubJointParams.loose_radial_stiffness = nan: must be finite and > 0"),
    Case("joint-fit-clearance-negative", lambda c: replace(rig("A").joint, fit_clearance=-1e-6), ValueError,
         "HubJointParams.fit_clearance = -1e-06: must be finite and >= 0"),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_hostile_input_is_refused_with_a_clear_message(ctx, case):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with pytest.raises(case.exc) as info:
            case.run(ctx)
    assert case.fragment in str(info.value), str(info.value)


def test_the_table_is_large_and_ids_are_unique():
    assert len(CASES) >= 30 and len({c.id for c in CASES}) == len(CASES)


def test_valid_inputs_still_pass(ctx):
    """The control group: what the checkers, SB3 and the tables' neighbours use is accepted."""
    plaus = check_plausible(ctx.rec, rig("A"))
    assert plaus.periodic and plaus.tones_hz[0] == 20.0 and plaus.tones_hz.size == 50
    cycle = np.concatenate([make_test_signal("multisine", 0.25, seed=s).generate(500) for s in range(4)])
    u = np.tile(cycle, (ctx.rec.n_samples // cycle.shape[0] + 1, 1))[: ctx.rec.n_samples]
    varying = check_plausible(replace(ctx.rec, test_signal=u), rig("A"))  # four multisines, one per block
    assert not varying.periodic and varying.tones_hz.size == 50
    for action in (np.int64(1), np.array(2), np.uint8(3), 0):
        ctx.env.step(action)
    for action in (np.array([1, 7]), [2, 3], (0, 1), np.array([3, 0], dtype=np.int32)):
        ctx.active.step(action)
    for actions in (np.array([0, 3]), [1, 2], np.array([2, 2], dtype=np.int8)):
        ctx.venv.step(actions)
    ctx.env.reset(seed=2, options={"fault": "wear", "severity": np.float32(0.5), "onset_s": 0, "speed_rpm": 2500})
    _, info = ctx.fleet.reset(seed=2, options={"unit": np.int64(1), "flow_m3h": 18, "temperature_c": np.float32(30)})
    assert (info["unit_id"], info["flow_m3h"], info["temperature_c"]) == (1, 18.0, 30.0)
    assert _model()(ctx).controller.extra_delay_s == 4e-5


def test_resampling_on_request_gives_the_rig_rate(ctx):
    up = 2
    import scipy.signal

    rec = replace(ctx.rec, fs=ctx.rec.fs * up, **{g: scipy.signal.resample_poly(getattr(ctx.rec, g), up, 1, axis=0)
                                                  for g in ("test_signal", "displacement", "current")})
    with pytest.raises(RecordError, match="resample to 10 kHz"):
        check_plausible(rec, rig("A"))
    out = check_plausible(rec, rig("A"), resample=True)
    assert out.record.fs == 10_000.0 and out.resampled_from_hz == 20_000.0 and out.periodic
    assert abs(out.record.n_samples - ctx.rec.n_samples) < 50
    np.testing.assert_array_equal(out.tones_hz, check_plausible(ctx.rec, rig("A")).tones_hz)
    res = run_workflow(rec, "A", resample=True)  # the workflow says what it resampled and evaluated
    # 40 Hz is within two resolutions of the shaft's 1x (2500 rpm = 41.7 Hz): left out, and said so
    assert res["resampled_from_hz"] == 20_000.0 and res["frequencies_hz"][:2] == [20.0, 60.0]
    assert res["named_effects"] == [] and 0.7 < res["gap_before"] < 1.5


def test_cli_refuses_a_record_at_another_rate(ctx):
    path = write_record(ctx.path("at5k.npz"), replace(ctx.rec, fs=5000.0))
    run = subprocess.run([sys.executable, str(ROOT / "scripts/discrepancy.py"), "--measured", str(path),
                          "--rig", "A", "--out", str(ctx.path("out5k"))], capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert run.returncode == 2 and "resample to 10 kHz" in run.stderr and "at5k.npz" in run.stderr
    assert not ctx.path("out5k").exists()  # refused before any work
