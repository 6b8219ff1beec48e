"""The coil-current feature, the study's windows and feature maps, and the severity-curve unknown score (issue 20)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import amb_env  # noqa: F401  (registers the ids)
from agents.open_set import unknown_metrics


def test_current_factor_is_the_models_test_to_current_response():
    """Noise-free ideal world, reference: the observed ``current_factor`` (time-domain simulation,
    synchronous average, harmonic fit, Goertzel) against the closed-loop model's frequency
    response ``sum_b H_{i_a u_b}(f) U_b(f) / U_a(f)`` at the two lines (a different path: one
    complex solve per line). The loop is the same model; the only differences are the decayed
    start transient and float32 observations, hence 1e-3 relative."""
    from amb_env.model.build import build_model
    from amb_env.sim.signals import make_test_signal

    env = gym.make("amb_env/AMBPump-v0", rig="A", episode_blocks=30, noise_scale=0.0, speed_range_rpm=(2500.0, 2500.0),
                   features=("transfer_factor", "current_factor"))
    obs, _ = env.reset(seed=0, options={"fault": "reference", "speed_rpm": 2500.0})
    for _ in range(29):
        obs, *_ = env.step(0)
    assert env.observation_space["current_factor"].shape == (16,)
    bank = env.unwrapped._features.bank
    freqs = np.array(bank.freqs)
    u = make_test_signal("multisine", amplitude_a=0.25, seed=0).generate(500)  # the env's default test signal
    np.testing.assert_array_equal(u, bank.u_period)
    k = np.round(freqs / 20.0).astype(int)  # 500-sample block at 10 kHz: 20 Hz bins
    U = np.fft.rfft(u, axis=0)[k]  # (2, 4)
    H = build_model("A", speed_rpm=2500.0).frequency_response(freqs)  # (2, 8 outputs, inputs)
    expect = np.einsum("fab,fb->fa", H[:, 4:8, :4], U) / U  # test -> current, axis a
    got = obs["current_factor"][:8] + 1j * obs["current_factor"][8:]
    np.testing.assert_allclose(got, expect.ravel(), rtol=1e-3, atol=1e-3 * np.abs(expect).max())


def test_default_observation_has_no_current_factor():
    env = gym.make("amb_env/AMBPump-v0", rig="A", episode_blocks=8)
    assert "current_factor" not in env.observation_space.spaces


def test_warm_up_blocks_never_enter_a_window():
    from agents.unknown_windows import WARMUP_BLOCKS, settled_windows, window_ends

    E, T = 2, 12
    batch = {"state": np.zeros((E, T), int), "severity": np.zeros((E, T)), "fault_severity": np.zeros((E, T)),
             "time_since_onset_s": np.full((E, T), -1.0)}
    e, t = window_ends(batch, 3)
    assert t.min() == WARMUP_BLOCKS + 2 and len(t) == E * (T - WARMUP_BLOCKS - 2)
    X = np.arange(E * T, dtype=float).reshape(E, T, 1)
    rows, _, _ = settled_windows(X, batch, 3)
    np.testing.assert_array_equal(rows[:, 0], X[e, t - 1, 0])  # mean of t-2..t = the middle block here


def test_asymmetry_sees_one_axis_and_not_a_plane():
    """A gain on axis x1 of every factor shows as ``log`` of it in plane 1's x-y differences; the
    same gain on x1 and y1 (a symmetric change) leaves every difference at zero."""
    from agents.unknown_study import asymmetry

    rng = np.random.default_rng(0)
    mm = rng.normal(size=16)
    T = rng.normal(size=(2, 8)) + 1j * rng.normal(size=(2, 8))  # (transfer, current) x (line 4 + axis)
    X = np.concatenate([mm, *[np.r_[t.real, t.imag] for t in T]])
    scaled = T.copy()
    scaled[:, [0, 4]] *= 0.85  # axis x1 of both lines
    Xs = np.concatenate([mm, *[np.r_[t.real, t.imag] for t in scaled]])
    d = asymmetry(Xs) - asymmetry(X)
    assert d.shape == (24,)
    # layout: mm plane 1 (4), mm plane 2 (4), then per factor: plane 1 log|r| (2), angle (2), plane 2 (2), (2)
    np.testing.assert_allclose(d[[8, 9, 16, 17]], np.log(0.85), rtol=1e-12)
    np.testing.assert_allclose(np.delete(d, [8, 9, 16, 17]), 0.0, atol=1e-12)
    both = T.copy()
    both[:, [0, 1, 4, 5]] *= 0.85
    Xb = np.concatenate([mm, *[np.r_[t.real, t.imag] for t in both]])
    np.testing.assert_allclose(asymmetry(Xb), asymmetry(X), atol=1e-12)


def test_plane_ratios_see_a_probe_gain_and_a_coil_but_not_the_units_common_scatter():
    """``plane_ratios``: a probe gain ``g`` on x1 scales that axis's displacement factor only
    (``T_x = g P T_i``), so plane 1's ``log |q|`` moves by ``log g`` at both lines and nothing else
    moves; one gain on every probe (the fleet's tolerance), one magnet-constant factor per bearing
    and one amplifier bandwidth on every coil leave every entry as it was; a shorted y2 coil
    (``Z_y2`` x 0.9) moves plane 2's impedance ratio by ``log 0.9``."""
    from agents.unknown_study import plane_ratios

    rng = np.random.default_rng(1)
    mm = rng.normal(size=16)
    tx, ti = (rng.normal(size=8) + 1j * rng.normal(size=8) for _ in range(2))  # entry 4 line + axis
    z = 1 + 0.05 * (rng.normal(size=8) + 1j * rng.normal(size=8))

    def vec(tx: np.ndarray, ti: np.ndarray, z: np.ndarray) -> np.ndarray:
        return np.concatenate([mm, *[np.r_[t.real, t.imag] for t in (tx, ti, z)]])

    base = plane_ratios(vec(tx, ti, z))
    assert base.shape == (16,)
    g = np.ones(8)
    g[[0, 4]] = 0.9  # probe x1 at both lines
    d = plane_ratios(vec(tx * g, ti, z)) - base
    # layout: probe ratios plane 1 (log|q| 2 lines, angle 2), plane 2 (4), coil ratios plane 1 (4), plane 2 (4)
    np.testing.assert_allclose(d[:2], np.log(0.9), rtol=1e-12)
    np.testing.assert_allclose(d[2:], 0.0, atol=1e-12)
    # per bearing, any factor on the plant (magnet constant) and on the loop's currents, x and y alike
    bx, bi = np.tile([1.07, 1.07, 0.95, 0.95], 2), np.tile([0.97, 0.97, 1.04, 1.04], 2)
    common = plane_ratios(vec(1.03 * tx * bx, ti * bi, 1.12 * z))
    np.testing.assert_allclose(common, base, atol=1e-12)
    zs = z.copy()
    zs[[3, 7]] *= 0.9  # y2 at both lines
    dz = plane_ratios(vec(tx, ti, zs)) - base
    np.testing.assert_allclose(dz[12:14], np.log(0.9), rtol=1e-12)
    np.testing.assert_allclose(np.delete(dz, [12, 13]), 0.0, atol=1e-12)


def _curves(n: int, rng: np.random.Generator, novel: bool = False) -> tuple[dict, np.ndarray, np.ndarray]:
    """Toy known states: reference at the origin, two faults along curves ``(s, 4 s (1 - s))`` (an
    arch) and ``(-s, 2 s)`` in 6-d, speed-dependent offset, noise 0.05; novel: fault 1 at s in
    0.4-0.6 moved into the arch by 0.5 (inside the range the fault's severities span)."""
    st = np.ones(n, int) if novel else rng.integers(0, 3, n)
    s = np.where(st > 0, rng.uniform(0.4, 0.6, n) if novel else rng.uniform(0.1, 1.0, n), 0.0)
    v = rng.choice([2000.0, 2500.0, 3000.0], n)
    X = rng.normal(scale=0.05, size=(n, 6))
    X[:, 0] += np.where(st == 1, s, np.where(st == 2, -s, 0.0))
    X[:, 1] += np.where(st == 1, 4 * s * (1 - s), np.where(st == 2, 2 * s, 0.0))
    X[:, 4] += 0.3 * (v - 2500.0) / 500.0
    if novel:
        X[:, 1] -= 0.5
    return {"feat": X, "speed_rpm": v}, st, s


def test_manifold_unknown_knows_every_severity_and_flags_a_new_direction():
    """Against one Gaussian per state (which mixes a fault's severities into one blob), the
    severity-curve score keeps severe known faults known and finds the new direction; its
    threshold holds its 2 % on fresh known blocks, and the state reloads bit for bit."""
    from agents.unknown_heads import GaussianUnknown, ManifoldUnknown, head_from_state

    rng = np.random.default_rng(1)
    fit, st, s = _curves(3000, rng)
    cal, _, _ = _curves(1500, rng)
    test, _, _ = _curves(3000, rng)
    far, _, _ = _curves(500, rng, novel=True)
    head = ManifoldUnknown(("feat",)).fit(fit, cal, st, s)
    m = unknown_metrics(head.score(test), head.score(far), head.threshold)
    assert m["unknown_auroc"] > 0.99 and m["unknown_recall_at_2pct"] > 0.95
    assert m["false_unknown_rate"] == pytest.approx(0.02, abs=0.012)
    g = GaussianUnknown(("feat",)).fit({"feat": fit["feat"]}, {"feat": cal["feat"]}, st)
    mg = unknown_metrics(g.score({"feat": test["feat"]}), g.score({"feat": far["feat"]}), g.threshold)
    assert mg["unknown_auroc"] < 0.6 and mg["unknown_recall_at_2pct"] < 0.1  # the symptom: inside a blob
    again = head_from_state(head.state())
    assert np.array_equal(again.score(test), head.score(test))
    d2, best = head.distances(test)
    assert d2.shape == best.shape == (3, 3000) and np.all(best[0] == 0.0)
    with pytest.raises(ValueError, match="speed_rpm"):
        head.score({"feat": test["feat"]})
    with pytest.raises(ValueError, match="severity"):
        ManifoldUnknown(("feat",)).fit(fit, cal, st)


def test_observability_quantities_are_the_factor_ratios():
    from agents.unknown_physics import quantities

    rng = np.random.default_rng(2)
    tx, ti = rng.normal(size=(3, 16)), rng.normal(size=(3, 16))
    q = quantities({"obs/transfer_factor": tx, "obs/current_factor": ti})
    np.testing.assert_allclose(q["T_x/T_i"], (tx[:, :8] + 1j * tx[:, 8:]) / (ti[:, :8] + 1j * ti[:, 8:]), rtol=1e-14)


def test_calibration_split_holds_every_unit_and_state_alike():
    """The study's held-out quarter: every fourth round over the units (each unit and state in it as
    often); every fourth group of four episodes (:func:`agents.open_set.split_blocks`'s cycle)
    would have held out two of the eight units alone."""
    from agents.unknown_windows import calibration_split

    fit, cal = calibration_split(256, 8)
    assert len(cal) == 64 and len(fit) == 192 and not set(fit) & set(cal)
    for part in (fit, cal):
        unit, state = (part // 4) % 8, part % 4
        counts = np.array([[np.sum((unit == u) & (state == c)) for c in range(4)] for u in range(8)])
        assert np.all(counts == counts[0, 0])
    old_held = np.arange(256)[(np.arange(256) // 4) % 4 == 3]
    assert set((old_held // 4) % 8) == {3, 7}
    with pytest.raises(ValueError, match="use at least 128"):
        calibration_split(96, 8)


def _toy_study_set(n: int, T: int, rng: np.random.Generator, offsets: np.ndarray, novel: bool = False) -> dict:
    """Episodes laid out as :func:`agents.unknown_study.unit_specs` (state ``i % 4``, unit ``(i // 4) % 8``)
    on a 64-entry study vector: each unit a fixed offset (its scatter, sd 1 per entry), each fault
    a line ``s e_c``, noise 0.05; ``novel``: state 4, a move of 0.5 along entry 10 (inside the
    units' scatter, 10 noise sd from each unit's own healthy point)."""
    i = np.arange(n)
    state = np.full(n, 4) if novel else i % 4
    unit = (i // 4) % 8
    sev = np.where(state > 0, rng.uniform(0.2, 1.0, n), 0.0)
    X = offsets[unit][:, None, :] + rng.normal(scale=0.05, size=(n, T, 64))
    for c in (1, 2, 3):
        X[state == c, :, 20 + c] += sev[state == c, None]
    if novel:
        X[:, :, 10] += 0.5
    rep = np.repeat
    b = {"state": rep(state[:, None], T, 1), "severity": rep(sev[:, None], T, 1),
         "fault_severity": rep(sev[:, None], T, 1), "time_since_onset_s": np.where(state[:, None] > 0, 5.0, -1.0)
         * np.ones((1, T)), "speed_rpm": rng.choice([2000.0, 2500.0, 3000.0], (n, 1)) * np.ones((1, T))}
    b["episode_fault"] = b["state"].copy()
    for j, key in enumerate(("multi_model", "transfer_factor", "current_factor", "coil_impedance")):
        b[f"obs/{key}"] = X[:, :, 16 * j:16 * (j + 1)]
    return b, unit


def test_oracle_heads_per_unit_see_what_the_units_scatter_hides():
    from agents.unknown_study import study_scores

    rng = np.random.default_rng(4)
    offsets = rng.normal(size=(8, 64))
    sets = {"train": _toy_study_set(128, 12, rng, offsets), "known": _toy_study_set(32, 12, rng, offsets),
            "novel": _toy_study_set(16, 12, rng, offsets, novel=True)}
    pooled = study_scores(sets, None, 1, head="manifold_blocks")
    oracle = study_scores(sets, None, 1, head="manifold_blocks", per_unit=True)
    assert oracle["unknown_auroc"] > 0.99 and oracle["unknown_recall_at_2pct"] > 0.9
    assert pooled["unknown_auroc"] < 0.8
    # cross-fitted threshold: every training window calibrates, each scored by heads fitted without it
    assert oracle["calibration_episodes"] == 128 and oracle["calibration_windows"] == 128 * (12 - 4)
    split = study_scores(sets, None, 1, head="manifold_blocks", kind="split", per_unit=True)
    assert split["unknown_auroc"] > 0.99  # the move is in the first part's entries
    lo, hi = oracle["false_unknown_rate_ci90"]
    assert lo <= oracle["false_unknown_rate"] <= hi
    with pytest.raises(ValueError, match="needs head = 'manifold_blocks'"):
        study_scores(sets, None, 1, head="gaussian", per_unit=True)


def test_episode_bootstrap_resamples_whole_episodes():
    from agents.unknown_windows import episode_bootstrap

    ep = np.repeat(np.arange(10), 5)
    flag = ep == 0  # one episode of ten flags all its windows
    lo, hi = episode_bootstrap(flag, ep)
    assert lo == 0.0 and 0.1 < hi <= 0.3  # an episode is in a resample 0, 1, 2... times: share 0, 0.1, 0.2...
    assert episode_bootstrap(np.zeros(50, bool), ep) == [0.0, 0.0]


def test_novel_windows_are_the_component_faults_own_and_counted_by_severity_band():
    """Healthy blocks before a component fault's onset are settled reference blocks: they are not
    novel windows (the tenth session counted them as missed unknowns at k < 16); the severity
    bands split the novel windows by the fault's severity and hold them all."""
    from agents.unknown_study import study_scores

    rng = np.random.default_rng(5)
    offsets = np.zeros((8, 64))
    novel, u = _toy_study_set(16, 12, rng, offsets, novel=True)
    novel["state"][:, 4:8] = 0  # blocks 4-7 before the onset: healthy
    for key in ("obs/multi_model", "obs/transfer_factor", "obs/current_factor", "obs/coil_impedance"):
        novel[key][:, 4:8] = rng.normal(scale=0.05, size=novel[key][:, 4:8].shape)
    sets = {"train": _toy_study_set(128, 12, rng, offsets), "known": _toy_study_set(32, 12, rng, offsets),
            "novel": (novel, u)}
    r = study_scores(sets, None, 1, head="manifold_blocks")
    assert r["novel_blocks"] == 16 * 4  # blocks 8-11 of each episode
    assert r["unknown_recall_at_2pct"] > 0.95
    bands = r["recall_by_severity"]["sensor_gain_drift"]
    assert sum(v["windows"] for v in bands.values()) == 16 * 4
    assert r["recall_by_severity"]["coil_short"]["0.8-1.0"] == {"recall": None, "windows": 0}


def test_leave_one_out_holds_a_menu_fault_out_of_training_and_of_the_known_windows():
    """Each menu fault in turn is left out of the heads' training episodes and scored against the
    other known states' windows: on the toy set every fault moves its own entry, so each held-out
    fault is far from every state the heads know (AUROC > 0.9: at s = 0.2 the move is 4 noise sd on one
    of 64 entries); the known windows are those of the other three states only."""
    from agents.unknown_loo import study_leave_one_out
    from agents.unknown_study import window_scores

    rng = np.random.default_rng(6)
    offsets = np.zeros((8, 64))
    sets = {"train": _toy_study_set(128, 12, rng, offsets), "known": _toy_study_set(32, 12, rng, offsets)}
    loo = study_leave_one_out(sets, None, 1, window_scores)
    assert list(loo) == ["dry_run", "wear", "loose_nut"]
    for m in loo.values():
        assert m["unknown_auroc"] > 0.9
        assert m["known_blocks"] == 24 * 8 and m["novel_blocks"] == 8 * 8  # 32 episodes, 8 settled blocks each
        lo, hi = m["false_unknown_rate_ci90"]
        assert lo <= m["false_unknown_rate"] <= hi
    no_wear = {"train": sets["train"], "known": tuple(
        ({k: v[sets["known"][0]["episode_fault"][:, 0] != 2] for k, v in sets["known"][0].items()},
         sets["known"][1][sets["known"][0]["episode_fault"][:, 0] != 2]))}
    with pytest.raises(ValueError, match="no episode of wear"):
        study_leave_one_out(no_wear, None, 1, window_scores)
