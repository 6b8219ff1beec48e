"""The severity study's pieces (issue 20): causal aggregation, recalibrated intervals, the logit
target, the oracle's episode sets."""

from __future__ import annotations

import numpy as np
import pytest

from agents.heads import EnsembleSeverity, severity_interval
from agents.severity_study import AggregatedSeverity, running_median


def test_running_median_is_causal_and_restarts_with_the_diagnosis():
    rng = np.random.default_rng(3)
    est = rng.random((3, 12))
    diag = np.ones((3, 12), int)
    diag[1, 6:] = 2  # a new diagnosis starts a new run
    out = running_median(est, diag, 4)
    assert out[0, 5] == np.median(est[0, 2:6]) and out[0, 1] == np.median(est[0, :2])
    assert out[1, 6] == est[1, 6] and out[1, 7] == np.median(est[1, 6:8])
    later = est.copy()
    later[:, 8:] += 5.0  # the future does not move the past
    np.testing.assert_array_equal(running_median(later, diag, 4)[:, :8], out[:, :8])
    est[2, 3] = np.nan  # a block without an estimate (diagnosed healthy) is skipped
    assert np.isnan(running_median(est, diag, 1)[2, 3]) and running_median(est, diag, 3)[2, 4] == np.median(
        est[2, [2, 4]])
    np.testing.assert_array_equal(running_median(est, diag, 1)[0], est[0])
    with pytest.raises(ValueError, match="window = 0"):
        running_median(est, diag, 0)


