"""The fleet world of ``AMBPump-v1``: units, flow and temperature per episode, plant != model."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import amb_env  # noqa: F401  (registers the ids)
from amb_env import ENV_ID, FLEET_ACTIVE_ENV_ID, FLEET_ENV_ID
from amb_env.envs.config import FLEET_WORLD, TEMPERATURE_GRID_C, EnvConfig
from amb_env.model.fleet import unit, unit_ids
from amb_env.model.variants import FLOW_GRID_REL

SMALL = dict(speed_range_rpm=(2500.0, 2500.0), episode_blocks=12, onset_range_s=(0.1, 0.3))
Q_NOMINAL_A = 18.0  # rig A's nominal flow [m^3/h]


def _vec_rollout(env_id: str, n_envs: int, steps: int, **kwargs) -> dict[str, np.ndarray]:
    v = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **kwargs)
    obs, info = v.reset(seed=11)
    rng = np.random.default_rng(0)
    rec = {k: [obs[k].copy()] for k in obs} | {"reward": [], "state": [info["state_index"].copy()]}
    for _ in range(steps):
        obs, r, _, _, info = v.step(rng.integers(0, 4, n_envs))
        for k in obs:
            rec[k].append(obs[k].copy())
        rec["reward"].append(r)
        rec["state"].append(info["state_index"].copy())
    v.close()
    return {k: np.array(x) for k, x in rec.items()}


def test_ideal_v1_is_v0_bit_for_bit():
    """``ideal=True`` on v1 is v0's world: the same rollout (autoresets included), bit for bit."""
    v0 = _vec_rollout(ENV_ID, 3, 14, **SMALL)
    v1 = _vec_rollout(FLEET_ENV_ID, 3, 14, ideal=True, **SMALL)
    assert v0.keys() == v1.keys()
    for k in v0:
        assert np.array_equal(v0[k], v1[k]), k
    fleet = _vec_rollout(FLEET_ENV_ID, 3, 14, **SMALL)
    assert not np.array_equal(fleet["multi_model"], v0["multi_model"])  # and the fleet world is another


def test_v0_and_ideal_config_keep_the_eager_grid():
    assert amb_env.FLEET_KWARGS == FLEET_WORLD == gym.spec(FLEET_ENV_ID).kwargs
    assert gym.spec(ENV_ID).kwargs == {}
    assert not EnvConfig().fleet
    assert not EnvConfig(**FLEET_WORLD, ideal=True).fleet
    cfg = EnvConfig(**FLEET_WORLD)
    assert cfg.fleet and cfg.flows_rel == FLOW_GRID_REL and cfg.temperatures_c == TEMPERATURE_GRID_C


@pytest.fixture(scope="module")
def fleet_env():
    env = gym.make(FLEET_ENV_ID, **SMALL)
    yield env
    env.close()


def test_world_varies_between_episodes_and_is_in_info(fleet_env):
    worlds = set()
    for seed in range(8):
        _, info = fleet_env.reset(seed=seed)
        _, _, _, _, step_info = fleet_env.step(0)
        world = (info["unit_id"], info["flow_m3h"], info["temperature_c"])
        assert world == (step_info["unit_id"], step_info["flow_m3h"], step_info["temperature_c"])
        assert info["unit_id"] in unit_ids("train", 8)
        assert any(abs(info["flow_m3h"] - r * Q_NOMINAL_A) < 1e-9 for r in FLOW_GRID_REL)
        assert info["temperature_c"] in TEMPERATURE_GRID_C
        worlds.add(world)
    units, flows, temps = (set(w[i] for w in worlds) for i in range(3))
    assert len(units) > 1 and len(flows) > 1 and len(temps) > 1


def test_same_seed_same_unit_and_episode(fleet_env):
    other = gym.make(FLEET_ENV_ID, **SMALL)
    for seed in (3, 4):
        a = [fleet_env.reset(seed=seed)] + [fleet_env.step(1) for _ in range(12)]
        b = [other.reset(seed=seed)] + [other.step(1) for _ in range(12)]
        for ra, rb in zip(a, b, strict=True):
            assert np.array_equal(ra[0]["multi_model"], rb[0]["multi_model"])
            assert np.array_equal(ra[0]["transfer_factor"], rb[0]["transfer_factor"])
            assert ra[-1] == rb[-1]  # info: unit, flow, temperature, truth
    other.close()


