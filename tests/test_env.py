"""Environment conformance: Gymnasium and SB3 checkers, determinism, vector equality, errors."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import amb_env  # noqa: F401  (registers the ids)
from amb_env import ACTIVE_ENV_ID, ENV_ID, FLEET_ACTIVE_ENV_ID, FLEET_ENV_ID

SMALL = dict(speed_range_rpm=(2500.0, 2500.0), episode_blocks=12, onset_range_s=(0.1, 0.3))


@pytest.fixture(scope="module")
def env_a():
    env = gym.make(ENV_ID, rig="A", **SMALL)
    yield env
    env.close()


def _rollout(env, seed: int, n: int = 8, options=None):
    obs, info = env.reset(seed=seed, options=options)
    trace = [(obs, info)]
    for k in range(n):
        obs, r, term, trunc, info = env.step(k % 4)
        trace.append((obs, r, term, trunc, info))
    return trace


def _equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    if isinstance(a, float) and np.isnan(a):
        return isinstance(b, float) and np.isnan(b)
    return a == b


@pytest.mark.parametrize("env_id", [ENV_ID, ACTIVE_ENV_ID])
@pytest.mark.parametrize("rig", ["A", "B"])
def test_gymnasium_env_checker_passes_with_warnings_as_errors(env_id, rig):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, rig=rig, **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_sb3_env_checker_passes():
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(ENV_ID, rig="A", flatten=True, **SMALL)
    check_env(env.unwrapped, warn=True)


def test_same_seed_same_rollout_different_seed_differs(env_a):
    t1, t2, t3 = _rollout(env_a, 7), _rollout(env_a, 7), _rollout(env_a, 8)
    assert _equal(t1, t2)
    assert not _equal(t1, t3)


def test_env_pickles_and_unpickled_env_reproduces(env_a):
    t1 = _rollout(env_a, 3)
    clone = pickle.loads(pickle.dumps(env_a))
    assert _equal(t1, _rollout(clone, 3))


def test_forced_scenario_and_truth_info(env_a):
    obs, info = env_a.reset(seed=0, options=dict(fault="wear", severity=0.6, onset_s=0.2, ramp_s=0.0))
    assert info["episode_fault"] == "wear" and info["fault_severity"] == pytest.approx(0.6)
    states = [info["state"]]
    for _ in range(8):
        obs, r, term, trunc, info = env_a.step(0)
        states.append(info["state"])
        assert not term
    assert states[0] == "reference" and states[-1] == "wear"
    assert info["time_since_onset_s"] > 0


def test_truncation_at_episode_length(env_a):
    env_a.reset(seed=1)
    for k in range(SMALL["episode_blocks"]):
        _, _, term, trunc, _ = env_a.step(0)
        assert not term
        assert trunc == (k == SMALL["episode_blocks"] - 1)


def test_rewards_follow_cost_matrix(env_a):
    env_a.reset(seed=0, options=dict(fault="dry_run", severity=1.0, onset_s=10.0))  # no onset in episode
    _, r_ok, *_ = env_a.step(0)
    _, r_fa, *_ = env_a.step(2)
    assert r_ok == 0.0 and r_fa == -1.0


@pytest.mark.numerics  # bitwise batched vs single: rerun on a 2nd BLAS kernel by tools/test.sh
def test_native_vector_env_matches_single_envs_and_sb3_vec_envs():
    from stable_baselines3.common.vec_env import DummyVecEnv

    n, seed, steps = 3, 11, 14  # > episode_blocks: crosses an autoreset
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", rig="A", **SMALL)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, _ = venv.reset(seed=seed)
    vec_mm = [obs["multi_model"].copy()]
    for k in range(steps):
        obs, *_ = venv.step(np.full(n, k % 4))
        vec_mm.append(obs["multi_model"].copy())
    dummy = DummyVecEnv([lambda: gym.make(ENV_ID, rig="A", **SMALL) for _ in range(n)])
    dummy.seed(seed)
    o = dummy.reset()
    sb3_mm = [o["multi_model"].copy()]
    for k in range(steps):
        o, *_ = dummy.step(np.full(n, k % 4))
        sb3_mm.append(o["multi_model"].copy())
    # bitwise: a run's simulation and features do not depend on the batch (one BLAS product per
    # run with the same shapes, BlockSimulator._advance_runs): the same computation path
    np.testing.assert_array_equal(np.array(vec_mm), np.array(sb3_mm))


@pytest.mark.numerics  # bitwise batched vs single, as above
def test_sharded_vector_env_equals_in_process_and_flat_equals_single():
    """num_workers = 2 (two processes) gives the in-process batch's trajectories, infos
    included; the batched flatten equals gymnasium's flatten of single envs."""
    n, seed, steps = 5, 3, 14  # crosses an autoreset (episode_blocks = 12)
    kw = dict(vectorization_mode="vector_entry_point", rig="A", flatten=True, **SMALL)
    one = gym.make_vec(ENV_ID, num_envs=n, **kw)
    two = gym.make_vec(ENV_ID, num_envs=n, num_workers=2, **kw)
    try:
        a, b = one.reset(seed=seed), two.reset(seed=seed)
        assert np.array_equal(a[0], b[0])  # bitwise here and below: the same code in two processes
        single = gym.make(ENV_ID, rig="A", flatten=True, **SMALL)
        assert np.array_equal(single.reset(seed=seed + 3)[0], a[0][3])
        resets = 0
        for k in range(steps):
            act = np.full(n, k % 4)
            ra, rb = one.step(act), two.step(act)
            resets += "final_obs" in ra[4]
            for x, y in zip(ra[:4], rb[:4], strict=True):
                assert np.array_equal(x, y)
            assert ra[4].keys() == rb[4].keys()
            for key in ra[4]:
                if ra[4][key].dtype != object:
                    assert np.array_equal(ra[4][key], rb[4][key]), key
                elif key == "state":
                    assert list(ra[4][key]) == list(rb[4][key])
        assert resets == 1
        # a second reset drops the blocks the worker simulated ahead of the caller
        a, b = one.reset(seed=seed + 7), two.reset(seed=seed + 7)
        assert np.array_equal(a[0], b[0])
        for k in range(3):
            act = np.full(n, (k + 1) % 4)
            for x, y in zip(one.step(act)[:4], two.step(act)[:4], strict=True):
                assert np.array_equal(x, y)
    finally:
        two.close()
    with pytest.raises(ValueError, match="num_workers"):
        gym.make_vec(ENV_ID, num_envs=2, num_workers=3, **kw)
    with pytest.raises(ValueError, match="rig = 'C'"):  # a worker's error reaches the caller
        gym.make_vec(ENV_ID, num_envs=2, num_workers=2, **{**kw, "rig": "C"})


