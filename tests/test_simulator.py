"""Tests for :mod:`amb_env.sim.simulator` on random stable modal models.

Oracles: the per-sample numpy loop :func:`simulate_reference` and ``scipy.signal.dlsim``
on the real block form ``to_real_ss()`` (an independent implementation).
"""

from __future__ import annotations

import numpy as np
import pytest

from amb_env.model.modal import DiscreteModalModel
from amb_env.sim.simulator import BlockSimulator
from amb_env.testing import modal_from_physical, random_modal_model, simulate_dlsim, simulate_reference

N_IN, N_OUT = 10, 8
pytestmark = pytest.mark.numerics  # compares computation paths: tools/test.sh reruns it on a 2nd BLAS kernel


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Max abs difference relative to the max magnitude of ``b``."""
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def model() -> DiscreteModalModel:
    """Rig-sized random model: 20 pairs + 4 real modes = 44 real states, 6 truncated."""
    return random_modal_model(np.random.default_rng(0), n_pairs=20, n_real=4, n_extra=6)


@pytest.fixture(scope="module")
def variants() -> list[DiscreteModalModel]:
    """Three full-order variants of one physical system (no truncation) plus one smaller."""
    rng = np.random.default_rng(1)
    base = random_modal_model(rng, n_pairs=10, n_real=2)
    A, B, C = (base.meta[k] for k in ("A_phys", "B_phys", "C_phys"))
    out = [base]
    for scale in (1e-3, 3e-3):
        dA = scale * rng.standard_normal(A.shape) / np.sqrt(A.shape[0])
        m = modal_from_physical(0.98 * A + dA, B, C, base.D, base.dt)
        assert np.max(np.abs(m.lam)) < 1.0
        out.append(m)
    out.append(modal_from_physical(A, B, C, base.D, base.dt, n_keep=8))
    return out


def _u(rng: np.random.Generator, *shape: int) -> np.ndarray:
    return rng.standard_normal((*shape, N_IN))


def test_random_model_is_consistent(model: DiscreteModalModel) -> None:
    assert model.n_states == 44
    assert model.Bm.shape == (24, N_IN) and model.Cm.shape == (N_OUT, 24)
    assert np.all(np.abs(model.lam) < 1.0)
    np.testing.assert_allclose(
        model.Wm @ model.Vm, np.diag(np.where(model.is_pair, 2.0, 1.0)), atol=1e-12
    )


def test_reference_matches_dlsim(model: DiscreteModalModel) -> None:
    rng = np.random.default_rng(2)
    u = _u(rng, 2000)
    xi0 = rng.standard_normal(24) + 1j * rng.standard_normal(24)
    xi0[~model.is_pair] = xi0[~model.is_pair].real
    y_ref, _ = simulate_reference(model, u, xi0)
    assert _rel(y_ref, simulate_dlsim(model, u, xi0)) < 1e-12


def test_kernel_matches_oracles(model: DiscreteModalModel) -> None:
    rng = np.random.default_rng(3)
    u = _u(rng, 1, 3000)
    sim = BlockSimulator([model])
    y = np.concatenate([sim.step(u[:, k : k + 500]) for k in range(0, 3000, 500)], axis=1)
    y_ref, xi_ref = simulate_reference(model, u[0])
    assert _rel(y[0], y_ref) < 1e-12
    assert _rel(y[0], simulate_dlsim(model, u[0])) < 1e-9
    assert _rel(sim.state[0], xi_ref) < 1e-12


def test_block_splitting_invariance(model: DiscreteModalModel) -> None:
    u = _u(np.random.default_rng(4), 2, 1000)
    outs = []
    for size in (1000, 500, 137):
        sim = BlockSimulator([model], n_runs=2)
        outs.append(np.concatenate([sim.step(u[:, k : k + size]) for k in range(0, 1000, size)], 1))
    # Identical recursion; only BLAS blocking over rows may differ, so allow rounding.
    np.testing.assert_allclose(outs[1], outs[0], rtol=0, atol=1e-13 * np.abs(outs[0]).max())
    np.testing.assert_allclose(outs[2], outs[0], rtol=0, atol=1e-13 * np.abs(outs[0]).max())


def test_batch_invariance_bitwise(model: DiscreteModalModel) -> None:
    u = _u(np.random.default_rng(5), 64, 500)
    batch = BlockSimulator([model], n_runs=64)
    y_batch = [batch.step(u) for _ in range(2)]
    for i in (0, 17, 63):
        alone = BlockSimulator([model], n_runs=1)
        for y_b in y_batch:
            # bitwise: one BLAS product per run with the same shapes in both (the design,
            # see BlockSimulator._advance_runs), so the same computation path; the vector env relies on it
            assert np.array_equal(alone.step(u[i : i + 1])[0], y_b[i])


def test_output_subset_equals_columns_of_all_outputs(model: DiscreteModalModel) -> None:
    u = _u(np.random.default_rng(7), 3, 800)
    full = BlockSimulator([model], n_runs=3).step(u)
    part = BlockSimulator([model], n_runs=3, outputs=[5, 0, 2]).step(u)
    np.testing.assert_allclose(part, full[:, :, [5, 0, 2]], rtol=0, atol=1e-14 * np.abs(full).max())
    with pytest.raises(ValueError, match="outputs"):
        BlockSimulator([model], outputs=[N_OUT])


def test_mixed_models_in_batch(variants: list[DiscreteModalModel]) -> None:
    rng = np.random.default_rng(6)
    idx = np.array([0, 3, 3, 1, 2, 0, 1])
    u = _u(rng, idx.size, 700)
    sim = BlockSimulator(variants, n_runs=idx.size, model_index=idx, chunk_runs=2)
    y = np.concatenate([sim.step(u[:, :300]), sim.step(u[:, 300:])], axis=1)
    for r, g in enumerate(idx):
        y_ref, xi_ref = simulate_reference(variants[g], u[r])
        assert _rel(y[r], y_ref) < 1e-12
        assert _rel(sim.state[r, : xi_ref.size], xi_ref) < 1e-12
    assert np.all(sim.state[idx == 3, 8:] == 0)


def _run_with_switch(sim: BlockSimulator, u: np.ndarray, at: int, new: int) -> np.ndarray:
    """Simulate ``u`` (runs, N, n_in) with the oracle-equivalent switch at sample ``at``."""
    y1 = sim.step(u[:, :at])
    x_before = sim.physical_state()
    sim.set_model(np.arange(sim.n_runs), new)
    np.testing.assert_allclose(sim.physical_state(), x_before, atol=1e-12 * np.abs(x_before).max())
    return np.concatenate([y1, sim.step(u[:, at:])], axis=1)


def test_switch_keeps_physical_state(variants: list[DiscreteModalModel]) -> None:
    u = _u(np.random.default_rng(7), 3, 800)
    for old, new in [(0, 1), (1, 2), (2, 0)]:
        sim = BlockSimulator(variants, n_runs=3, model_index=old)
        _run_with_switch(sim, u, 333, new)
        assert sim.state.shape == (3, variants[0].lam.size)


def test_switch_to_truncated_variant_keeps_its_subspace(
    variants: list[DiscreteModalModel],
) -> None:
    """Truncated variant 3 keeps 8 of the modes of 0: after 3 -> 0 -> 3 the state is the one
    of staying in 3 all along (the kept subspace is invariant under 0), and every output
    is the oracle's on the variant sequence 3, 0, 3 with the physical-space map at each switch."""
    m0, m3 = variants[0], variants[3]
    u1, u2 = _u(np.random.default_rng(8), 2, 400), _u(np.random.default_rng(9), 2, 10)
    sim = BlockSimulator(variants, n_runs=2, model_index=3)
    y1 = sim.step(u1)
    y2 = _run_with_switch(sim, u2, 5, 0)
    sim.set_model([0, 1], 3)
    assert sim.model_index.tolist() == [3, 3]
    assert sim.state.shape == (2, m0.lam.size) and np.all(sim.state[:, m3.lam.size :] == 0)
    for r in range(2):
        y_ref1, xi = simulate_reference(m3, u1[r])
        y_ref2, xi = simulate_reference(m3, u2[r, :5], xi)
        y_ref3, xi = simulate_reference(m0, u2[r, 5:], m0.Wm @ (m3.Vm @ xi).real)
        xi_back = m3.Wm @ (m0.Vm @ xi).real
        # 1e-12: as the other oracle checks; measured 1.3e-15 (Haswell), 1.8e-15 (Sandybridge)
        assert _rel(y1[r], y_ref1) < 1e-12
        assert _rel(y2[r], np.vstack([y_ref2, y_ref3])) < 1e-12
        assert _rel(sim.state[r, : m3.lam.size], xi_back) < 1e-12
        _, xi_stay = simulate_reference(m3, np.vstack([u1[r], u2[r]]))
        assert _rel(sim.state[r, : m3.lam.size], xi_stay) < 1e-12  # the subspace is kept (to rounding)


