"""Test-only component faults, the ``unknown`` action, and the severity / unknown heads (issue 20)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import amb_env  # noqa: F401  (registers the ids)
from agents.episodes import ALL_STATES as AGENT_STATES
from agents.episodes import TRAIN_SEED_BASE, episode_specs
from agents.heads import BankSeverity, EnsembleSeverity, conformal_quantile, severity_interval
from agents.open_set import auroc, fit_heads, unknown_metrics
from agents.unknown_benchmark import COMPONENT_FAULTS as BENCH_FAULTS
from agents.unknown_benchmark import novel_specs
from agents.unknown_heads import UnknownHead
from amb_env.channels import ALL_STATES, COMPONENT_FAULTS
from amb_env.envs.costs import UNKNOWN_ACTION, CostConfig
from amb_env.model import component_faults as cf
from amb_env.model.faults import apply_fault
from amb_env.model.plant import mechanical_matrices
from amb_env.model.rigs import OperatingPoint, rig
from amb_env.records.truth import RecordTruth
from amb_env.sim.scenario import FaultEvent, Scenario

SMALL = dict(speed_range_rpm=(2500.0, 2500.0), episode_blocks=8, onset_range_s=(0.1, 0.3))


def test_state_tables_agree():
    assert ALL_STATES[:4] == ("reference", "dry_run", "wear", "loose_nut")
    assert AGENT_STATES == ALL_STATES and BENCH_FAULTS == COMPONENT_FAULTS


@pytest.mark.parametrize("s", [0.5, 1.0])
def test_component_faults_change_what_the_table_says(s):
    p = rig("A")
    op = OperatingPoint(2500.0, p.nominal.flow_m3h)
    ref = mechanical_matrices(p, op)
    drift = mechanical_matrices(apply_fault(p, "sensor_gain_drift", s), op)
    a = ("x1", "y1", "x2", "y2").index(cf.DRIFT_AXIS)
    np.testing.assert_allclose(drift["C_sensor"][a], ref["C_sensor"][a] * (1 - cf.SENSOR_DRIFT * s), rtol=1e-15)
    others = [k for k in range(4) if k != a]
    assert np.array_equal(drift["C_sensor"][others], ref["C_sensor"][others])
    short = mechanical_matrices(apply_fault(p, "coil_short", s), op)
    b = ("x1", "y1", "x2", "y2").index(cf.SHORT_AXIS)
    ib = 4 * p.node("bearing2") + 1  # y2: bearing 2, second DOF
    # only the shorted axis's negative stiffness changes, by (1 - 0.2 s) of ks (k ~ N^2)
    dK = short["K"] - ref["K"]
    assert np.isclose(dK[ib, ib], cf.COIL_SHORT_LOSS * s * p.bearing2.ks, rtol=1e-9)
    assert np.count_nonzero(np.abs(dK) > 1e-9 * p.bearing2.ks) == 1 and b == 3
    amp = apply_fault(p, "amplifier_degradation", s).amplifier
    assert amp.bandwidth_hz == pytest.approx(p.amplifier.bandwidth_hz * (1 - 0.6 * s))
    assert apply_fault(p, "sensor_gain_drift", s).extra != p.extra and p.extra == ()


def test_component_fault_models_are_stable_and_change_the_response():
    """Each fault at full severity: a stable loop whose test response differs from the reference
    by at least 5 % at some frequency on some channel (the faults are visible, not vanishing)."""
    from amb_env.model.build import build_model

    def frf(m, f):
        z = np.exp(2j * np.pi * f * m.dt)
        return (m.Cm[:4] * (1 / (z - m.lam))) @ m.Bm[:, :4] + m.D[:4, :4]

    ref = build_model("A", "reference", speed_rpm=2500)
    for state in COMPONENT_FAULTS:
        m = build_model("A", state, 1.0, speed_rpm=2500)
        assert np.abs(m.lam).max() < 1
        change = max(np.abs(np.diag(frf(m, f)) / np.diag(frf(ref, f)) - 1).max() for f in (40, 100, 300, 700))
        assert change > 0.05, state


def test_default_spaces_and_observations_unchanged():
    """The opt-in settings change nothing by default: the default spaces are the four-action
    ones, and an env made with ``unknown_action=False, unknown_menu=()`` spelled out gives the
    default env's observations and rewards bit for bit (the same computation path twice).
    (The branch that added them checked golden values of ``deca887``; the fault physics merged
    after it changed the model, so those numbers no longer hold.)"""
    for env_id in ("amb_env/AMBPump-v0", "amb_env/AMBPump-v1"):
        runs = []
        for extra in ({}, {"unknown_action": False, "unknown_menu": ()}):
            env = gym.make(env_id, **SMALL, **extra)
            assert repr(env.action_space) == "Discrete(4)"
            assert repr(env.observation_space) == ("Dict('multi_model': Box(-10.0, 10.0, (16,), float32), "
                                                   "'transfer_factor': Box(-20.0, 20.0, (16,), float32))")
            obs, info = env.reset(seed=7, options={"fault": "wear"})
            rows, rewards = [], []
            for t in range(6):
                obs, r, _, _, info = env.step(t % 4)
                rows.append(np.concatenate([obs[k].ravel() for k in sorted(obs)]))
                rewards.append(r)
            assert info["state"] == "wear"
            runs.append((np.array(rows), rewards, info["unit_id"]))
        (a0, r0, u0), (a1, r1, u1) = runs
        assert np.array_equal(a0, a1) and r0 == r1 and u0 == u1


def test_unknown_action_and_test_only_faults_in_episodes():
    env = gym.make("amb_env/AMBPump-v0", unknown_menu=("coil_short",), unknown_action=True, **SMALL)
    assert env.action_space == gym.spaces.Discrete(5)
    env.reset(seed=3, options={"fault": "coil_short", "onset_s": 0.0})
    _, r_unknown, _, _, info = env.step(UNKNOWN_ACTION)
    assert info["state"] == "coil_short" and info["state_index"] == ALL_STATES.index("coil_short")
    assert info["diagnosis"] == "unknown" and r_unknown == 0.0  # the right answer for a test-only fault
    _, r_wear, _, _, info = env.step(2)
    assert info["diagnosis"] == "wear" and r_wear < -0.5  # wrong_class + delay
    with pytest.raises(ValueError, match="must be an integer in Discrete\\(5\\)"):
        env.step(5)


def test_cost_matrix_rows_and_novel_states():
    c = CostConfig()
    M4, M5 = c.matrix(), c.matrix(unknown_action=True)
    assert M4.shape == (len(ALL_STATES), 4) and M5.shape == (len(ALL_STATES), 5)
    ref4 = np.full((4, 4), 0.5)
    ref4[0, :], ref4[:, 0] = 1.0, 1.0
    np.fill_diagonal(ref4, 0.0)
    assert np.array_equal(M4[:4], ref4)  # the matrix of earlier versions
    assert np.array_equal(M5[:4, 4], np.full(4, c.unknown)) and np.array_equal(M5[4:, 4], np.zeros(3))
    assert np.array_equal(M4[4:], np.tile([1.0, 0.5, 0.5, 0.5], (3, 1)))
    # a held-out menu fault (leave-one-out) is novel: naming it costs wrong_class, unknown nothing
    cost = c.cost(np.array([3, 3]), np.array([3, UNKNOWN_ACTION]), np.zeros(2), novel=(3,))
    assert cost.tolist() == [0.5, 0.0]


def test_records_take_test_only_faults():
    sc = Scenario((FaultEvent("amplifier_degradation", 0.5, 0.1),), 2500.0)
    t = np.arange(10) / 10.0
    truth = RecordTruth.from_labels(sc.state_at(t), sc.severity_at(t))
    assert truth.segments[-1].state == "amplifier_degradation"
    assert np.array_equal(truth.state_index(), sc.state_at(t))


def test_training_sets_never_hold_test_only_faults():
    kw = dict(SMALL, rig="A")
    with pytest.raises(ValueError, match="never enter training"):
        episode_specs(4, 0, dict(kw, unknown_menu=("coil_short",)), train=True)
    train = episode_specs(12, 0, dict(kw, fault_menu=("dry_run", "wear")), train=True)
    assert {s.options["fault"] for s in train} == {"reference", "dry_run", "wear"}
    assert all(s.seed >= TRAIN_SEED_BASE for s in train)
    novel = novel_specs(6, 0, kw)
    assert {s.options["fault"] for s in novel} == set(COMPONENT_FAULTS)
    assert all(s.seed < TRAIN_SEED_BASE for s in novel) and all(s.env_kwargs["unknown_menu"] for s in novel)
    assert not {s.seed for s in novel} & {s.seed for s in episode_specs(40, 0, kw)}  # own evaluation seeds
    truth = {"state": np.array([0, 4]), "time_s": np.array([0.05, 0.1])}
    with pytest.raises(ValueError, match="test-only faults"):
        fit_heads({}, {}, truth)


def test_auroc_and_conformal_quantile_against_references():
    from sklearn.metrics import roc_auc_score

    rng = np.random.default_rng(0)
    neg, pos = rng.normal(size=300), rng.normal(1.0, size=200)
    pos[:20] = neg[:20]  # ties
    assert auroc(neg, pos) == pytest.approx(roc_auc_score(np.r_[np.zeros(300), np.ones(200)], np.r_[neg, pos]))
    e = rng.random(99)
    assert conformal_quantile(e, 0.9) == np.sort(e)[89]  # ceil(100 * 0.9) = 90th smallest
    assert conformal_quantile(e[:5], 0.9) == 1.0  # too few: the whole 0-1 scale


def _synthetic(n: int, rng: np.random.Generator, shift: float = 0.0):
    """Features of a toy detector: each fault moves along its own direction with severity."""
    state = np.repeat([0, 1, 2, 3], n)
    sev = np.where(state == 0, 0.0, rng.choice(np.round(np.arange(0.2, 1.01, 0.1), 1), state.size))
    X = rng.normal(0, 0.05, (state.size, 6))
    for f in (1, 2, 3):
        X[state == f, f - 1] += 2 * sev[state == f]
    X[:, 5] += shift
    return {"feat": X}, state, sev


def test_heads_on_a_toy_problem_meet_their_stated_rates():
    rng = np.random.default_rng(1)
    obs, st, sev = _synthetic(300, rng)
    cal, st_c, sev_c = _synthetic(300, rng)
    test, st_t, sev_t = _synthetic(600, rng)
    far, _, _ = _synthetic(100, rng, shift=1.0)  # an unknown fault: a direction no known state takes
    head = UnknownHead(("feat",)).fit(obs, cal)
    known = head.score(test)
    m = unknown_metrics(known, head.score(far), head.threshold)
    assert m["unknown_auroc"] > 0.99 and m["unknown_recall_at_2pct"] > 0.95
    assert m["false_unknown_rate"] == pytest.approx(0.02, abs=0.015)  # binomial sd 0.003 at 2400 blocks
    for cls in (BankSeverity, EnsembleSeverity):
        h = cls(("feat",)).fit(obs, st, sev, cal, st_c, sev_c)
        est, lo, hi = severity_interval(h, test, st_t)
        fault = st_t > 0
        assert np.all(np.isnan(est[~fault]))
        assert np.mean(np.abs(est[fault] - sev_t[fault])) < 0.05, cls.__name__
        cover = np.mean((lo[fault] <= sev_t[fault] + 1e-9) & (sev_t[fault] <= hi[fault] + 1e-9))
        assert 0.85 <= cover <= 0.97, (cls.__name__, cover)  # split conformal: 0.9 + O(1/sqrt(n))


def test_heads_are_saved_with_the_agent_and_give_the_same_details(tmp_path):
    from gymnasium import spaces

    from agents import NearestMean, load_agent
    from agents.unknown_heads import OwnUnknown

    rng = np.random.default_rng(2)
    obs, st, sev = _synthetic(60, rng)
    cal, st_c, sev_c = _synthetic(60, rng)
    space = spaces.Dict({"feat": spaces.Box(-10, 10, (6,), np.float32)})
    agents = {}
    for sev_cls in (BankSeverity, EnsembleSeverity):
        a = NearestMean("nm", space, keys=("feat",)).fit(obs, st)
        a.heads = {"unknown": OwnUnknown(a, ("feat",)).fit(obs, cal),
                   "severity": sev_cls(("feat",)).fit(obs, st, sev, cal, st_c, sev_c)}
        agents[sev_cls.__name__] = a
    probe, _, _ = _synthetic(10, rng)
    for name, a in agents.items():
        b = load_agent(a.save(tmp_path / f"{name}.agent"))
        act_a, _, det_a = a.predict(probe, details=True)
        act_b, _, det_b = b.predict(probe, details=True)
        assert np.array_equal(act_a, act_b) and det_a.keys() == det_b.keys() == {
            "unknown_score", "unknown", "severity", "severity_low", "severity_high"}
        for k in det_a:  # the same computation on the same arrays: bitwise
            assert np.array_equal(det_a[k], det_b[k], equal_nan=True), (name, k)
        one = a.predict({"feat": probe["feat"][0]}, details=True)
        assert np.ndim(one[0]) == 0 and np.ndim(one[2]["severity"]) == 0


def test_an_unstable_fleet_variant_names_unit_fault_and_operating_point(monkeypatch):
    """A degraded amplifier can destabilise a unit's loop (seen on rig B: 338 Hz, |z| = 1.0004);
    the error then says which unit, fault and operating point."""
    from amb_env.envs import world as world_mod
    from amb_env.model.closed_loop import UnstableLoopError

    def unstable(*args, **kwargs):
        raise UnstableLoopError("closed loop of rig B is unstable")

    monkeypatch.setattr(world_mod, "variant_model", unstable)
    p = rig("B")
    w = world_mod.World(("id", 3), 3, p.nominal)
    with pytest.raises(UnstableLoopError, match="unit 3 with amplifier_degradation at severity 0.9, OperatingPoint"):
        world_mod.VariantCache._build(w, p, ("amplifier_degradation", 0.9), True)


def test_vector_env_takes_the_unknown_action():
    v = gym.make_vec("amb_env/AMBPump-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     unknown_action=True, unknown_menu=("sensor_gain_drift",), **SMALL)
    assert v.single_action_space == gym.spaces.Discrete(5)
    v.reset(seed=5, options={"fault": "sensor_gain_drift", "onset_s": 0.0})
    _, r, _, _, info = v.step(np.array([UNKNOWN_ACTION, 0]))
    assert list(info["state"]) == ["sensor_gain_drift"] * 2 and r[0] == 0.0
    assert -1.03 < r[1] < -1.0  # missed_fault + delay_per_s x 0.05 s
    with pytest.raises(ValueError, match="each must be in 0..4"):
        v.step(np.array([5, 0]))
    v.close()


def test_gaussian_unknown_on_a_toy_problem_and_its_state_round_trip():
    """Class-conditional Gaussians (Ledoit-Wolf) on the full vector: an unknown direction is found,
    the training threshold holds its stated 2 % on fresh known blocks, and the state reloads."""
    from agents.unknown_heads import GaussianUnknown, head_from_state

    rng = np.random.default_rng(3)
    obs, st, _ = _synthetic(300, rng)
    cal, _, _ = _synthetic(300, rng)
    test, _, _ = _synthetic(600, rng)
    far, _, _ = _synthetic(100, rng, shift=1.0)
    head = GaussianUnknown(("feat",)).fit(obs, cal, st)
    m = unknown_metrics(head.score(test), head.score(far), head.threshold)
    assert m["unknown_auroc"] > 0.99 and m["unknown_recall_at_2pct"] > 0.95
    assert m["false_unknown_rate"] == pytest.approx(0.02, abs=0.015)
    again = head_from_state(head.state())
    assert np.array_equal(again.score(test), head.score(test))  # same arrays, same computation
    with pytest.raises(ValueError, match="state"):
        GaussianUnknown(("feat",)).fit(obs, cal)


def test_settled_windows_are_the_means_of_k_consecutive_settled_blocks():
    from agents.unknown_study import settled_windows

    rng = np.random.default_rng(4)
    E, T, k = 3, 24, 3
    X = rng.normal(size=(E, T, 2))
    tso = np.tile(np.arange(T) * 0.05 - 0.2, (E, 1))  # onset at block 4; settled from 0.6 s after it
    state = np.where(tso >= 0, 2, 0)
    state[1] = 0  # a reference episode: every block settled
    batch = {"state": state, "severity": np.where(state > 0, 0.5, 0.0), "fault_severity": np.full((E, T), 0.5),
             "time_since_onset_s": np.where(state > 0, tso, -1.0)}
    rows, ep, st = settled_windows(X, batch, k, warmup=0)
    expect = []
    for e in range(E):
        ok = (state[e] == 0) | (tso[e] >= 0.6 - 1e-9)
        for t in range(k - 1, T):
            if ok[t - k + 1:t + 1].all():
                expect.append((X[e, t - k + 1:t + 1].mean(axis=0), e, state[e, t]))
    assert len(rows) == len(expect)
    np.testing.assert_allclose(rows, [r for r, _, _ in expect], rtol=0, atol=1e-12)  # cumsum vs direct mean
    assert ep.tolist() == [e for _, e, _ in expect] and st.tolist() == [s for _, _, s in expect]
    assert {0, 2} <= set(ep[st == 0].tolist()) and 2 in st  # pre-onset and settled-fault windows both exist


def test_study_episodes_name_their_unit_and_keep_test_only_faults_out_of_training():
    from agents.unknown_study import unit_specs

    units = (1, 2, 3)
    tr = unit_specs(24, 0, {"rig": "A"}, ("reference", "dry_run", "wear", "loose_nut"), units, True)
    assert [s.options["unit"] for s in tr[:12:4]] == [1, 2, 3] and all(s.seed >= TRAIN_SEED_BASE for s in tr)
    with pytest.raises(ValueError, match="never enter training"):
        unit_specs(4, 0, {"rig": "A"}, ("reference", "coil_short"), units, True)
    nv = novel_specs(6, 0, {"rig": "A"}, units)
    assert [s.options["unit"] for s in nv] == [1, 1, 1, 2, 2, 2] and nv[0].env_kwargs["fleet_size"] == 3
    assert not {s.seed for s in nv} & {s.seed for s in tr}


def test_unstable_component_fault_episodes_are_left_out_and_listed(monkeypatch):
    """An episode whose loop is unstable (rig B, a degraded amplifier) does not stop the benchmark:
    it is left out of the scores and listed with the reason."""
    from agents import episodes
    from agents.unknown_benchmark import stable_specs
    from amb_env.model.closed_loop import UnstableLoopError

    class Env:
        def reset(self, seed, options):
            if (seed - 100_000) % 3 == 1:  # novel episodes 1 and 4 (seeds of set 1)
                raise UnstableLoopError(f"unit 7 with {options['fault']}: unstable poles at 337.8 Hz")

    monkeypatch.setattr(episodes, "get_env", lambda kw: Env())
    kept, dropped = stable_specs(novel_specs(6, 0, {"rig": "B"}))
    assert [s.index for s in kept] == [0, 2, 3, 5]
    assert [(d["index"], d["fault"]) for d in dropped] == [(1, "amplifier_degradation"), (4, "amplifier_degradation")]
    assert "337.8 Hz" in dropped[0]["message"]


def test_rig_b_degraded_amplifier_is_unstable_where_the_benchmark_found_it():
    """The unstable case the rig B benchmark met (unit 7, 2250 rpm, 0.9 x nominal flow, severity 0.7),
    against the stable limit of the stability scan (0.57 at its worst corner): stable at 0.5."""
    from amb_env.model.closed_loop import closed_loop_direct
    from amb_env.model.fleet import unit_params

    p = unit_params("B", 7)
    op = OperatingPoint(2250.0, 94.5)
    rho = {s: np.abs(np.linalg.eigvals(closed_loop_direct(apply_fault(p, "amplifier_degradation", s), op,
                                                          check=False).A)).max() for s in (0.5, 0.7)}
    assert rho[0.5] < 1 < rho[0.7]


def test_recentred_batch_subtracts_each_episodes_unit_centre():
    from agents.severity_study import recentred_batch

    rng = np.random.default_rng(5)
    batch = {f"obs/{k}": rng.normal(size=(2, 5, 16)).astype(np.float32)
             for k in ("multi_model", "transfer_factor", "current_factor")} | {"state": np.zeros((2, 5), int)}
    centres = {u: {"multi_model": np.full(16, float(u)), "transfer_factor": np.full(16, -float(u)),
                   "current_factor": np.full(16, 2.0 * u)} for u in (3, 7)}
    out = recentred_batch(batch, centres, np.array([7, 3]))
    np.testing.assert_array_equal(out["obs/multi_model"][0], batch["obs/multi_model"][0].astype(float) - 7.0)
    np.testing.assert_array_equal(out["obs/transfer_factor"][1], batch["obs/transfer_factor"][1].astype(float) + 3.0)
    np.testing.assert_array_equal(out["obs/current_factor"][1], batch["obs/current_factor"][1].astype(float) - 6.0)
    assert out["obs/commissioning"].shape == (2, 5, 48) and np.all(out["obs/commissioning"][1, :, :16] == 3.0)
    assert out["state"] is batch["state"]