def test_native_vector_env_equals_sync_vector_env_on_v1():
    n, steps = 3, 26  # two autoresets per sub-environment
    native = gym.make_vec(FLEET_ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **SMALL)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make(FLEET_ENV_ID, **SMALL) for _ in range(n)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    oa, ia = native.reset(seed=5)
    ob, ib = sync.reset(seed=5)
    for t in range(steps):
        for k in oa:
            assert np.array_equal(oa[k], ob[k]), (t, k)
        for k in ("unit_id", "flow_m3h", "temperature_c", "state_index", "speed_rpm"):
            assert np.array_equal(ia[k], ib[k]), (t, k)
        act = np.full(n, t % 4)
        oa, ra, _, ta, ia = native.step(act)
        ob, rb, _, tb, ib = sync.step(act)
        assert np.array_equal(ra, rb) and np.array_equal(ta, tb)
    native.close()
    sync.close()


def test_reset_options_force_unit_flow_temperature(fleet_env):
    _, info = fleet_env.reset(seed=0, options=dict(unit=12, flow_m3h=0.7 * Q_NOMINAL_A, temperature_c=40.0,
                                                   fault="wear", severity=0.5))
    assert (info["unit_id"], info["flow_m3h"], info["temperature_c"]) == (12, 0.7 * Q_NOMINAL_A, 40.0)
    _, info = fleet_env.reset(seed=0, options=dict(unit=None))
    assert info["unit_id"] == 0


@pytest.mark.parametrize("options, match", [
    (dict(flow_m3h=0.75 * Q_NOMINAL_A), "flow_m3h"),
    (dict(flow_m3h="a lot"), "flow_m3h"),
    (dict(temperature_c=70.0), "temperature_c"),
    (dict(unit=-1), "unit"),
    (dict(unit="/no/such/unit.json"), "no such file"),
    (dict(colour="red"), "unknown key 'colour'"),
    (dict(unit="random"), "unit = 'random'"),
    (dict(temperature_c=True), "temperature_c = True: must be a finite number"),
])
def test_bad_reset_options_refused(fleet_env, options, match):
    with pytest.raises(ValueError, match=match):
        fleet_env.reset(seed=0, options=options)


def test_world_options_refused_in_the_ideal_world():
    env = gym.make(FLEET_ENV_ID, ideal=True, **SMALL)
    with pytest.raises(ValueError, match="needs a fleet world"):
        env.reset(seed=0, options=dict(temperature_c=40.0))
    env.close()


def test_refused_world_option_leaves_the_running_episode(tmp_path):
    """The options are checked (a unit file read, its rig compared) before any draw or run change."""
    path = unit("B", 3).save(tmp_path / "unit_B_3.json")
    a, b = (gym.make(FLEET_ENV_ID, fleet_size=2, **SMALL) for _ in range(2))
    for env in (a, b):
        env.reset(seed=4)
        env.step(1)
    for bad in (dict(unit=str(path)), dict(fault="wear", flow_m3h=1.0), dict(speed_rpm=2500.0, temperature_c=15.0)):
        with pytest.raises(ValueError, match="rig 'B'|flow_m3h = 1.0|temperature_c = 15.0"):
            a.reset(seed=5, options=bad)
    (oa, *_, ia), (ob, *_, ib) = a.step(2), b.step(2)
    assert np.array_equal(oa["multi_model"], ob["multi_model"]) and ia == ib
    for env in (a, b):
        env.close()


@pytest.mark.parametrize("kwargs, field", [
    (dict(unit=-3), "unit"), (dict(unit=2.5), "unit"), (dict(unit=True), "unit"), (dict(unit=""), "unit"),
    (dict(fleet_split="validation"), "fleet_split"), (dict(fleet_size=0), "fleet_size"),
    (dict(fleet_size=2.0), "fleet_size"), (dict(tolerance_scale=-0.1), "tolerance_scale"),
    (dict(tolerance_scale=float("nan")), "tolerance_scale"), (dict(flow_range_rel=(0.4, 1.0)), "flow_range_rel"),
    (dict(flow_range_rel=(1.2, 0.8)), "flow_range_rel"), (dict(flow_range_rel=(0.91, 0.99)), "flow_range_rel"),
    (dict(temperature_range_c=(0.0, 40.0)), "temperature_range_c"),
    (dict(temperature_range_c=(12.0, 18.0)), "temperature_range_c"), (dict(ideal="yes"), "ideal"),
    (dict(model=3), "model"), (dict(unit="no/such/unit.json"), "unit"), (dict(fleet_size=True), "fleet_size"),
    (dict(temperature_range_c="20"), "temperature_range_c"), (dict(tolerance_scale="1"), "tolerance_scale"),
])
def test_bad_kwargs_refused(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}(\[\d\])? = "):
        EnvConfig(**kwargs)