def test_switch_within_block_equals_split_blocks(variants: list[DiscreteModalModel]) -> None:
    u = _u(np.random.default_rng(10), 4, 500)
    a = BlockSimulator(variants, n_runs=4)
    a.set_model([1, 2], 2, offset=137)
    a.set_model([3], 1, offset=637)  # carried over into the second block
    y_a = np.concatenate([a.step(u), a.step(u)], axis=1)
    b = BlockSimulator(variants, n_runs=4)
    y_b = [b.step(u[:, :137])]
    b.set_model([1, 2], 2)
    y_b += [b.step(u[:, 137:]), b.step(u[:, :137])]
    b.set_model([3], 1)
    y_b.append(b.step(u[:, 137:]))
    y_b = np.concatenate(y_b, axis=1)
    # The in-block switch re-simulates from the captured state in shorter BLAS products than
    # the split blocks: reordered float64 sums over 2 x 12 modal states + 10 inputs. Measured
    # (max diff / max value): y 2.8e-16, state 3.4e-17 on Haswell, 0 on Sandybridge.
    np.testing.assert_allclose(y_a, y_b, rtol=0, atol=1e-13 * np.abs(y_b).max())
    assert a.model_index.tolist() == [0, 2, 2, 1]
    np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-14 * np.abs(b.state).max())


