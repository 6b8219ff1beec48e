"""Agents: baselines beat the floor, predict on single/batched obs, save/load, space refusal, metrics."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from agents import BASELINES, IncompatibleSpaceError, SupervisedClassifier, SupervisedMLP, fit_baselines, load_agent
from agents.benchmark import env_kwargs_for, records
from agents.episodes import eval_seed, flat_blocks, get_env, train_seed
from agents.evaluation import metrics, predict_episodes
from agents.supervised import FAMILIES, episode_ids, validation_mask

SMALL = env_kwargs_for("A", 24, {"speed_range_rpm": (2500.0, 2500.0), "onset_range_s": (0.1, 0.15),
                                 "p_incipient": 0.0})
INLINE = {"out_dir": None, "executor": "local", "workers": 0, "progress": False}


@pytest.fixture(scope="module")
def train():
    return records(SMALL, 16, 0, True, INLINE)


@pytest.fixture(scope="module")
def data(train):
    ev = records(SMALL, 8, 0, False, INLINE)
    space = get_env(SMALL).observation_space
    obs, truth = flat_blocks(train)
    return space, fit_baselines(space, obs, truth), ev


def test_seed_sets_are_disjoint():
    ev = {eval_seed(s, i) for s in range(3) for i in range(50)}
    tr = {train_seed(s, i) for s in range(3) for i in range(50)}
    assert not ev & tr
    with pytest.raises(ValueError):
        eval_seed(10_000, 0)


def test_baselines_beat_always_reference(data):
    _, agents, ev = data
    acc = {n: metrics(predict_episodes(a, ev), ev)["accuracy"] for n, a in agents.items()}
    for name in ("nearest_mean", "ci_transfer_factor", "supervised"):
        assert acc[name] > acc["always_reference"] + 0.1, acc


def test_supervised_beats_floor_clearly(data):
    _, agents, ev = data
    m = {n: metrics(predict_episodes(agents[n], ev), ev) for n in ("always_reference", "supervised")}
    sup, floor = m["supervised"], m["always_reference"]
    assert sup["accuracy"] > floor["accuracy"] + 0.4, m  # 0.82 vs 0.31 when written
    assert sup["macro_f1"] > 0.7, m
    assert agents["supervised"].family in FAMILIES and set(agents["supervised"].validation) == set(FAMILIES)


def test_supervised_validation_holds_out_whole_balanced_episodes(train):
    _, truth = flat_blocks(train)
    E, T = train["state"].shape
    groups = episode_ids(truth["time_s"])
    assert np.array_equal(groups, np.repeat(np.arange(E), T))
    held = validation_mask(groups)
    per_episode = held.reshape(E, T)
    assert (per_episode.all(axis=1) | ~per_episode.any(axis=1)).all()  # whole episodes
    held_eps = np.flatnonzero(per_episode[:, 0])
    assert held_eps.size == E // 4
    assert sorted(train["episode_fault"][held_eps, 0].tolist()) == [0, 1, 2, 3]


def test_supervised_deterministic_legacy_mlp_and_small_sets(train, data, tmp_path):
    space, agents, ev = data
    obs, truth = flat_blocks(train)
    again = fit_baselines(space, obs, truth, names=("supervised",))["supervised"]
    assert again.validation == agents["supervised"].validation
    assert np.array_equal(predict_episodes(again, ev), predict_episodes(agents["supervised"], ev))
    mlp = SupervisedMLP("supervised_mlp", space).fit(obs, truth["state"])
    back = load_agent(mlp.save(tmp_path / "mlp.agent"), space)
    assert back.kind == "supervised_mlp" and back.family == "mlp"
    assert np.array_equal(predict_episodes(back, ev), predict_episodes(mlp, ev))
    few = {k: v[: 8 * SMALL["episode_blocks"]] for k, v in obs.items()}
    with pytest.warns(UserWarning, match="no validation split"):
        small = SupervisedClassifier("s", space).fit(few, truth["state"][: len(few["multi_model"])],
                                                     groups=episode_ids(truth["time_s"][: len(few["multi_model"])]))
    assert small.family == FAMILIES[0] and small.validation == {} and small.filter is None


def test_predict_single_and_batched(data):
    _, agents, ev = data
    o = {k[4:]: v[:, 5] for k, v in ev.items() if k.startswith("obs/")}
    for agent in agents.values():
        batch, _ = agent.predict(o)
        singles = [agent.predict({k: v[j] for k, v in o.items()})[0] for j in range(len(batch))]
        assert np.array_equal(batch, singles)
        assert np.ndim(singles[0]) == 0


def test_save_load_round_trip_and_refusal(data, tmp_path):
    space, agents, ev = data
    bad = spaces.Dict({"multi_model": spaces.Box(-10, 10, (4,), np.float32),
                       "transfer_factor": spaces.Box(-20, 20, (16,), np.float32)})
    for name in BASELINES:
        p = agents[name].save(tmp_path / f"{name}.agent")
        back = load_agent(p, space)
        assert np.array_equal(predict_episodes(back, ev), predict_episodes(agents[name], ev)), name
        if name not in ("always_reference", "ci_transfer_factor"):
            with pytest.raises(IncompatibleSpaceError, match="multi_model"):
                load_agent(p, bad)


def test_metrics_definitions():
    E, T = 2, 6
    batch = {"state": np.array([[0, 0, 2, 2, 2, 2], [0] * 6]),
             "episode_fault": np.array([[2] * 6, [0] * 6]),
             "fault_severity": np.array([[0.6] * 6, [0.0] * 6]),
             "speed_rpm": np.full((E, T), 2500.0),
             "time_since_onset_s": np.array([[np.nan, np.nan, .02, .07, .12, .17], [np.nan] * 6])}
    pred = np.array([[0, 1, 0, 0, 2, 2], [0, 0, 0, 3, 0, 0]])
    m = metrics(pred, batch)
    assert m["accuracy"] == pytest.approx(8 / 12)
    assert m["detection_delay_median_blocks"] == 2.0
    assert m["detection_delay_median_s"] == pytest.approx(0.12)
    assert m["false_alarm_rate"] == pytest.approx(2 / 8)
    assert m["missed_detection_rate"] == 0.0
    assert np.asarray(m["confusion"]).sum() == 12
    assert set(m["by_severity"]) == {"none", "0.5-0.7"}
    miss = metrics(np.zeros((E, T), int), batch)
    assert miss["missed_detection_rate"] == 1.0 and miss["detection_delay_median_blocks"] is None


def test_sb3_check_env_and_vec_adapter(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env

    from agents.sb3_agents import SB3Agent, make_native_vec_env

    check_env(get_env(SMALL).unwrapped, warn=True)
    venv = make_native_vec_env(SMALL, 2, train_seed(0, 0))
    obs = venv.reset()
    assert obs["multi_model"].shape == (2, 16)
    for _ in range(SMALL["episode_blocks"]):
        venv.step_async(np.zeros(2, int))
        obs, rew, done, infos = venv.step_wait()
    assert done.all() and "terminal_observation" in infos[0] and infos[0]["TimeLimit.truncated"]
    model = PPO("MultiInputPolicy", venv, n_steps=8, batch_size=16, seed=0, device="cpu")
    agent = SB3Agent("ppo", model, "ppo")
    p = agent.save(tmp_path / "ppo.agent")
    back = load_agent(p, get_env(SMALL).observation_space)
    o = {k: v.copy() for k, v in obs.items()}
    assert np.array_equal(back.predict(o)[0], agent.predict(o)[0])
    venv.close()