def test_gymnasium_env_checker_passes_on_v1():
    from gymnasium.utils.env_checker import check_env

    for env_id in (FLEET_ENV_ID, FLEET_ACTIVE_ENV_ID):
        env = gym.make(env_id, **SMALL)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped, skip_render_check=True)
        env.close()


def test_file_unit_loads_and_is_that_unit(tmp_path):
    path = unit("A", 3).save(tmp_path / "unit_A_3.json")
    by_file = gym.make(FLEET_ENV_ID, unit=str(path), **SMALL)
    by_id = gym.make(FLEET_ENV_ID, unit=3, **SMALL)
    nominal = gym.make(FLEET_ENV_ID, unit=None, **SMALL)
    opts = dict(fault="loose_nut", severity=1.0, onset_s=0.1, ramp_s=0.0, flow_m3h=Q_NOMINAL_A, temperature_c=20.0)
    (oa, ia), (ob, ib), (on, _) = (e.reset(seed=2, options=opts) for e in (by_file, by_id, nominal))
    assert ia["unit_id"] == ib["unit_id"] == 3
    oa, ob, on = (e.step(0)[0] for e in (by_file, by_id, nominal))
    assert np.array_equal(oa["multi_model"], ob["multi_model"])
    assert not np.array_equal(oa["multi_model"], on["multi_model"])  # plant != nominal model
    with pytest.raises(ValueError, match="rig 'A'"):
        gym.make(FLEET_ENV_ID, rig="B", unit=str(path), **SMALL)
    for e in (by_file, by_id, nominal):
        e.close()


def _models():
    from amb_env.model.build import build_model

    # 29, 29 and 33 modes: the last one widens a simulator laid out for 29
    return [build_model("A", s, 1.0, speed_rpm=1500.0) for s in ("reference", "wear", "dry_run")]


def test_add_models_gives_the_results_of_a_simulator_built_with_them():
    from amb_env.sim.simulator import BlockSimulator

    m = _models()
    assert m[0].lam.size == m[1].lam.size < m[2].lam.size
    u = np.random.default_rng(1).normal(size=(3, 500, m[0].Bm.shape[1]))
    whole = BlockSimulator(m[:2], 3, model_index=[0, 1, 1], n_modes=40)
    grown = BlockSimulator(m[:1], 3, n_modes=40)
    assert grown.add_models(m[1:2]).tolist() == [1]
    grown.reset(model_index=[0, 1, 1])
    assert np.array_equal(whole.step(u), grown.step(u))
    grown.set_model(0, 1, offset=100)
    whole.set_model(0, 1, offset=100)
    assert np.array_equal(whole.step(u), grown.step(u))
    # overwrite a slot no run uses: the others run on, bit for bit
    assert grown.add_models([m[0]], slots=[0]).tolist() == [0]
    assert np.array_equal(whole.step(u), grown.step(u))
    # a wider variant widens every array: the same results up to rounding
    narrow = BlockSimulator(m[:2], 3, model_index=[0, 1, 1])
    wide = BlockSimulator(m, 3, model_index=[0, 1, 1])
    assert narrow.n_modes == m[0].lam.size
    assert narrow.add_models(m[2:]).tolist() == [2] and narrow.n_modes == m[2].lam.size
    narrow.set_model([1], 2, offset=50)
    wide.set_model([1], 2, offset=50)
    for _ in range(2):
        np.testing.assert_allclose(narrow.step(u), wide.step(u), rtol=1e-9, atol=1e-15)
    with pytest.raises(ValueError, match="slots"):
        grown.add_models([m[0]], slots=[7])


