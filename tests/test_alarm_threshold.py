"""The alarm threshold at a false-alarm rate (:mod:`agents.alarm_threshold`): the quantile rule,
the margins of healthy calibration episodes, and the false-alarm rate the thresholded detector
reaches on fresh episodes of the same plant."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from agents import SupervisedClassifier
from agents.alarm_threshold import AlarmThreshold, alarm_threshold, episode_margins, thresholded
from agents.evaluation import predict_episodes, summarize
from agents.supervised import alarm_margin

SPACE = spaces.Dict({"multi_model": spaces.Box(-10, 10, (2,), np.float32),
                     "transfer_factor": spaces.Box(-10, 10, (1,), np.float32)})
MEANS = np.array([[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])


def _episodes(rng, E, T=20, onset=6, noise=0.8, healthy=False):
    """Episode e: fault e % 4 from block ``onset`` on (every episode healthy with ``healthy``);
    overlapping Gaussian blocks, so the argmax decision raises many false alarms."""
    state = np.zeros((E, T), np.int64)
    for e in range(E):
        state[e, onset:] = 0 if healthy else e % 4
    X = MEANS[state] + rng.normal(0, noise, (E, T, 3))
    return {"obs/multi_model": X[..., :2].astype(np.float32), "obs/transfer_factor": X[..., 2:].astype(np.float32),
            "state": state, "episode_fault": np.repeat((np.arange(E) % 4)[:, None], T, axis=1),
            "time_since_onset_s": np.tile(np.arange(T) - onset, (E, 1)) * 0.1}


def _fit(batch, families=("qda",), filters=((0.3, 0.2, 0.5),)):
    E, T = batch["state"].shape
    obs = {"multi_model": batch["obs/multi_model"].reshape(E * T, 2),
           "transfer_factor": batch["obs/transfer_factor"].reshape(E * T, 1)}
    return SupervisedClassifier("supervised", SPACE, families=families, filters=filters, seed=0).fit(
        obs, batch["state"].ravel(), groups=np.repeat(np.arange(E), T))


def test_threshold_is_the_upper_quantile_and_never_below_the_argmax_decision():
    m = np.arange(1, 201, dtype=float)  # 200 margins 1..200
    thr = alarm_threshold(m, 0.05, z=0.0)
    assert np.mean(m > thr) <= 0.05 and np.mean(m >= thr) > 0.05  # the smallest such threshold
    assert alarm_threshold(-m, 0.05) == 0.0  # already below the rate: the argmax decision stands
    assert alarm_threshold(m, 0.001) == 200.0  # no threshold meets it: none of the blocks alarms
    for bad in (0.0, 1.0, -0.1):
        with pytest.raises(ValueError, match="false_alarm_rate"):
            alarm_threshold(m, bad)
    with pytest.raises(ValueError, match="no reference margins"):
        alarm_threshold(np.array([]), 0.01)


def test_bound_counts_episodes_not_blocks():
    """Ten episodes of 100 blocks: at the 3 % quantile all alarms sit in one episode, or are spread
    evenly. The episode-clustered bound keeps the spread case and moves past the clustered one;
    for spread alarms it is the binomial bound p + z sqrt(p (1 - p) / n) with n = 10 episodes."""
    rng = np.random.default_rng(0)
    base = rng.uniform(-5, -1, (10, 100))
    spread, clustered = base.copy(), base.copy()
    spread[:, :3] = np.linspace(1, 2, 30).reshape(10, 3)  # 3 % of every episode above 0
    clustered[0, :30] = np.linspace(1, 2, 30)  # 30 % of one episode
    assert alarm_threshold(spread, 0.03, z=0.0) == alarm_threshold(clustered, 0.03, z=0.0) == 0.0
    assert alarm_threshold(spread, 0.03) == 0.0  # the same share in every episode: no spread, no margin
    thr = alarm_threshold(clustered, 0.03)
    share = np.mean(clustered > thr, axis=1)
    assert thr > 0 and share.mean() + 1.645 * share.std(ddof=1) / np.sqrt(10) <= 0.03


def test_margin_is_the_log_ratio_of_the_likeliest_fault_to_reference():
    post = np.array([[0.5, 0.2, 0.3, 0.0], [0.1, 0.0, 0.0, 0.9]])
    classes = np.array([1, 0, 2, 3])  # reference found by label, not position
    assert np.allclose(alarm_margin(post, classes), [np.log(0.5 / 0.2), np.log(0.9 / 1e-300)])


def test_fresh_false_alarm_rate_is_near_the_target_and_alarms_are_a_subset():
    rng = np.random.default_rng(4)
    agent = _fit(_episodes(rng, 96))
    det = AlarmThreshold("supervised_np", agent, _episodes(rng, 32, healthy=True), 0.02)
    assert det.threshold > 0 and det.calibration_blocks == 32 * 20
    fresh = _episodes(rng, 400)
    plain, np_pred = predict_episodes(agent, fresh), predict_episodes(det, fresh)
    fa_plain = summarize(plain, fresh)["false_alarm_rate"]
    fa_np = summarize(np_pred, fresh)["false_alarm_rate"]
    # 0.02 of 640 calibration blocks of 32 episodes (correlated along an episode by the filter),
    # so the fresh rate scatters around it; the argmax decision's is several times higher
    assert fa_plain > 0.05 and fa_np < 0.045, (fa_plain, fa_np)
    assert np.all(plain[np_pred != 0] != 0)  # an alarm only where the argmax decision alarms
    # the names of the faults it calls are the argmax among the faults
    assert np.mean(np_pred[np_pred != 0] == fresh["state"][np_pred != 0]) > 0.6


def test_calibration_margins_run_each_episode_from_its_start():
    rng = np.random.default_rng(6)
    agent = _fit(_episodes(rng, 48))
    cal = _episodes(rng, 6, healthy=True)
    m = episode_margins(agent, cal)
    one = episode_margins(agent, {k: v[2:3] for k, v in cal.items()})
    assert m.shape == (6, 20) and np.allclose(m[2:3], one, rtol=0, atol=1e-12)  # episodes do not mix
    with pytest.raises(ValueError, match="healthy"):
        AlarmThreshold("x", agent, _episodes(rng, 4))
    assert set(thresholded({"supervised": agent}, cal)) == {"supervised", "supervised_np"}
    assert set(thresholded({"nearest_mean": agent}, cal)) == {"nearest_mean"}


def test_fresh_false_alarm_rate_averages_to_the_target_over_training_sets():
    """Over four training sets (seeds 0-3), 2 % target: the plain quantile (``z = 0``) averages
    0.5-2x of the target on fresh episodes, the 95 % bound stays below it (measured when written:
    quantile 0.007, 0.021, 0.015, 0.010; bound 0.003, 0.012, 0.011, 0.007; argmax 0.068-0.078)."""
    plain, bound = [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        agent = _fit(_episodes(rng, 96))
        cal, fresh = _episodes(rng, 32, healthy=True), _episodes(rng, 400)
        for z, out in ((0.0, plain), (1.645, bound)):
            det = AlarmThreshold("x", agent, cal, 0.02)
            det.threshold = alarm_threshold(episode_margins(agent, cal), 0.02, z=z)
            out.append(summarize(predict_episodes(det, fresh), fresh)["false_alarm_rate"])
    assert 0.01 <= np.mean(plain) <= 0.04, plain
    assert np.mean(bound) < np.mean(plain) and np.mean(bound) <= 0.02 and max(bound) <= 0.03, bound