def test_reset_state_and_determinism(model: DiscreteModalModel) -> None:
    u = _u(np.random.default_rng(11), 3, 500)
    sim = BlockSimulator([model], n_runs=3)
    y0 = sim.step(u)
    shapes = sim.state.shape
    stack = sim._Bs_stack.shape
    for _ in range(5):
        sim.step(u)
        assert sim.state.shape == shapes and sim._x_re.shape == shapes
        assert sim._Bs_stack.shape == stack and not sim._pending
    saved = sim.state
    saved[0] = 99.0  # getter returns a copy
    assert not np.any(sim.state == 99.0)
    y_next = sim.step(u)
    sim.state = saved * 0 + sim.state  # setter round trip
    sim.reset()
    assert np.array_equal(sim.step(u), y0)  # bitwise: the same path from the same state, run twice
    sim.reset(runs=[1], state=np.zeros((1, sim.n_modes)))
    assert np.array_equal(BlockSimulator([model], n_runs=3).step(u)[1], y0[1])  # bitwise: ditto
    assert y_next.shape == (3, 500, N_OUT)


def test_bad_input_shape(model: DiscreteModalModel) -> None:
    sim = BlockSimulator([model], n_runs=2)
    with pytest.raises(ValueError):
        sim.step(np.zeros((1, 500, N_IN)))
    with pytest.raises(IndexError):
        sim.set_model([0], 5)