def _toy_batch(E: int, T: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Stacked episodes: state ``i % 4`` from block 5 on, one severity per episode, a feature
    that moves with it along the fault's own direction (plus block noise)."""
    state = np.zeros((E, T), int)
    sev = np.zeros((E, T))
    X = rng.normal(0, 0.05, (E, T, 4))
    for e in range(E):
        f, s = e % 4, float(rng.choice(np.round(np.arange(0.2, 1.01, 0.1), 1)))
        if f:
            state[e, 5:], sev[e, 5:] = f, s
            X[e, 5:, f - 1] += 2 * s
    tso = np.where(state > 0, (np.arange(T) - 5)[None, :] * 0.1, -1.0)
    return {"state": state, "severity": sev, "fault_severity": sev.max(axis=1, keepdims=True) * (state > 0),
            "time_since_onset_s": tso, "obs/feat": X.astype(np.float32), "onset_s": np.full((E, T), 0.5),
            "speed_rpm": np.full((E, T), 2500.0), "episode_fault": np.tile((np.arange(E) % 4)[:, None], (1, T)),
            "time_s": np.tile(np.arange(T) * 0.1 + 0.1, (E, 1))}


def test_aggregated_intervals_reproduce_the_head_at_window_1_and_cover_after_aggregation():
    from agents.episodes import flat_blocks
    from agents.severity_study import fit_severity_heads

    rng = np.random.default_rng(4)
    tb = _toy_batch(96, 20, rng)
    kb = _toy_batch(64, 20, rng)
    head = fit_severity_heads(tb, ("feat",), 0, ("bank",))["bank"]  # (the ensemble: 2 min under load)
    one = AggregatedSeverity(head, 1).calibrate(tb)
    np.testing.assert_allclose(one.q, head.q, rtol=1e-12)  # the same calibration blocks and errors
    obs, truth = flat_blocks(kb)
    est, lo, hi = severity_interval(head, obs, truth["state"])
    info = one.details(kb, kb["state"])
    for a, b in ((est, "severity"), (lo, "severity_low"), (hi, "severity_high")):
        np.testing.assert_allclose(info[b].reshape(-1), a, rtol=0, atol=1e-12, equal_nan=True)
    agg = AggregatedSeverity(head, 8).calibrate(tb).details(kb, kb["state"])
    ok = (kb["state"] > 0) & (kb["time_since_onset_s"] >= 0.6)
    s = kb["severity"][ok]
    cover = np.mean((agg["severity_low"][ok] <= s + 1e-9) & (s <= agg["severity_high"][ok] + 1e-9))
    assert 0.8 <= cover <= 1.0
    assert np.mean(np.abs(agg["severity"][ok] - s)) <= np.mean(np.abs(info["severity"][ok] - s)) + 0.01


def test_logit_target_round_trips_and_is_checked():
    rng = np.random.default_rng(5)
    b = _toy_batch(48, 12, rng)
    sel = b["time_since_onset_s"] >= 0
    obs = {"feat": b["obs/feat"][sel]}
    st, sev = b["state"][sel], b["severity"][sel]
    h = EnsembleSeverity(("feat",), n_members=2, target="logit").fit(obs, st, sev, obs, st, sev)
    est, _ = h.point(obs, st)
    assert np.all((est > 0) & (est < 1)) and np.mean(np.abs(est - sev)) < 0.1
    g = EnsembleSeverity.from_state(h.state())
    np.testing.assert_array_equal(g.point(obs, st)[0], est)
    old = {k: v for k, v in h.state().items() if k != "target"}  # a file from before the option
    assert EnsembleSeverity.from_state(old).target == "linear"
    with pytest.raises(ValueError, match="target = 'log'"):
        EnsembleSeverity(("feat",), target="log")


def test_oracle_sets_use_training_seeds_and_the_evaluation_set_of_their_unit():
    from agents.episodes import TRAIN_SEED_BASE
    from agents.severity_bench import oracle_specs
    from agents.unknown_study import unit_specs

    kw = {"rig": "A", "unit": "random", "fleet_split": "train", "fleet_size": 8, "features": ("multi_model",)}
    units = (1, 2, 3, 4, 6, 7, 8, 9)
    train, known = oracle_specs(kw, "/x/unit_A_3.json", 2, len(units), 12, 64, 0, 5)
    assert [s.seed for s in train] == [TRAIN_SEED_BASE + i for i in range(12)]
    fleet = [s for s in unit_specs(64, 5, kw, ("reference", "dry_run", "wear", "loose_nut"), units, False)
             if s.options["unit"] == 3]
    assert [(s.index, s.seed, s.options["fault"]) for s in known] == [
        (s.index, s.seed, s.options["fault"]) for s in fleet] and len(known) == 8
    for s in train + known:
        assert s.env_kwargs["unit"] == s.env_kwargs["model"] == "/x/unit_A_3.json"
        assert "fleet_split" not in s.env_kwargs and "unknown_menu" not in s.env_kwargs
    assert all(s.seed < TRAIN_SEED_BASE for s in known)


def test_script_choices_match_the_package():
    from agents.severity_bench import STRATEGIES
    from agents.severity_study import HEAD_KINDS
    from scripts import benchmark_severity as bs

    assert bs.STRATEGIES == STRATEGIES and bs.HEADS == HEAD_KINDS


def test_twin_sets_train_on_the_twin_and_score_on_the_unit():
    from agents.severity_bench import oracle_specs

    kw = {"rig": "A", "unit": "random", "fleet_split": "train", "fleet_size": 8}
    train, known = oracle_specs(kw, "/x/unit.json", 0, 8, 4, 32, 0, 5, twin="/x/twin.json")
    assert all(s.env_kwargs["unit"] == s.env_kwargs["model"] == "/x/twin.json" for s in train)
    assert all(s.env_kwargs["unit"] == "/x/unit.json" and s.env_kwargs["model"] == "/x/twin.json" for s in known)


def test_twin_is_commissioned_only_on_units_with_evaluation_episodes(monkeypatch, tmp_path):
    import numpy as np

    import agents.severity_bench as sb
    import agents.transfer.worlds as worlds

    calls: list[int] = []
    trained: list[str] = []

    def fake_twin(rig, u, path, seed, out_dir):
        calls.append(u)
        return {"twin": f"/x/twin_{u}.json"}

    def fake_run(specs, desc="", **kw):
        if "training" in desc:
            trained.extend(s.env_kwargs["unit"] for s in specs)
        return specs

    monkeypatch.setattr(sb, "unit_twin", fake_twin)
    monkeypatch.setattr(worlds, "unit_file", lambda out, rig, u, eff: f"/x/unit_{u}.json")
    monkeypatch.setattr(sb, "run_episodes", fake_run)
    monkeypatch.setattr(sb, "stack_records", lambda specs: {"n": np.array([len(specs)])})
    monkeypatch.setattr(sb, "get_env", lambda kw: type("E", (), {"observation_space": None})())
    monkeypatch.setattr(sb, "severity_runs", lambda tb, kb, *a: (np.zeros(1), {"h": {"x": np.zeros(1)}}))
    kw = {"rig": "A", "unit": "random", "fleet_split": "train", "fleet_size": 8}
    # 4 evaluation episodes: all on the first of three units (episode i on units[(i // 4) % 3])
    sb._per_unit("calibrated_twin", kw, (1, 2, 3), 4, 4, 0, 5, {}, ("ensemble",), (1,), tmp_path, {})
    assert calls == [1]
    assert trained == ["/x/twin_1.json"] * 4