@pytest.mark.parametrize("kwargs, match", [
    (dict(rig="C"), "rig"),
    (dict(severity_range=(0.0, 1.5)), "severity_range"),
    (dict(costs={"false_alarm": -1.0}), "false_alarm"),
    (dict(costs={"bogus": 1.0}), "bogus"),
    (dict(features=("multi_model", "spectrogram")), "features"),
    (dict(fault_menu=("dry_run", "flood")), "fault_menu"),
])
def test_bad_kwargs_name_the_kwarg_and_allowed_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **{**SMALL, **kwargs})


def test_flat_and_raw_variants():
    env = gym.make(ENV_ID, rig="A", flatten=True, features=("multi_model", "raw"), raw_decimation=25, **SMALL)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    assert env.observation_space.contains(obs)


def test_render_modes():
    env = gym.make(ENV_ID, rig="A", render_mode="rgb_array", **SMALL)
    env.reset(seed=0)
    env.step(0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    env_t = gym.make(ENV_ID, rig="A", render_mode="ansi", **SMALL)
    env_t.reset(seed=0)
    env_t.step(1)
    assert "diagnosis=dry_run" in env_t.render()


def test_registration_resolves_and_is_idempotent():
    """The ids resolve to the env classes and the vector factory; registering again (a
    re-import, as in SubprocVecEnv or Dask workers) keeps the one spec and warns nothing."""
    import importlib

    from gymnasium.envs.registration import load_env_creator

    from amb_env.envs.active import AMBPumpActiveEnv
    from amb_env.envs.ambpump import AMBPumpEnv
    from amb_env.envs.entry import make_vector_env

    spec, active = gym.spec(ENV_ID), gym.spec(ACTIVE_ENV_ID)
    assert load_env_creator(spec.entry_point) is AMBPumpEnv
    assert spec.vector_entry_point == "amb_env.envs.entry:make_vector_env"
    assert load_env_creator(spec.vector_entry_point) is make_vector_env
    assert load_env_creator(active.entry_point) is AMBPumpActiveEnv and active.vector_entry_point is None
    assert spec.disable_env_checker is False
    ours = sorted(k for k in gym.registry if k.startswith("amb_env/"))
    assert ours == sorted([ENV_ID, ACTIVE_ENV_ID, FLEET_ENV_ID, FLEET_ACTIVE_ENV_ID])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        amb_env._register()
        importlib.reload(amb_env)
    assert [str(w.message) for w in caught] == []  # gymnasium warns "Overriding environment ..."
    assert sorted(k for k in gym.registry if k.startswith("amb_env/")) == ours
    assert gym.spec(ENV_ID) is spec and gym.spec(ACTIVE_ENV_ID) is active  # not replaced


KILLED_PARENT = """
import time, numpy as np, gymnasium as gym, amb_env
v = gym.make_vec("amb_env/AMBPump-v0", num_envs=4, vectorization_mode="vector_entry_point",
                 num_workers=2, rig="A", episode_blocks=6)
v.reset(seed=0)
v.step(np.zeros(4, dtype=np.int64))
print("ready", flush=True)
time.sleep(300)
"""


def test_sharded_worker_ends_with_a_killed_parent(group_gone):
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", KILLED_PARENT], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert group_gone(proc.pid), "the worker process outlived its killed parent"


def test_vector_env_step_before_reset_names_the_fix():
    venv = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", rig="A", **SMALL)
    with pytest.raises(RuntimeError, match=r"step before reset: call reset\(\) first"):
        venv.step(np.zeros(2, np.int64))
    venv.close()


def test_raw_features_without_currents_name_the_field():
    env = gym.make(ENV_ID, rig="A", features=("multi_model", "raw"), raw_decimation=25, **SMALL)
    env.reset(seed=0)
    blocks = np.zeros((1, 500, 4))
    with pytest.raises(ValueError, match=r"features include 'raw' but i \(coil currents \[A\]\) is None"):
        env.unwrapped._features.compute(blocks, blocks, None, np.array([0]))
    env.close()


def test_fault_reaches_the_episode_disturbances(env_a):
    """A forced dry run at s = 1 from the start: the episode's disturbance row has no
    broadband hydraulic force and no blade pass after the onset (the plant schedule's levels)."""
    env_a.reset(seed=3, options={"fault": "dry_run", "severity": 1.0, "onset_s": 0.0, "ramp_s": 0.0})
    dist = env_a.unwrapped._batch._dist
    levels = int(np.sum(dist.seg_start[0] != np.iinfo(np.int64).max))
    assert levels >= 1
    assert np.all(dist.seg_gain[0, levels - 1, :2] == 0) and np.all(dist.seg_coef[0, levels - 1, 4:] == 0)
    assert np.all(dist.seg_gain[0, levels - 1, 2:] > 0)  # the sensor noise stays
