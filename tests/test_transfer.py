"""The transfer benchmark (issue 19): what each strategy receives, gap closed, resume, unit files.

Most tests replace the roll-outs by synthetic records (:func:`fake_run_episodes`: features
drawn from each episode's seed, states from its forced fault), so they check the runner's
bookkeeping in milliseconds; the one test with real roll-outs (local pool vs Dask) is slow.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

import agents.transfer.run as run_mod
import agents.transfer.worlds as worlds
from agents import AlwaysReference, NearestMean
from agents.episodes import FAULT_STATES, TRAIN_SEED_BASE, TRUTH_KEYS, EpisodeSpec, obs_of, stack_records
from agents.transfer import STRATEGIES, DetectorSet, Strategy, TransferContext, check_strategies, conditions
from agents.transfer.recentre import CENTRE_KEY, Recentred, recentre, recentre_blocks, unit_centre
from agents.transfer.run import aggregate, run_transfer
from agents.transfer.select import choose, fit_and_choose, score, split_episodes, split_units, take
from agents.transfer.worlds import (
    CALIBRATION_EPISODES,
    CALIBRATION_OFFSET,
    COMMISSION_SEED_BASE,
    TRAIN_WORLD,
    IdentificationRecord,
    commission_seed,
    fleet_owner,
    identification_seed,
)
from amb_env.model.fleet import load_unit, split_of, unit, unit_ids, with_effects

SIG = {"type": "Dict", "spaces": {}}


def fake_record(spec: EpisodeSpec) -> dict:
    """A synthetic record: features from the seed, the forced fault from block T // 2 on."""
    T = int(spec.env_kwargs.get("episode_blocks", 40))
    rng = np.random.default_rng(spec.seed)
    f = FAULT_STATES.index(spec.options["fault"])
    state = np.where(np.arange(T) >= T // 2, f, 0)
    rec = {"obs/multi_model": rng.normal(size=(T, 16)).astype(np.float32) + f,
           "obs/transfer_factor": rng.normal(size=(T, 16)).astype(np.float32), "state": state,
           "severity": np.where(state > 0, 0.5, 0.0), "fault_severity": np.full(T, 0.5), "onset_s": np.full(T, 2.0),
           "time_since_onset_s": np.where(state > 0, 0.1 * (np.arange(T) - T // 2), np.nan),
           "speed_rpm": np.full(T, 2500.0), "episode_fault": np.full(T, f), "time_s": 0.1 * (np.arange(T) + 1)}
    return {**rec, "index": np.int64(spec.index), "seed": np.int64(spec.seed)}


@pytest.fixture
def fake(monkeypatch):
    """Synthetic roll-outs; returns the list of every episode set requested (specs)."""
    seen: list[list[EpisodeSpec]] = []

    def run_episodes(specs, desc="", **sweep):
        seen.append(list(specs))
        return [fake_record(s) for s in specs]

    monkeypatch.setattr(worlds, "run_episodes", run_episodes)
    return seen


def spy(name_: str, uses_: str):
    class Spy(Strategy):
        name, uses = name_, uses_
        calls: list = []

        def commission(self, unit_env_factory, commissioning_record, ctx):
            type(self).calls.append((unit_env_factory, commissioning_record))
            model = unit_env_factory(TRAIN_WORLD)["model"] if unit_env_factory else None
            return DetectorSet({"always": AlwaysReference("always", SIG)}, model=model)

    Spy.calls = []
    return Spy


def context(tmp_path, seed=3) -> TransferContext:
    return TransferContext(rig="A", seed=seed, base_env={"rig": "A", "episode_blocks": 20}, train_episodes=16,
                           fleet_units=tuple(unit_ids("train", 3)), fleet_train_episodes=24,
                           sweep={"out_dir": tmp_path, "progress": False})


def test_each_strategy_receives_only_what_it_may_use(tmp_path, fake, monkeypatch):
    spies = {"nominal": spy("nominal", "nothing"), "baseline_normalized": spy("baseline_normalized",
             "commissioning_record"), "oracle": spy("oracle", "truth")}
    for n, cls in spies.items():
        monkeypatch.setitem(STRATEGIES, n, cls)
    ctx = context(tmp_path)
    ids = unit_ids("test", 2)
    run_transfer(ctx, tuple(spies), conditions(("main", "off_range")), ids, 4, tmp_path, progress=False)
    assert spies["nominal"].calls == [(None, None)] * 2
    recs = [c[1] for c in spies["baseline_normalized"].calls]
    assert all(c[0] is None for c in spies["baseline_normalized"].calls)
    assert [int(r["seed"][0]) for r in recs] == [commission_seed(3, u) for u in ids]
    assert all(np.all(r["state"] == 0) and r["state"].shape == (1, 400) for r in recs)
    for (factory, rec), u in zip(spies["oracle"].calls, ids, strict=True):
        kw = factory(TRAIN_WORLD)
        assert rec is None and kw["unit"] == kw["model"] and kw["model"].endswith(f"unit_A_{u}.json")
    evals = [s for specs in fake for s in specs if s.options.get("fault") and len(specs) == 4]
    assert evals and all(s.seed < TRAIN_SEED_BASE for s in evals)
    assert {s.seed for s in evals}.isdisjoint({commission_seed(3, u) for u in ids})
    audit = {a["purpose"] for a in ctx.audit}
    assert audit == {"commissioning", "evaluation"}
    assert all(a["states"] == [0] and a["seed_range"][0] >= COMMISSION_SEED_BASE
               for a in ctx.audit if a["purpose"] == "commissioning")


def test_calibration_episodes_are_healthy_training_seeds_apart_from_the_training_episodes(tmp_path, fake):
    ctx = context(tmp_path)
    kw = ctx.env(TRAIN_WORLD)
    ctx.train_set(kw, "nominal")
    ctx.calibration_set(kw, "nominal")
    train, cal = fake
    assert len(cal) == CALIBRATION_EPISODES and all(s.options == {"fault": "reference"} for s in cal)
    assert all(TRAIN_SEED_BASE <= s.seed < COMMISSION_SEED_BASE for s in cal)
    assert {s.seed for s in cal}.isdisjoint({s.seed for s in train})
    assert all(s.env_kwargs == kw for s in cal)  # the strategy's own training plant
    assert ctx.audit[-1]["purpose"] == "calibration" and ctx.audit[-1]["states"] == [0]
    with pytest.raises(ValueError, match="train_episodes"):
        replace(ctx, train_episodes=CALIBRATION_OFFSET + 1).calibration_set(kw, "nominal")


def test_fleet_training_never_sees_a_test_unit(tmp_path, fake):
    ctx = context(tmp_path)
    ctx.train_set(ctx.env(TRAIN_WORLD, "random"), "fleet", fleet=True)
    (specs,) = fake
    assert len(specs) == 24 and all(s.seed >= TRAIN_SEED_BASE for s in specs)
    units = [s.options["unit"] for s in specs]
    assert {split_of(u) for u in units} == {"train"} and set(units) == set(ctx.fleet_units)
    for u in ctx.fleet_units:  # every unit sees every fault
        assert {s.options["fault"] for s in specs if s.options["unit"] == u} == set(FAULT_STATES)


def _per_unit(acc: dict[str, float], E: int = 4, T: int = 10) -> dict[int, dict[str, np.ndarray]]:
    batch = stack_records([fake_record(EpisodeSpec(i, i, {"fault": FAULT_STATES[i % 4]}, {"episode_blocks": T}))
                           for i in range(E)])
    res = {f"truth__main__{k}": batch[k] for k in TRUTH_KEYS}
    for s, a in acc.items():
        flat = batch["state"].ravel().copy()
        wrong = np.flatnonzero(np.arange(flat.size) >= round(a * flat.size))
        flat[wrong] = (flat[wrong] + 1) % 4
        res[f"pred__main__{s}__det"] = flat.reshape(batch["state"].shape)
    return {5: res}


def test_gap_closed_is_the_fraction_of_the_nominal_to_oracle_gap():
    out = aggregate(_per_unit({"nominal": 0.5, "mine": 0.75, "oracle": 1.0}), ("nominal", "mine", "oracle"),
                    conditions(("main",)))
    m = out["mine"]["main"]
    assert m["detectors"]["det"]["accuracy"] == pytest.approx(0.75)
    assert m["gap_closed"] == pytest.approx(0.5) and m["detectors"]["det"]["per_unit"]["5"]["gap_closed"] == 0.5
    assert out["oracle"]["main"]["gap_closed"] == 1.0 and out["nominal"]["main"]["gap_closed"] == 0.0
    flat = aggregate(_per_unit({"nominal": 0.9, "mine": 0.5, "oracle": 0.9}), ("nominal", "mine", "oracle"),
                     conditions(("main",)))
    assert flat["mine"]["main"]["gap_closed"] is None  # oracle not above nominal: undefined


def test_interrupted_run_resumes_at_the_next_unit(tmp_path, fake, monkeypatch):
    for n, u in (("nominal", "nothing"), ("oracle", "truth")):
        monkeypatch.setitem(STRATEGIES, n, spy(n, u))
    ids, conds = unit_ids("test", 3), conditions(("main",))
    clean = run_transfer(context(tmp_path / "clean"), ("nominal", "oracle"), conds, ids, 4, tmp_path / "clean",
                         progress=False)
    real = run_mod.unit_results
    done: list[int] = []

    def crash_on_second(ctx, strategies, cs, u, *a):
        if len(done) == 1:
            raise KeyboardInterrupt
        done.append(u)
        return real(ctx, strategies, cs, u, *a)

    monkeypatch.setattr(run_mod, "unit_results", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        run_transfer(context(tmp_path / "r"), ("nominal", "oracle"), conds, ids, 4, tmp_path / "r", progress=False)
    def count(ctx, strategies, cs, u, *a):
        done.append(u)
        return real(ctx, strategies, cs, u, *a)

    monkeypatch.setattr(run_mod, "unit_results", count)
    again = run_transfer(context(tmp_path / "r"), ("nominal", "oracle"), conds, ids, 4, tmp_path / "r", progress=False)
    assert done == [ids[0], ids[1], ids[2]]  # the first unit was not recomputed
    assert json.dumps(again["strategies"], sort_keys=True) == json.dumps(clean["strategies"], sort_keys=True)


def test_strategy_names_are_checked_with_a_clear_error():
    assert "calibrated_twin" in STRATEGIES and check_strategies(("nominal", "calibrated_twin", "oracle"))
    with pytest.raises(ValueError, match="'oracle' is needed"):
        check_strategies(("nominal", "fleet_randomized"))
    with pytest.raises(ValueError, match="unknown"):
        check_strategies(("nominal", "oracle", "twin"))


def test_headline_rule_caps_false_alarms_then_maximises_accuracy():
    scores = {"a": {"accuracy": 0.9, "false_alarm_rate": 0.05}, "b": {"accuracy": 0.8, "false_alarm_rate": 0.02},
              "c": {"accuracy": 0.7, "false_alarm_rate": 0.0}}
    assert choose(scores) == "b"  # a is more accurate but alarms too often
    assert choose(scores, max_false_alarm=0.1) == "a"
    assert choose({k: {**v, "false_alarm_rate": v["false_alarm_rate"] + 0.5} for k, v in scores.items()}) == "c"
    with pytest.raises(ValueError):
        choose({})


def test_headline_ties_go_to_the_simpler_detector_whatever_the_dictionary_order():
    """ci_gated_supervised takes its alarm from ci_transfer_factor: on held-out data the two
    often tie. The simpler one (PARSIMONY) is chosen, in either insertion order."""
    tie = {"accuracy": 0.8, "false_alarm_rate": 0.0}
    for order in (("ci_gated_supervised", "ci_transfer_factor"), ("ci_transfer_factor", "ci_gated_supervised")):
        assert choose({n: dict(tie) for n in order}) == "ci_transfer_factor"
    assert choose({"zeta": dict(tie), "alpha": dict(tie)}) == "alpha"  # unlisted names: alphabetical
    # equal accuracy, fewer false alarms first; over the cap, fewest false alarms, then parsimony
    assert choose({"nearest_mean": {**tie, "false_alarm_rate": 0.01}, "supervised": dict(tie)}) == "supervised"
    over = {"accuracy": 0.8, "false_alarm_rate": 0.5}
    assert choose({"supervised": dict(over), "nearest_mean": dict(over)}) == "nearest_mean"


def test_a_detector_superseded_by_its_thresholded_version_is_not_a_candidate():
    tie = {"accuracy": 0.77, "false_alarm_rate": 0.001}
    assert choose({"supervised": dict(tie), "supervised_np": dict(tie)}) == "supervised_np"
    better = {"supervised": {"accuracy": 0.80, "false_alarm_rate": 0.0}, "supervised_np": dict(tie)}
    assert choose(better) == "supervised_np"  # even when it looks better on the training plant
    assert choose({"supervised": dict(tie), "nearest_mean": {**tie, "accuracy": 0.5}}) == "supervised"


def test_one_standard_error_rule_prefers_fewer_false_alarms_within_the_noise():
    """The housing-mode case of test unit 5 (seed 5353): 0.78 / 1.7 % against 0.76 / 0 %
    on 12 held-out episodes. Within one paired standard error the rule takes the one with
    fewer false alarms (the default rule); a difference of many standard errors keeps the
    most accurate."""
    from agents.transfer.select import paired_se

    a = [1.0, 0.9, 0.6, 0.8, 0.7, 0.9, 0.5, 1.0, 0.8, 0.7, 0.6, 0.86]
    b = [1.0, 1.0, 0.5, 0.7, 0.8, 0.8, 0.5, 1.0, 0.9, 0.6, 0.5, 0.82]
    scores = {"minimum_residual": {"accuracy": float(np.mean(a)), "false_alarm_rate": 0.017, "episode_accuracy": a},
              "ci_gated_supervised": {"accuracy": float(np.mean(b)), "false_alarm_rate": 0.0, "episode_accuracy": b}}
    d = np.subtract(a, b)
    assert paired_se(scores["minimum_residual"], scores["ci_gated_supervised"]) == pytest.approx(
        np.std(d, ddof=1) / np.sqrt(12))
    assert choose(scores, one_se=False) == "minimum_residual"  # the plain rule: the higher held-out accuracy
    assert choose(scores) == "ci_gated_supervised"  # the default
    far = {**scores, "ci_gated_supervised": {**scores["ci_gated_supervised"], "episode_accuracy": [x - 0.3 for x in a],
                                             "accuracy": float(np.mean(a)) - 0.3}}
    assert choose(far, one_se=True) == "minimum_residual"
    no_episodes = {n: {k: v for k, v in m.items() if k != "episode_accuracy"} for n, m in scores.items()}
    assert choose(no_episodes, one_se=True) == "minimum_residual"  # saved without episodes: no noise estimate


def test_saved_results_are_rescored_with_the_current_rule():
    """The aggregate re-applies the rule to the saved held-out scores, not the saved name."""
    per = _per_unit({"nominal": 0.5, "mine": 0.75, "oracle": 1.0})[5]
    per["pred__main__mine__other"] = per["pred__main__nominal__det"]
    hold = {"det": {"accuracy": 0.9, "false_alarm_rate": 0.0}, "other": {"accuracy": 0.8, "false_alarm_rate": 0.0}}
    per["info__main__mine"] = np.asarray(json.dumps({"headline": "other", "holdout": hold}))
    m = aggregate({5: per}, ("nominal", "mine", "oracle"), conditions(("main",)))["mine"]["main"]
    assert m["headline"] == "det" and m["accuracy"] == pytest.approx(0.75)


def test_held_out_false_alarms_are_pooled_with_the_healthy_calibration_episodes():
    """A detector silent on the held-out episodes but alarming on a third of the healthy
    calibration blocks: the cap sees the pooled rate; accuracy stays on the held-out episodes."""
    batch = stack_records([fake_record(EpisodeSpec(i, TRAIN_SEED_BASE + i, {"fault": FAULT_STATES[i % 4]},
                                                   {"episode_blocks": 10})) for i in range(8)])
    healthy = stack_records([fake_record(EpisodeSpec(i, TRAIN_SEED_BASE + 50 + i, {"fault": "reference"},
                                                     {"episode_blocks": 10})) for i in range(6)])

    class Scripted(AlwaysReference):
        """Reference on the held-out batch, a fault on the first two healthy episodes."""

        def _act(self, obs, state):
            n = len(obs["multi_model"])
            return np.where((n == 6) & (np.arange(n) < 2), 1, 0), state

    plain = score({"s": Scripted("s", SIG)}, batch)["s"]
    pooled = score({"s": Scripted("s", SIG)}, batch, healthy)["s"]
    n_ref = int(np.count_nonzero(batch["state"] == 0))
    assert plain["false_alarm_rate"] == 0.0 and pooled["false_alarm_rate_holdout"] == 0.0
    assert pooled["false_alarm_rate_healthy"] == pytest.approx(1 / 3)
    assert pooled["false_alarm_rate"] == pytest.approx(20 / (n_ref + 60))
    assert pooled["accuracy"] == plain["accuracy"] and pooled["episode_accuracy"] == plain["episode_accuracy"]


def test_headline_holdout_is_training_data_only_and_disjoint():
    batch = stack_records([fake_record(EpisodeSpec(i, TRAIN_SEED_BASE + i, {"fault": FAULT_STATES[i % 4]},
                                                   {"episode_blocks": 10})) for i in range(24)])
    batch["obs/multi_model"] += (5.0 * batch["state"] - batch["episode_fault"])[..., None]  # separated states
    fit_rows, held = split_episodes(batch)
    assert set(fit_rows).isdisjoint(held) and len(held) == 6 and set(fit_rows) | set(held) == set(range(24))
    owner = fleet_owner(batch, 3)  # units 0, 1, 2 in blocks of 4 episodes
    fit_rows, held = split_units(owner, 3)
    assert set(owner[held]) == {2} and set(owner[fit_rows]) == {0, 1}  # whole units held out
    with pytest.raises(ValueError, match="at least 2"):
        split_units(owner[:4] * 0, 1)
    fits: list = []

    def fit(rows):
        fits.append(rows)
        return {"nm": NearestMean("nm", SIG).fit({k: v[rows].reshape(-1, 16) for k, v in obs_of(batch).items()},
                                                 batch["state"][rows].ravel()),
                "always": AlwaysReference("always", SIG)}

    dets, info = fit_and_choose(fit, lambda a: score(a, take(batch, held)), (fit_rows, held), 24)
    assert [len(f) for f in fits] == [len(fit_rows), 24]  # fitted without the held-out units, then re-fitted
    assert info["headline"] == "nm" and set(info["holdout"]) == {"nm", "always"}
    assert info["holdout"]["always"]["false_alarm_rate"] == 0.0


def test_headline_is_each_units_own_choice_and_gap_uses_the_best_references():
    per = _per_unit({"nominal": 0.5, "mine": 0.75, "oracle": 1.0})[5]
    per["pred__main__mine__other"] = per["pred__main__nominal__det"]  # a worse second detector
    per["pred__main__nominal__other"] = per["pred__main__mine__det"]  # nominal's best is now 0.75
    per["info__main__mine"] = np.asarray(json.dumps({"headline": "other"}))
    out = aggregate({5: per}, ("nominal", "mine", "oracle"), conditions(("main",)))
    m = out["mine"]["main"]
    assert m["headline"] == "other" and m["accuracy"] == pytest.approx(0.5)  # the choice, not the best
    assert m["best_detector"] == "det" and out["nominal"]["main"]["reference_detectors"]["nominal"] == "other"
    assert m["gap_closed"] == pytest.approx((0.5 - 0.75) / (1.0 - 0.75))  # against nominal's best (0.75)
    assert m["detectors"]["other"]["gap_closed"] is None  # same-detector gap: oracle has no "other"
    assert m["headline_metrics"]["per_unit"]["5"]["detector"] == "other"


def test_gap_against_the_headlines_uses_the_reference_rows_own_choices():
    """An oracle whose best detector after the fact ("det", 1.0) is not its headline ("other",
    0.75, e.g. excluded by the false-alarm cap): the first reading measures against 1.0, the
    headline reading against 0.75."""
    per = _per_unit({"nominal": 0.5, "mine": 0.75, "oracle": 1.0})[5]
    per["pred__main__oracle__other"] = per["pred__main__mine__det"]  # the oracle's chosen detector: 0.75
    per["info__main__oracle"] = np.asarray(json.dumps({"headline": "other"}))
    per["pred__main__mine__other"] = per["pred__main__nominal__det"]
    per["info__main__mine"] = np.asarray(json.dumps({"headline": "det"}))
    per["info__main__nominal"] = np.asarray(json.dumps({"headline": "det"}))
    out = aggregate({5: per}, ("nominal", "mine", "oracle"), conditions(("main",)))
    m = out["mine"]["main"]
    assert m["gap_closed"] == pytest.approx(0.5) and m["ratio_to_oracle"] == pytest.approx(0.75)
    assert m["gap_closed_headline"] == pytest.approx(1.0) and m["ratio_to_oracle_headline"] == pytest.approx(1.0)
    assert m["headline_metrics"]["per_unit"]["5"]["gap_closed_headline"] == pytest.approx(1.0)
    assert out["oracle"]["main"]["gap_closed_headline"] == 1.0 and out["nominal"]["main"]["gap_closed_headline"] == 0.0


def test_twin_strategy_receives_only_the_identification_record(tmp_path, fake, monkeypatch):
    import agents.transfer.twin as twin_mod

    made: list = []

    def fake_identification(path, seed):
        made.append((str(path), seed))
        return {"raw record of": str(path)}

    monkeypatch.setattr(twin_mod, "identification_record", fake_identification)
    twin = spy("calibrated_twin", "commissioning_record")
    twin.record = "identification"
    monkeypatch.setitem(STRATEGIES, "calibrated_twin", twin)
    for n, u in (("nominal", "nothing"), ("oracle", "truth")):
        monkeypatch.setitem(STRATEGIES, n, spy(n, u))
    ids = unit_ids("test", 2)
    run_transfer(context(tmp_path), ("nominal", "calibrated_twin", "oracle"), conditions(("main",)), ids, 4,
                 tmp_path, progress=False)
    assert [s for _, s in made] == [identification_seed(3, u) for u in ids]
    for (factory, rec), u in zip(twin.calls, ids, strict=True):
        assert factory is None and isinstance(rec, IdentificationRecord)
        assert rec.record == {"raw record of": made[ids.index(u)][0]} and f"unit_A_{u}" in str(rec.out_dir)
    assert {identification_seed(3, u) for u in ids}.isdisjoint({commission_seed(3, u) for u in ids})
    assert not any(a["purpose"] == "commissioning" for a in context(tmp_path).audit)


def test_recentred_detector_acts_on_raw_observations():
    rng = np.random.default_rng(0)
    centres = [{"multi_model": rng.normal(size=16), "transfer_factor": rng.normal(size=16)} for _ in range(2)]
    owner = np.repeat([0, 1], 40)
    labels = np.tile(np.repeat(np.arange(4), 10), 2)
    obs = {k: rng.normal(size=(80, 16)) + labels[:, None] + np.stack([c[k] for c in centres])[owner]
           for k in ("multi_model", "transfer_factor")}
    x = recentre_blocks(obs, centres, owner)
    assert np.allclose(x["multi_model"][40:], obs["multi_model"][40:] - centres[1]["multi_model"])
    assert np.array_equal(x[CENTRE_KEY][0], np.concatenate([centres[0]["multi_model"], centres[0]["transfer_factor"]]))
    inner = NearestMean("nm", SIG).fit(x, labels)
    agent = Recentred(inner, centres[1])
    raw = {k: v[40:] for k, v in obs.items()}
    assert np.array_equal(agent.predict(raw)[0], inner.predict(recentre(raw, centres[1]))[0])
    assert np.mean(agent.predict(raw)[0] == labels[40:]) > 0.9


def test_unit_centre_refuses_a_faulty_record():
    rec = stack_records([fake_record(EpisodeSpec(0, 1, {"fault": "wear"}, {"episode_blocks": 40}))])
    with pytest.raises(ValueError, match="faulty blocks"):
        unit_centre(rec)
    ok = stack_records([fake_record(EpisodeSpec(0, 1, {"fault": "reference"}, {"episode_blocks": 40}))])
    assert np.allclose(unit_centre(ok)["multi_model"], ok["obs/multi_model"][0, 12:].mean(axis=0))


def test_unit_with_an_effect_round_trips_and_serves_as_a_model(tmp_path):
    from amb_env.envs.config import EnvConfig
    from amb_env.envs.resources import plant_params
    from amb_env.model.effects import get_effect

    u = with_effects(unit("A", 5), ["eddy_current_lag"])
    assert get_effect("eddy_current_lag").current(unit("A", 5).params) is None
    assert get_effect("eddy_current_lag").current(u.params) is not None
    path = u.save(tmp_path / "u.json")
    back = load_unit(path)
    assert back.params == u.params and back.effects == ("eddy_current_lag",)
    assert plant_params(EnvConfig(rig="A", model=str(path))) == u.params
    doc = json.loads(path.read_text())
    doc["effects"] = "eddy_current_lag"
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="key 'effects'"):
        load_unit(tmp_path / "bad.json")


def test_commissioning_seeds_are_disjoint_from_evaluation_and_training():
    assert commission_seed(0, 5) > TRAIN_SEED_BASE + 9_999 * 100_000 + 99_999
    assert commission_seed(9_999, 99_999) < 2**32
    with pytest.raises(ValueError):
        commission_seed(0, 100_000)


@pytest.mark.slow
def test_local_and_dask_roll_out_the_same_transfer_episodes(tmp_path):
    """The only executor-dependent step: the unit's episodes with its own bank (bit for bit)."""
    from agents.sweep import run_episodes

    path = str(worlds.unit_file(tmp_path, "A", 5, ()))
    kw = {"rig": "A", "episode_blocks": 6, "unit": path, "model": path, **TRAIN_WORLD}
    specs = [EpisodeSpec(i, 10 + i, {"fault": FAULT_STATES[i]}, kw) for i in range(2)]
    a = run_episodes(specs, executor="local", workers=2, progress=False)
    b = run_episodes(specs, executor="dask", workers=2, progress=False)
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys() and all(np.array_equal(ra[k], rb[k], equal_nan=True) for k in ra)


def test_outputs_json_csv_and_plots(tmp_path, fake, monkeypatch):
    from agents.transfer.report import public, table_text, write_plots, write_tables

    for n, u in (("nominal", "nothing"), ("oracle", "truth")):
        monkeypatch.setitem(STRATEGIES, n, spy(n, u))
    res = run_transfer(context(tmp_path), ("nominal", "oracle"), conditions(("main", "off_range")),
                       unit_ids("test", 2), 4, tmp_path, progress=False)
    write_tables(res, tmp_path)
    write_plots(res, tmp_path)
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc == json.loads(json.dumps(public(res), allow_nan=False))
    assert {"strategies", "commissioning_s", "units", "wall_time_s"} <= set(doc) and doc["units"] == [5, 10]
    # strategies x conditions x (headline row + one detector)
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 1 + 2 * 2 * 2
    assert len((tmp_path / "per_unit.csv").read_text().splitlines()) == 1 + 2 * 2 * 2
    for png in ("accuracy_false_alarms.png", "gap_closed_per_unit.png"):
        assert (tmp_path / png).stat().st_size > 0
    assert "oracle" in table_text(res)


def test_gated_detector_alarms_like_the_gate_and_names_like_the_namer():
    from agents.transfer.gated import GATED, gated

    class Fixed(AlwaysReference):
        def __init__(self, name, out):
            super().__init__(name, SIG)
            self.out = np.asarray(out)

        def _act(self, obs, state):
            return self.out, state

    gate = Fixed("ci_transfer_factor", [0, 1, 1, 2, 0])
    namer = Fixed("supervised", [3, 2, 0, 3, 1])
    dets = gated({"ci_transfer_factor": gate, "supervised": namer})
    act, state = dets[GATED].predict({"x": np.zeros((5, 1))}, episode_start=np.ones(5, bool))
    assert act.tolist() == [0, 2, 1, 3, 0]  # no alarm without the gate; the namer's fault where it names one
    assert gated({"supervised": namer}) == {"supervised": namer}


def test_calibration_is_reused_only_for_the_same_record(tmp_path, monkeypatch):
    import amb_env.discrepancy.workflow as wf
    from agents.transfer.twin import calibrate_unit
    from amb_env.records import MeasurementRecord

    calls: list = []

    def fake_workflow(rec, rig_name, nominal_without, out_dir=None, **kw):
        calls.append(kw)
        tiny_twin(out_dir / "twin.json", {})
        return {"twin_model": str(out_dir / "twin.json"), "named_effects": [{"name": "eddy_current_lag"}],
                "gap_before": 9.0, "gap_after_calibration": 2.0, "gap_after": 1.0, "unexplained": False,
                "calibrated": [{}]}

    monkeypatch.setattr(wf, "run_workflow", fake_workflow)
    rng = np.random.default_rng(0)
    rec = MeasurementRecord(fs=1e4, test_signal=rng.normal(size=(1000, 4)), displacement=rng.normal(size=(1000, 4)),
                            current=rng.normal(size=(1000, 4)), speed_rpm=2500.0)
    first = calibrate_unit(rec, "A", tmp_path / "twin")
    assert first["named_effects"] == ["eddy_current_lag"] and calls[0]["temperature_c"] == 20.0
    assert first["twin"].endswith("twin_identified.json") and first["held_at_nominal"] == []  # the checked copy
    again = calibrate_unit(rec, "A", tmp_path / "twin")
    assert len(calls) == 1 and again == json.loads(json.dumps(first))  # resumed, not recalibrated
    other = MeasurementRecord(fs=1e4, test_signal=rec.test_signal, displacement=rec.displacement + 1e-9,
                              current=rec.current, speed_rpm=2500.0)
    calibrate_unit(other, "A", tmp_path / "twin")
    assert len(calls) == 2  # another record: calibrated again
    (tmp_path / "twin").rename(tmp_path / "moved")  # a copied or moved output folder: its own twin, reused
    moved = calibrate_unit(other, "A", tmp_path / "moved")
    assert len(calls) == 2 and moved["twin"] == str(tmp_path / "moved" / "twin_identified.json")


def tiny_twin(path, values: dict, rows: list | None = None):
    """A valid twin file with ``values`` and calibration ``rows``."""
    from amb_env.model.twin import save_twin

    return save_twin(path, "A", [], values, rows or [], [], {"speed_rpm": 2500.0}, {"gap_after": 1.0})


def test_twin_holds_rows_the_record_cannot_identify_inside_the_units_band(tmp_path):
    from agents.transfer.twin import hold_unidentified
    from amb_env.model.fleet import load_unit
    from amb_env.model.twin import load_twin

    def row(name, nominal, band, ident):
        return {"parameter": name, "nominal": nominal, "prior_band": band, "identifiable": ident}

    values = {"seal.clearance": 6.7e-4, "seal.length": 0.0201, "housing.f0_hz": 150.0}
    rows = [row("seal.clearance", 2e-4, [1.7e-4, 2.3e-4], False),  # outside its band, not identified: held
            row("seal.length", 0.02, [0.0194, 0.0206], False),  # inside: kept (carries a determined combination)
            row("housing.f0_hz", 180.0, [153.0, 207.0], True)]  # identified: kept even outside the band
    path, held = hold_unidentified(tiny_twin(tmp_path / "twin.json", values, rows))
    assert held == ["seal.clearance"] and path.name == "twin_identified.json"
    doc = load_twin(path).doc
    assert doc["values"] == {"seal.clearance": 2e-4, "seal.length": 0.0201, "housing.f0_hz": 150.0}
    assert doc["source"]["held_at_nominal"] == ["seal.clearance"]
    p = load_unit(path).params  # the environment reads it as a unit
    assert p.seal.clearance == pytest.approx(2e-4) and p.seal.length == pytest.approx(0.0201)


def test_a_row_that_left_its_band_with_its_interval_names_its_effect(tmp_path):
    from agents.transfer.twin import EFFECT_ROWS, found_effects, outside_band
    from amb_env.model.effects import EFFECTS

    def row(name, nominal, est, ci, band, ident=True):
        return {"parameter": name, "nominal": nominal, "estimate": est, "ci95": ci, "prior_band": band,
                "identifiable": ident}

    values = {"amplifier.bandwidth_hz": 1225.0, "housing.f0_hz": 208.0, "seal.clearance": 1.6e-4}
    rows = [row("amplifier.bandwidth_hz", 1500.0, 1225.0, [1224.0, 1226.0], [1275.0, 1725.0]),  # out: named
            row("housing.f0_hz", 180.0, 208.0, [205.0, 211.0], [153.0, 207.0]),  # interval overlaps the band
            row("seal.clearance", 2e-4, 1.6e-4, [1.5e-4, 1.65e-4], [1.7e-4, 2.3e-4]),  # out, no catalog effect
            row("seal.length", 0.02, 0.03, [0.025, 0.035], [0.0194, 0.0206], ident=False)]  # not identified
    out = outside_band(tiny_twin(tmp_path / "twin.json", values, rows))
    assert [(r["parameter"], r["effect"]) for r in out] == [("amplifier.bandwidth_hz", "amplifier_bandwidth"),
                                                             ("seal.clearance", None)]
    cal = {"named_effects": ["eddy_current_lag", "amplifier_bandwidth"], "outside_band": out}
    assert found_effects(cal) == ["eddy_current_lag", "amplifier_bandwidth"]
    assert set(EFFECT_ROWS.values()) <= set(EFFECTS)


def test_one_units_failure_is_a_row_not_the_end_of_the_run(tmp_path, fake, monkeypatch, capsys):
    from agents.transfer.report import table_text

    class Alarm(AlwaysReference):
        def _act(self, obs, state):  # always 'dry_run': wrong on every healthy block
            return super()._act(obs, state)[0] + 1, state

    class FailsOnSecondUnit(Strategy):
        name, uses = "calibrated_twin", "nothing"
        calls = 0

        def commission(self, unit_env_factory, commissioning_record, ctx):
            type(self).calls += 1
            if type(self).calls == 2:
                raise ValueError("pump_point: flow outside the pump curve")
            return DetectorSet({"always": Alarm("always", SIG)})

    for n, u in (("nominal", "nothing"), ("oracle", "truth")):
        monkeypatch.setitem(STRATEGIES, n, spy(n, u))
    monkeypatch.setitem(STRATEGIES, "calibrated_twin", FailsOnSecondUnit)
    ids = unit_ids("test", 3)
    res = run_transfer(context(tmp_path), ("nominal", "calibrated_twin", "oracle"), conditions(("main",)), ids, 4,
                       tmp_path, progress=False)
    entry = res["strategies"]["calibrated_twin"]["main"]
    assert list(entry["failed_units"]) == [str(ids[1])] and "pump_point" in entry["failed_units"][str(ids[1])]
    assert entry["headline_metrics"]["per_unit"][str(ids[1])]["detector"] == "unmonitored"
    mine = entry["detectors"]["always"]["per_unit"]
    ref = res["strategies"]["nominal"]["main"]["detectors"]["always"]["per_unit"]  # AlwaysReference
    assert mine[str(ids[1])]["accuracy"] == ref[str(ids[1])]["accuracy"]  # unmonitored: every block called healthy
    assert all(mine[str(u)]["accuracy"] < ref[str(u)]["accuracy"] for u in (ids[0], ids[2]))  # the others ran
    assert "failed on units" in table_text(res) and "pump_point" in capsys.readouterr().out


class _Says(AlwaysReference):
    """A saved-agent stand-in that diagnoses one fixed state and counts its calls."""

    def __init__(self, name, state, calls):
        super().__init__(name, SIG)
        self.state, self.calls = state, calls

    def _act(self, obs, state):
        self.calls.append(self.name)
        return np.full(len(next(iter(obs.values()))), self.state, np.int64), state


def test_rerun_with_a_new_agent_reuses_the_strategies_and_scores_only_the_agent(tmp_path, fake, monkeypatch):
    for n, u in (("nominal", "nothing"), ("fleet_randomized", "nothing"), ("oracle", "truth")):
        monkeypatch.setitem(STRATEGIES, n, spy(n, u))
    names, ids, conds = ("nominal", "fleet_randomized", "oracle"), unit_ids("test", 2), conditions(("main",))
    real = run_mod.unit_results
    units_done: list[int] = []
    calls: list[str] = []

    def count(ctx, strategies, cs, u, *a):
        units_done.append(u)
        return real(ctx, strategies, cs, u, *a)

    monkeypatch.setattr(run_mod, "unit_results", count)

    def run(agent, key):
        ctx = context(tmp_path)
        ctx.agents, ctx.agent_keys = {"ppo": agent}, ({"ppo": key} if key else {})
        return run_transfer(ctx, names, conds, ids, 4, tmp_path, progress=False)

    first = run(_Says("ppo", 1, calls), "aaaa")
    assert units_done == ids and first["agents"] == {"ppo": "aaaa"}
    fleet = first["strategies"]["fleet_randomized"]["main"]
    assert fleet["detectors"]["ppo"]["false_alarm_rate"] == 1.0 and fleet["headline"] == "always"
    n_first = len(calls)
    retrained = run(_Says("ppo", 0, calls), "bbbb")  # a new file: only the agent is scored again
    assert units_done == ids and len(calls) == 2 * n_first
    assert retrained["strategies"]["fleet_randomized"]["main"]["detectors"]["ppo"]["false_alarm_rate"] == 0.0
    for s in ("nominal", "oracle"):
        assert json.dumps(retrained["strategies"][s], sort_keys=True) == json.dumps(first["strategies"][s],
                                                                                      sort_keys=True)
    again = run(_Says("ppo", 3, calls), "aaaa")  # the first file again: its saved diagnoses, no call
    assert len(calls) == 2 * n_first and units_done == ids
    assert json.dumps(again["strategies"], sort_keys=True) == json.dumps(first["strategies"], sort_keys=True)
    run(_Says("ppo", 0, calls), None)  # no key: scored on every run
    assert len(calls) == 3 * n_first
    with pytest.raises(ValueError, match="'nearest_mean'.*another name"):
        ctx = context(tmp_path)
        ctx.agents = {"nearest_mean": _Says("nearest_mean", 0, calls)}
        run_transfer(ctx, names, conds, ids, 4, tmp_path, progress=False)
