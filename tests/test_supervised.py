"""Supervised classifier: the episode filter (transition prior, forward recursion, stateful
predict with episode starts), the MLP ensemble and loading files of earlier versions."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from gymnasium import spaces

from agents import SupervisedClassifier, load_agent
from agents.agent_file import PICKLE_FORMAT_VERSION
from agents.baselines import ConfidenceInterval, NearestMean
from agents.evaluation import predict_episodes
from agents.supervised import (
    FILTER_GRID,
    MeanProba,
    filter_episodes,
    filter_step,
    initial_belief,
    make_model,
    transition_matrix,
)

CLASSES = np.arange(4)
PRIOR = np.array([0.5, 0.2, 0.15, 0.15])
SPACE = spaces.Dict({"multi_model": spaces.Box(-10, 10, (2,), np.float32),
                     "transfer_factor": spaces.Box(-10, 10, (1,), np.float32)})


def test_transition_matrix_keeps_the_fault_type():
    A = transition_matrix(CLASSES, onset=0.3, reset=0.1)
    assert np.allclose(A.sum(axis=1), 1.0)
    assert A[0, 0] == pytest.approx(0.7) and np.allclose(A[0, 1:], 0.1)
    assert np.allclose(A[1:, 0], 0.1) and np.allclose(np.diag(A)[1:], 0.9)
    off = A[1:, 1:] - np.diag(np.diag(A)[1:])
    assert not off.any()  # never one fault -> another
    # reference found by label, not position
    B = transition_matrix(np.array([2, 0, 1]), onset=0.2, reset=0.05)
    assert B[1, 1] == pytest.approx(0.8) and B[1, 0] == pytest.approx(0.1) and B[0, 1] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="reference"):
        transition_matrix(np.array([1, 2]), 0.1, 0.1)
    assert np.array_equal(initial_belief(np.array([2, 0, 1])), [0.0, 1.0, 0.0])


def _naive_forward(p, onset, reset, gamma):
    """Textbook forward recursion for one episode, class by class."""
    K = p.shape[1]
    A = np.array([[(1 - onset) if j == 0 else onset / (K - 1) for j in range(K)]]
                 + [[reset if j == 0 else (1 - reset) * (i == j) for j in range(K)] for i in range(1, K)])
    belief, out = np.eye(K)[0], []
    for t in range(len(p)):
        pred = np.array([sum(belief[i] * A[i, j] for i in range(K)) for j in range(K)])
        post = np.array([pred[j] * (max(p[t, j], 1e-12) / PRIOR[j]) ** gamma for j in range(K)])
        belief = post / post.sum()
        out.append(belief)
    return np.array(out)


def test_filter_episodes_is_the_forward_recursion_per_episode():
    rng = np.random.default_rng(0)
    lengths = [5, 1, 9, 3]
    p = rng.dirichlet(np.ones(4), sum(lengths))
    groups = np.repeat(np.arange(len(lengths)), lengths)
    got = filter_episodes(p, groups, CLASSES, PRIOR, 0.1, 0.05, 1.5)
    start = np.cumsum([0] + lengths)
    for e, n in enumerate(lengths):
        assert np.allclose(got[start[e]:start[e] + n], _naive_forward(p[start[e]:start[e] + n], 0.1, 0.05, 1.5))
    assert np.allclose(got.sum(axis=1), 1.0)


def test_filter_ignores_an_isolated_wrong_fault_and_follows_an_onset():
    ref, wear, dry = [0.9, 0.04, 0.03, 0.03], [0.05, 0.3, 0.6, 0.05], [0.05, 0.6, 0.3, 0.05]
    p = np.array([ref] * 5 + [wear] * 6 + [dry] + [wear] * 4)
    raw = p.argmax(axis=1)
    filt = filter_episodes(p, np.zeros(len(p), int), CLASSES, PRIOR, 0.03, 0.2, 1.0).argmax(axis=1)
    assert raw[11] == 1 and filt[11] == 2  # the single dry-run block does not flip the diagnosis
    assert (filt[:5] == 0).all() and (filt[7:] == 2).all()
    # a transient fault-looking block in reference is not a false alarm at a small onset prior
    q = np.array([ref] * 4 + [wear] + [ref] * 4)
    assert (filter_episodes(q, np.zeros(len(q), int), CLASSES, PRIOR, 0.01, 0.2, 1.0).argmax(axis=1) == 0).all()


class _FixedProba:
    """Stand-in for a fitted classifier: the posterior is the first three features, normalised
    (plus a fourth class), so the filter can be driven by hand."""

    classes_ = CLASSES

    def predict_proba(self, X):
        p = np.column_stack([np.abs(X), np.full(len(X), 0.05)])
        return p / p.sum(axis=1, keepdims=True)

    def predict(self, X):
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]


def _agent(filter_=None):
    a = SupervisedClassifier("s", SPACE, filters=())
    a.model, a.family, a.class_prior = _FixedProba(), "mlp", PRIOR
    a.filter = filter_
    return a


def _episodes(rng, E=5, T=12):
    mm = rng.uniform(0.05, 1.0, (E, T, 2)).astype(np.float32)
    tf = rng.uniform(0.05, 1.0, (E, T, 1)).astype(np.float32)
    return {"obs/multi_model": mm, "obs/transfer_factor": tf, "state": np.zeros((E, T), np.int64)}


def test_stateful_predict_matches_filter_episodes_and_resets_at_episode_start():
    rng = np.random.default_rng(1)
    ev = _episodes(rng)
    E, T = ev["state"].shape
    setting = {"onset": 0.1, "reset": 0.05, "gamma": 1.5}
    agent = _agent(setting)
    pred = predict_episodes(agent, ev)
    X = np.concatenate([ev["obs/multi_model"], ev["obs/transfer_factor"]], axis=2).reshape(E * T, -1)
    want = filter_episodes(agent.model.predict_proba(X), np.repeat(np.arange(E), T), CLASSES, PRIOR,
                           *setting.values()).argmax(axis=1)
    assert np.array_equal(pred.ravel(), want)
    assert not np.array_equal(pred, predict_episodes(_agent(None), ev))  # the filter changes decisions
    # one episode after another in a single stream: episode_start clears the belief
    state, second = None, []
    for e in (0, 1):
        for t in range(T):
            o = {"multi_model": ev["obs/multi_model"][e, t], "transfer_factor": ev["obs/transfer_factor"][e, t]}
            a, state = agent.predict(o, state=state, episode_start=np.array([t == 0]))
            if e == 1:
                second.append(int(a))
    assert second == pred[1].tolist()
    with pytest.raises(ValueError, match="state of shape"):
        two = {"multi_model": ev["obs/multi_model"][:2, 0], "transfer_factor": ev["obs/transfer_factor"][:2, 0]}
        agent.predict(two, state=np.full((3, 4), 0.25))


def test_fit_chooses_the_filter_on_held_out_episodes_and_round_trips(tmp_path):
    rng = np.random.default_rng(2)
    E, T = 32, 20
    state = np.zeros((E, T), np.int64)
    for e in range(E):  # episode e: fault e % 4 from block 6 on
        state[e, 6:] = e % 4
    means = np.array([[0, 0, 0], [1.2, 0, 0], [0, 1.2, 0], [0, 0, 1.2]])
    X = means[state] + rng.normal(0, 0.8, (E, T, 3))  # noisy blocks: filtering pays
    obs = {"multi_model": X[..., :2].reshape(E * T, 2), "transfer_factor": X[..., 2:].reshape(E * T, 1)}
    groups = np.repeat(np.arange(E), T)
    agent = SupervisedClassifier("s", SPACE, families=("qda",), filters=FILTER_GRID).fit(
        obs, state.ravel(), groups=groups)
    assert agent.filter is not None, (agent.validation, agent.filter_validation)
    assert agent.filter_validation["qda"] > agent.validation["qda"]
    assert set(agent.filter) == {"onset", "reset", "gamma"}
    assert np.allclose(agent.class_prior, np.bincount(state.ravel(), minlength=4) / state.size)
    ev = {"obs/multi_model": X[..., :2].astype(np.float32), "obs/transfer_factor": X[..., 2:].astype(np.float32),
          "state": state}
    back = load_agent(agent.save(tmp_path / "s.agent"))
    assert back.filter == agent.filter and np.array_equal(predict_episodes(back, ev), predict_episodes(agent, ev))
    none = SupervisedClassifier("s", SPACE, families=("qda",), filters=()).fit(obs, state.ravel(), groups=groups)
    assert none.filter is None and none.filter_validation == {}
    assert np.mean(predict_episodes(agent, ev) == state) > np.mean(predict_episodes(none, ev) == state)
    # separable blocks whose state jumps at random: the filter cannot beat the block decision
    jump = rng.integers(0, 4, (E, T))
    Xj = means[jump] * 5 + rng.normal(0, 0.1, (E, T, 3))
    oj = {"multi_model": Xj[..., :2].reshape(E * T, 2), "transfer_factor": Xj[..., 2:].reshape(E * T, 1)}
    plain = SupervisedClassifier("s", SPACE, families=("qda",)).fit(oj, jump.ravel(), groups=groups)
    assert plain.validation["qda"] == 1.0 and plain.filter is None


def test_mlp_ensemble_averages_networks_of_consecutive_seeds():
    m = make_model("mlp", 5, (4,), n_mlp=3)
    assert isinstance(m, MeanProba) and [p[-1].random_state for p in m.members] == [5, 6, 7]
    assert make_model("mlp", 5, (4,)).steps[-1][1].random_state == 5
    both = make_model("qda+mlp", 0, (4,), n_mlp=2)
    assert isinstance(both.members[1], MeanProba) and len(both.members[1].members) == 2


def test_files_of_earlier_versions_load_without_filter(tmp_path):
    """A (pickle) file written before the filter (no filter, class prior or n_mlp keys) acts block by block."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(200, 3)) + np.repeat(np.eye(4, 3) * 3, 50, axis=0)
    y = np.repeat(np.arange(4), 50)
    model = make_model("qda", 0).fit(X, y)
    old_state = {"keys": ("multi_model", "transfer_factor"), "families": ("qda", "mlp", "qda+mlp"),
                 "hidden": (64, 64), "seed": 0, "family": "qda", "validation": {"qda": 0.9}, "model": model}
    meta = {"format": PICKLE_FORMAT_VERSION, "kind": "supervised", "name": "supervised",
            "observation_space": _agent().signature, "env_code": None}
    path = tmp_path / "old.agent"
    path.write_bytes(json.dumps(meta).encode() + b"\n" + pickle.dumps({"meta": meta, "state": old_state}, protocol=4))
    back = load_agent(path, SPACE, trust_pickle=True)  # a pickle of an earlier version: only when trusted
    assert back.filter is None and back.n_mlp == 1 and back.family == "qda"
    o = {"multi_model": X[:, :2], "transfer_factor": X[:, 2:]}
    a, state = back.predict(o, state=None, episode_start=np.ones(len(X), bool))
    assert np.array_equal(a, model.predict(X)) and state is None


def test_filter_step_normalises_and_floors_zero_posteriors():
    A = transition_matrix(CLASSES, 0.1, 0.05)
    b = filter_step(np.tile(initial_belief(CLASSES), (2, 1)), np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]]),
                    PRIOR, A, 1.0)
    assert np.allclose(b.sum(axis=1), 1.0) and np.isfinite(b).all() and (b > 0).all()
    assert b[0].argmax() == 0 and b[1].argmax() == 1


@pytest.mark.parametrize("make", [
    lambda: SupervisedClassifier("s", SPACE, filters=()),
    lambda: NearestMean("nm", SPACE),
    lambda: ConfidenceInterval("ci", SPACE, key="transfer_factor"),
])
def test_predict_before_fit_names_the_fix(make):
    obs = {"multi_model": np.zeros((3, 2), np.float32), "transfer_factor": np.zeros((3, 1), np.float32)}
    with pytest.raises(RuntimeError, match=r"call fit\(\) or load a saved agent first"):
        make().predict(obs)
