"""Agent files run no code: crafted pickles are refused (library and scripts) without being
unpickled, every agent kind round-trips bit for bit, old pickle files load only when trusted."""

from __future__ import annotations

import base64
import io
import json
import pickle
import subprocess
import sys
import zipfile
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

from agents import (
    AgentFileError,
    AlwaysReference,
    ConfidenceInterval,
    IncompatibleSpaceError,
    MinimumResidual,
    NearestMean,
    SupervisedClassifier,
    SupervisedMLP,
    UnsafeAgentFileError,
    load_agent,
)
from agents.agent_file import PICKLE_FORMAT_VERSION, read_agent_file

ROOT = Path(__file__).resolve().parents[1]
SPACE = spaces.Dict({"multi_model": spaces.Box(-10, 10, (16,), np.float32),
                     "transfer_factor": spaces.Box(-20, 20, (16,), np.float32)})
E, T = 16, 20  # episodes x blocks of the synthetic training set


class Marker:
    """Unpickling this creates the file ``path`` (stands for any code an attacker could run)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return Path.touch, (self.path,)


def _evil(marker: Path, protocol: int = 4) -> bytes:
    return pickle.dumps(Marker(marker), protocol=protocol)


def test_the_marker_pickle_does_run_code_when_unpickled(tmp_path):
    """Control: the crafted payload of the refusal tests is live (so their ``not marker.exists()`` can fail)."""
    for protocol in (0, 4):
        pickle.loads(_evil(tmp_path / f"marker{protocol}", protocol))  # noqa: S301  (the point of the test)
        assert (tmp_path / f"marker{protocol}").exists()


@pytest.fixture(scope="module")
def data():
    """Synthetic Dict observations of four separable states, episodes with a fault from block 6."""
    rng = np.random.default_rng(0)
    state = np.zeros((E, T), np.int64)
    for e in range(E):
        state[e, 6:] = e % 4
    centre = rng.normal(0, 0.5, (4, 32))
    X = (centre[state] + rng.normal(0, 1.0, (E, T, 32))).astype(np.float32)
    obs = {"multi_model": X[..., :16].reshape(E * T, 16), "transfer_factor": X[..., 16:].reshape(E * T, 16)}
    return obs, state.ravel(), np.repeat(np.arange(E), T)


@pytest.fixture(scope="module")
def fitted(data):
    obs, y, groups = data
    return {
        "always_reference": AlwaysReference("always_reference", SPACE),
        "minimum_residual": MinimumResidual("minimum_residual", SPACE),
        "nearest_mean": NearestMean("nearest_mean", SPACE).fit(obs, y),
        "ci_multi_model": ConfidenceInterval("ci_multi_model", SPACE, key="multi_model").fit(obs, y),
        "ci_log": ConfidenceInterval("ci_log", SPACE, key="multi_model", mm_features="log").fit(obs, y),
        "ci_transfer_factor": ConfidenceInterval("ci_transfer_factor", SPACE, key="transfer_factor").fit(obs, y),
        "supervised": SupervisedClassifier("supervised", SPACE, hidden=(8,), n_mlp=2).fit(obs, y, groups=groups),
        "qda_filtered": SupervisedClassifier("qda_filtered", SPACE, families=("qda",)).fit(obs, y, groups=groups),
        "supervised_mlp": SupervisedMLP("supervised_mlp", SPACE, hidden=(8,)).fit(obs, y),
    }


def _episodes(obs):
    return {"state": np.zeros((E, T), np.int64), **{f"obs/{k}": v.reshape(E, T, -1) for k, v in obs.items()}}


def _predict(agent, obs):
    from agents.evaluation import predict_episodes

    return predict_episodes(agent, _episodes(obs))


def _rewrite(path: Path, members: dict[str, bytes | None], out: Path) -> Path:
    """Copy the zip ``path`` to ``out`` with ``members`` replaced, added or (None) removed."""
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if info.filename not in members:
                dst.writestr(info, src.read(info))
        for name, blob in members.items():
            if blob is not None:
                dst.writestr(name, blob)
    return out


def _meta(path: Path) -> dict:
    with zipfile.ZipFile(path) as zf:
        return json.loads(zf.read("meta.json"))


def test_every_kind_round_trips_bit_for_bit(fitted, data, tmp_path):
    obs, _, _ = data
    for name, agent in fitted.items():
        back = load_agent(agent.save(tmp_path / f"{name}.agent"), SPACE)
        assert type(back) is type(agent) and back.kind == agent.kind, name
        assert np.array_equal(_predict(back, obs), _predict(agent, obs)), name
        if isinstance(agent, SupervisedClassifier):
            X = np.concatenate([obs[k] for k in agent.keys], axis=1)
            assert np.array_equal(back.model.predict_proba(X), agent.model.predict_proba(X)), name
            assert back.filter == agent.filter and back.validation == agent.validation, name
            assert np.array_equal(back.class_prior, agent.class_prior), name
    assert fitted["qda_filtered"].filter is not None  # the stateful path is exercised
    assert fitted["supervised"].families == ("qda", "mlp", "qda+mlp")


@pytest.mark.parametrize("family", ["qda", "mlp", "qda+mlp"])
def test_scikit_learn_models_reload_bit_for_bit(family, data, tmp_path):
    """Every model family (pipelines, an MLP ensemble, QDA + ensemble) rebuilt from arrays and JSON."""
    obs, y, _ = data
    agent = SupervisedClassifier("s", SPACE, families=(family,), hidden=(8,), n_mlp=2, filters=()).fit(obs, y)
    back = load_agent(agent.save(tmp_path / "s.agent"), SPACE)
    X = np.concatenate([obs[k] for k in agent.keys], axis=1)
    assert type(back.model) is type(agent.model)
    assert np.array_equal(back.model.predict_proba(X), agent.model.predict_proba(X))
    assert np.array_equal(back.model.predict(X), agent.model.predict(X))
    assert np.array_equal(back.model.classes_, agent.model.classes_)


def test_model_codec_accepts_only_the_listed_types_and_attributes(fitted):
    from sklearn.linear_model import LogisticRegression

    from agents.sk_models import decode_model, encode_model

    with pytest.raises(TypeError, match="LogisticRegression cannot be saved without pickle"):
        encode_model(LogisticRegression())
    with pytest.raises(ValueError, match="'builtins.eval' is not one of the supported"):
        decode_model({"type": "builtins.eval", "params": {}, "fitted": {}})
    enc = encode_model(fitted["supervised_mlp"].model)
    enc["steps"][0][1]["fitted"]["__class__"] = "x"
    with pytest.raises(ValueError, match=r"fitted attributes \['__class__'\] are not among"):
        decode_model(enc)


def test_files_are_zips_of_json_and_plain_arrays(fitted, tmp_path):
    p = fitted["supervised"].save(tmp_path / "s.agent")
    with zipfile.ZipFile(p) as zf:
        names = zf.namelist()
    assert "meta.json" in names and all(n == "meta.json" or n.endswith(".npy") for n in names)
    with np.load(p, allow_pickle=False) as npz:  # also a valid npz: no member needs pickle
        assert all(npz[k[:-4]].dtype != object for k in names if k.endswith(".npy"))
    meta, state = read_agent_file(p)
    assert meta["kind"] == "supervised" and state["model"]["type"] in ("Pipeline", "MeanProba")


def _sb3_model(algo: str, steps: int):
    import gymnasium as gym

    from agents.sb3_agents import algo_class

    class Synthetic(gym.Env):
        observation_space, action_space = SPACE, spaces.Discrete(4)

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), float(action == 0), False, False, {}

    kw = {"ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 2}, "a2c": {}, "dqn": {"learning_starts": 50}}[algo]
    model = algo_class(algo)("MultiInputPolicy", Synthetic(), seed=0, device="cpu", **kw)
    return model.learn(steps)


@pytest.mark.parametrize(("algo", "steps"), [("ppo", 320), ("a2c", 100), ("dqn", 100)])
def test_sb3_round_trip_unpickles_nothing(algo, steps, data, tmp_path, monkeypatch):
    import cloudpickle
    import torch

    from agents.sb3_agents import SB3Agent

    obs, _, _ = data
    agent = SB3Agent(algo, _sb3_model(algo, steps), algo)
    p = agent.save(tmp_path / f"{algo}.agent")

    def refuse(*args, **kwargs):
        raise AssertionError("cloudpickle.loads called while loading an agent file")

    monkeypatch.setattr(cloudpickle, "loads", refuse)
    back = load_agent(p, SPACE)
    monkeypatch.undo()
    assert np.array_equal(_predict(back, obs), _predict(agent, obs))
    want, have = agent.model.policy.state_dict(), back.model.policy.state_dict()
    assert want.keys() == have.keys() and all(torch.equal(want[k], have[k]) for k in want)


def _sb3_with(tmp_path: Path, marker: Path, extra: dict[str, str] | None = None, every: bool = False,
              pth: bool = False) -> Path:
    """A PPO agent file whose SB3 zip has the marker pickle in its data entries (or its weights)."""
    import torch

    from agents.sb3_agents import SB3Agent

    p = SB3Agent("ppo", _sb3_model("ppo", 64), "ppo").save(tmp_path / "base_ppo.agent")
    meta = _meta(p)
    name = meta["state"]["zip"]["__bytes__"]
    with zipfile.ZipFile(p) as zf:
        blob = np.lib.format.read_array(io.BytesIO(zf.read(f"{name}.npy"))).tobytes()
    with zipfile.ZipFile(io.BytesIO(blob)) as zf:
        entries = json.loads(zf.read("data"))
    evil = {":type:": "<class 'x'>", ":serialized:": base64.b64encode(_evil(marker)).decode()}
    for k, v in list(entries.items()):
        if every and isinstance(v, dict) and ":serialized:" in v:
            entries[k] = evil
    for k in extra or {}:
        entries[k] = evil
    members = {"data": json.dumps(entries).encode()}
    if pth:
        weights = io.BytesIO()
        torch.save({"w": Marker(marker)}, weights)
        members["policy.pth"] = weights.getvalue()
    sb3 = _rewrite_bytes(blob, members)
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.frombuffer(sb3, np.uint8))
    return _rewrite(p, {f"{name}.npy": buf.getvalue()}, tmp_path / "sb3_evil.agent")


def _rewrite_bytes(blob: bytes, members: dict[str, bytes]) -> bytes:
    src, out = zipfile.ZipFile(io.BytesIO(blob)), io.BytesIO()
    with src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            dst.writestr(info, members.get(info.filename, src.read(info)))
    return out.getvalue()


def test_sb3_pickled_entries_are_replaced_or_refused(tmp_path):
    marker = tmp_path / "marker"
    back = load_agent(_sb3_with(tmp_path, marker, every=True), SPACE)  # every pickled entry replaced, none read
    assert not marker.exists() and back.kind == "sb3_ppo"
    with pytest.raises(UnsafeAgentFileError, match=r"sb3_evil\.agent.*\['evil'\].*refused"):
        load_agent(_sb3_with(tmp_path, marker, extra={"evil": ""}), SPACE)
    with pytest.raises(UnsafeAgentFileError, match=r"sb3_evil\.agent.*'policy\.pth' holds more than tensors"):
        load_agent(_sb3_with(tmp_path, marker, pth=True), SPACE)
    assert not marker.exists()


# -- refused files: (name, maker(tmp, marker, saved_agent_path) -> path, error, message) --------------------
def _legacy(tmp, marker, ok):
    meta = {"format": PICKLE_FORMAT_VERSION, "kind": "nearest_mean", "name": "evil", "observation_space": {}}
    blob = pickle.dumps({"meta": meta, "state": {"keys": Marker(marker)}}, protocol=4)
    return _write(tmp / "legacy.agent", json.dumps(meta).encode() + b"\n" + blob)


def _write(path: Path, blob: bytes) -> Path:
    path.write_bytes(blob)
    return path


def _object_npz(tmp, marker, ok):
    with open(tmp / "objects.agent", "wb") as fh:
        np.savez(fh, a=np.array([Marker(marker)], dtype=object))
    return tmp / "objects.agent"


def _object_member(tmp, marker, ok):
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.array([Marker(marker)], dtype=object), allow_pickle=True)
    return _rewrite(ok, {f"{_meta(ok)['arrays'][0]}.npy": buf.getvalue()}, tmp / "object_member.agent")


def _with_meta(tmp, ok, name, **change):
    return _rewrite(ok, {"meta.json": json.dumps(dict(_meta(ok), **change)).encode()}, tmp / name)


REFUSED = [
    ("format-1 pickle agent", _legacy, UnsafeAgentFileError, r"legacy\.agent.*pickle.*--trust-pickle"),
    ("bare pickle", lambda t, m, ok: _write(t / "bare.agent", _evil(m)), UnsafeAgentFileError, "pickle"),
    ("protocol-0 pickle", lambda t, m, ok: _write(t / "p0.agent", _evil(m, 0)), UnsafeAgentFileError, "pickle"),
    ("npz with an object array", _object_npz, UnsafeAgentFileError, r"objects\.agent.*pickled Python objects"),
    ("object array member", _object_member, UnsafeAgentFileError, "pickled Python objects"),
    ("zip with a pickled member", lambda t, m, ok: _rewrite(ok, {"state.pkl": _evil(m)}, t / "pkl.agent"),
     UnsafeAgentFileError, r"pkl\.agent.*'state\.pkl' is a pickle"),
    ("pickle named .npy", lambda t, m, ok: _rewrite(ok, {f"{_meta(ok)['arrays'][0]}.npy": _evil(m)}, t / "n.agent"),
     UnsafeAgentFileError, "is a pickle"),
    ("truncated file", lambda t, m, ok: _write(t / "cut.agent", ok.read_bytes()[: ok.stat().st_size // 2]),
     AgentFileError, r"cut\.agent: truncated or corrupt"),
    ("empty file", lambda t, m, ok: _write(t / "empty.agent", b""), AgentFileError, "not an agent file"),
    ("no meta.json", lambda t, m, ok: _rewrite(ok, {"meta.json": None}, t / "nometa.agent"), AgentFileError,
     "no meta.json"),
    ("unknown kind", lambda t, m, ok: _with_meta(t, ok, "kind.agent", kind="evil_kind"), AgentFileError,
     r"kind\.agent: unknown agent kind 'evil_kind'.*refused"),
    ("other format", lambda t, m, ok: _with_meta(t, ok, "fmt.agent", format=3), AgentFileError, "format 3"),
    ("malformed state", lambda t, m, ok: _with_meta(t, ok, "state.agent", state={"keys": ["multi_model"]}),
     AgentFileError, r"state\.agent: malformed nearest_mean"),
]


@pytest.mark.parametrize(("case", "make", "error", "match"), REFUSED, ids=[c[0] for c in REFUSED])
def test_refused_without_running_code(case, make, error, match, fitted, tmp_path):
    marker = tmp_path / "marker"
    ok = fitted["nearest_mean"].save(tmp_path / "ok.agent")
    path = make(tmp_path, marker, ok)
    with pytest.raises(error, match=match):
        load_agent(path, SPACE)
    if case != "format-1 pickle agent":  # trusting pickles never opens a zip's pickled members
        with pytest.raises(error, match=match):
            load_agent(path, SPACE, trust_pickle=True)
    assert not marker.exists()


def test_wrong_observation_space_is_refused(fitted, tmp_path):
    bad = spaces.Dict({"multi_model": spaces.Box(-10, 10, (4,), np.float32),
                       "transfer_factor": spaces.Box(-20, 20, (16,), np.float32)})
    p = fitted["nearest_mean"].save(tmp_path / "nm.agent")
    with pytest.raises(IncompatibleSpaceError, match=r"multi_model.*Re-train"):
        load_agent(p, bad)


def _old_file(agent, path: Path, state: dict) -> Path:
    """A pickle agent file exactly as written by the code before format 2."""
    meta = {"format": PICKLE_FORMAT_VERSION, "kind": agent.kind, "name": agent.name,
            "observation_space": agent.signature, "env_code": None}
    blob = pickle.dumps({"meta": meta, "state": state}, protocol=4)
    return _write(path, json.dumps(meta).encode() + b"\n" + blob)


def test_old_pickle_files_load_only_when_trusted(fitted, data, tmp_path):
    from agents.sb3_agents import SB3Agent

    obs, _, _ = data
    ci, sup = fitted["ci_multi_model"], fitted["supervised"]
    ppo = SB3Agent("ppo", _sb3_model("ppo", 64), "ppo")
    zbuf = io.BytesIO()
    ppo.model.save(zbuf)
    old = {  # the state dicts of the old code: the objects themselves
        "nearest_mean": (fitted["nearest_mean"], {"keys": ("multi_model", "transfer_factor"),
                                                  "means": fitted["nearest_mean"].means,
                                                  "scale": fitted["nearest_mean"].scale}),
        "ci": (ci, {"key": ci.key, "config": asdict(ci.config), "clf": ci.clf, "mm_features": ci.mm_features}),
        "supervised": (sup, {**sup._state_dict(), "model": sup.model}),
        "ppo": (ppo, {"algo": "ppo", "zip": zbuf.getvalue()}),
    }
    for name, (agent, state) in old.items():
        p = _old_file(agent, tmp_path / f"{name}.agent", state)
        with pytest.raises(UnsafeAgentFileError, match="--trust-pickle"):
            load_agent(p, SPACE)
        back = load_agent(p, SPACE, trust_pickle=True)
        assert np.array_equal(_predict(back, obs), _predict(agent, obs)), name
        again = load_agent(back.save(tmp_path / f"{name}_v2.agent"), SPACE)  # converted to the safe format
        assert np.array_equal(_predict(again, obs), _predict(agent, obs)), name


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def test_scripts_refuse_pickle_agents_with_exit_2(tmp_path):
    marker = tmp_path / "marker"
    evil_dir = tmp_path / "agents"
    evil_dir.mkdir()
    evil = _legacy(evil_dir, marker, None)
    for script, args in (("evaluate_episodes.py", ["--agent", str(evil)]),
                         ("benchmark_detectors.py", ["--agents", str(evil_dir), "--out", str(tmp_path / "out")])):
        r = _run(script, *args, "--episodes", "1", "--train-episodes", "1")
        assert r.returncode == 2, (script, r.stderr[-2000:])
        assert str(evil) in r.stderr and "pickle" in r.stderr and "--trust-pickle" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr and not marker.exists(), script
    assert not (tmp_path / "out").exists()  # refused before anything was rolled out or written
    bad = spaces.Dict({"multi_model": spaces.Box(-10, 10, (4,), np.float32)})
    other = NearestMean("nm", bad, keys=("multi_model",)).save(tmp_path / "other_space.agent")
    r = _run("evaluate_episodes.py", "--agent", str(other), "--episodes", "1")
    assert r.returncode == 2 and "multi_model" in r.stderr and "Re-train" in r.stderr, r.stderr[-2000:]
    for script in ("evaluate_episodes.py", "benchmark_detectors.py"):
        help_text = " ".join(_run(script, "--help").stdout.split())
        assert "--trust-pickle" in help_text and "runs arbitrary code from the file" in help_text, script