def test_two_switches_in_one_block_of_a_subset_equal_split_blocks(variants: list[DiscreteModalModel]) -> None:
    """A run that switches twice inside one block, advanced as part of ``runs``: its
    state at the first switch comes from the batched block's state trajectory."""
    u = _u(np.random.default_rng(12), 3, 500)
    a = BlockSimulator(variants, n_runs=4)
    a.set_model([2], 1, offset=100)
    a.set_model([2], 3, offset=300)
    a.set_model([0], 2, offset=250)
    y_a = a.step(u, runs=[0, 2, 3])
    b = BlockSimulator(variants, n_runs=4)
    y_b = np.empty_like(y_a)
    y_b[:, :100] = b.step(u[:, :100], runs=[0, 2, 3])
    b.set_model([2], 1)
    y_b[:, 100:250] = b.step(u[:, 100:250], runs=[0, 2, 3])
    b.set_model([0], 2)
    y_b[:, 250:300] = b.step(u[:, 250:300], runs=[0, 2, 3])
    b.set_model([2], 3)
    y_b[:, 300:] = b.step(u[:, 300:], runs=[0, 2, 3])
    np.testing.assert_allclose(y_a, y_b, rtol=0, atol=1e-12 * np.abs(y_b).max())
    assert a.model_index.tolist() == [2, 0, 3, 0]
    np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-12 * np.abs(b.state).max())
    assert np.all(a.state[1] == 0)  # run 1 was not advanced


def test_switch_through_the_physical_state_equals_the_cached_map(variants: list[DiscreteModalModel]) -> None:
    """``cache_maps=False`` (the fleet world: switches through ``Re(Vm xi)``, no map per pair)
    gives the cached-map path's outputs and states within rounding: the two evaluate
    ``Wm_new Re(Vm_old xi)`` in another order (relative 1e-12 of the largest value allows
    for ~1e4 roundings of the 44-state products)."""
    u = _u(np.random.default_rng(13), 4, 500)
    sims = [BlockSimulator(variants, n_runs=4, cache_maps=c) for c in (True, False)]
    ys = []
    for sim in sims:
        sim.set_model([1, 2], 2, offset=120, shift=np.full(variants[2].lam.size, 1e-3 + 2e-3j))
        sim.set_model([3], 3, offset=0)
        y = [sim.step(u)]
        sim.set_model([0, 3], 1, offset=40)
        y.append(sim.step(u))
        ys.append(np.concatenate(y, axis=1))
    np.testing.assert_allclose(ys[1], ys[0], rtol=0, atol=1e-12 * np.abs(ys[0]).max())
    np.testing.assert_allclose(sims[1].state, sims[0].state, rtol=0, atol=1e-12 * np.abs(sims[0].state).max())
    assert not sims[1]._maps and sims[0]._maps  # the physical path keeps no map
    n1 = variants[1].lam.size
    split = np.concatenate([sims[0].state[0, :n1].real, sims[0].state[0, :n1].imag])
    np.testing.assert_allclose(sims[1].map_state(2, 1, split), sims[0].map_state(2, 1, split), rtol=0,
                               atol=1e-12 * np.abs(split).max())


def test_added_and_overwritten_variants_run_as_if_built_in(variants: list[DiscreteModalModel]) -> None:
    """``add_models`` (appended, and written over a slot no run is on) refreshes only the rows it
    wrote; runs put on those variants then give, bit for bit, what a simulator built with them
    from the start gives (same padded width, same computation path)."""
    rng = np.random.default_rng(31)
    sim = BlockSimulator(variants[:2], n_runs=3, model_index=0, n_modes=12)
    g_new = int(sim.add_models([variants[2]])[0])
    sim.add_models([variants[3]], slots=[1])  # slot 1: nobody runs on it
    sim.reset(model_index=np.array([g_new, 1, 0]))
    ref = BlockSimulator([variants[0], variants[3], variants[2]], n_runs=3, model_index=[2, 1, 0], n_modes=12)
    u = _u(rng, 3, 250)
    assert np.array_equal(sim.step(u), ref.step(u))
    assert np.array_equal(sim.state, ref.state)