def test_variant_cache_is_bounded_and_keeps_busy_variants(monkeypatch):
    from amb_env.envs import world as world_mod
    from amb_env.model.rigs import OperatingPoint

    monkeypatch.setattr(world_mod, "variant_model", lambda *a, **k: object())
    store: list = []

    def add(models, slots):
        if slots is None:
            store.extend(models)
            return np.arange(len(store) - len(models), len(store))
        for g, x in zip(slots, models, strict=True):
            store[g] = x
        return np.asarray(slots)

    cache = world_mod.VariantCache(add, capacity=4)
    w = [world_mod.World(("id", i), i, OperatingPoint(2500.0, 18.0)) for i in range(4)]
    ref, wear = ("reference", 0.0), ("wear", 0.5)
    a = cache.indices(w[0], None, [ref, wear, ref], busy=set())
    assert a == [0, 1, 0] and cache.builds == 2
    assert cache.indices(w[0], None, [ref], busy=set()) == [0] and cache.hits == 1
    b = cache.indices(w[1], None, [ref, wear], busy=set(a))
    assert b == [2, 3] and len(store) == 4
    c = cache.indices(w[2], None, [ref], busy={0, 1, 3})  # full: the only free slot, 2, is reused
    assert c == [2] and len(store) == 4
    d = cache.indices(w[3], None, [ref], busy={0, 1, 2, 3})  # nothing free: grows past capacity
    assert d == [4] and cache.builds == 6


def test_sharded_vector_env_equals_in_process_on_v1():
    kw = dict(num_envs=4, vectorization_mode="vector_entry_point", **SMALL)
    sharded, local = gym.make_vec(FLEET_ENV_ID, num_workers=2, **kw), gym.make_vec(FLEET_ENV_ID, **kw)
    (oa, ia), (ob, ib) = sharded.reset(seed=3), local.reset(seed=3)
    for _ in range(14):
        assert all(np.array_equal(oa[k], ob[k]) for k in oa)
        assert np.array_equal(ia["unit_id"], ib["unit_id"]) and np.array_equal(ia["flow_m3h"], ib["flow_m3h"])
        oa, ra, _, _, ia = sharded.step(np.zeros(4, np.int64))
        ob, rb, _, _, ib = local.step(np.zeros(4, np.int64))
        assert np.array_equal(ra, rb)
    sharded.close()
    local.close()


def test_evicting_variants_does_not_change_episodes(monkeypatch, fleet_env):
    """A batch that keeps only 12 variants (reusing slots all the time) runs the same
    episodes as one that keeps them all."""
    from amb_env.envs import core

    monkeypatch.setattr(core, "FLEET_CACHE_VARIANTS", 1)  # capacity: 12 per run
    small = gym.make(FLEET_ENV_ID, **SMALL)
    assert small.unwrapped._batch.variants.capacity == 12
    for seed in range(6):
        opts = dict(fault="wear", severity=0.5, ramp_s=0.3, onset_s=0.1)  # 6 variants per episode
        a = [small.reset(seed=seed, options=opts)[0]] + [small.step(0)[0] for _ in range(12)]
        b = [fleet_env.reset(seed=seed, options=opts)[0]] + [fleet_env.step(0)[0] for _ in range(12)]
        for oa, ob in zip(a, b, strict=True):
            assert np.array_equal(oa["multi_model"], ob["multi_model"])
    assert len(small.unwrapped._batch.models) <= 12
    small.close()


def test_first_order_current_margin_matches_exact():
    """The default first-order plant against exact builds at the same unit, flow and
    temperature (seed 0 of rig A: wear with an onset inside the episode, so the run also
    switches variants). Before the eighth session's fixes the first order gave a coil-current
    margin of -3.5 here against +0.67 exact; what remains is the first order's error, about
    1e-3 of the margin (measured 6e-5), and below 2 % on the features (measured 0.8 %)."""
    runs = {}
    for om in ("first_order", "exact"):
        env = gym.make(FLEET_ENV_ID, rig="A", fleet_size=2, operating_model=om, **SMALL)
        env.reset(seed=0)
        margins, feats = [], []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(12):
                obs, _, _, _, info = env.step(0)
                margins.append(float(np.min(info["coil_current_margin"])))
                feats.append(np.concatenate([np.ravel(obs[k]) for k in sorted(obs)]))
        runs[om] = (info["state"], info["flow_m3h"], info["temperature_c"], np.array(margins), np.array(feats))
        env.close()
    (s1, q1, t1, m1, f1), (s0, q0, t0, m0, f0) = runs["first_order"], runs["exact"]
    assert (s1, q1, t1) == (s0, q0, t0) and s0 != "reference"
    assert np.abs(m1 - m0).max() <= 2e-3
    assert np.abs(f1 - f0).max() <= 2e-2 * np.abs(f0).max()
