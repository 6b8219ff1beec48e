"""Tests for :mod:`amb_env.sim.periodic`: the periodic steady state and the superposition.

Oracles: ``scipy.signal.dlsim`` on the real block form (through
:func:`amb_env.testing.simulate_dlsim`), and the full-input :class:`BlockSimulator`
with an ordinary (linear) switch, which the deviation simulator must reproduce.
"""

from __future__ import annotations

import numpy as np
import pytest

from amb_env.model.modal import DiscreteModalModel
from amb_env.sim.periodic import PeriodicInput, PeriodicResponse, restrict_inputs
from amb_env.sim.simulator import BlockSimulator
from amb_env.testing import modal_from_physical, random_modal_model, simulate_dlsim

N, N_IN, N_OUT = 500, 10, 8
PERIODIC, APERIODIC = np.arange(4), np.arange(4, N_IN)
pytestmark = pytest.mark.numerics  # compares computation paths: tools/test.sh reruns it on a 2nd BLAS kernel


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def variants() -> list[DiscreteModalModel]:
    """Two full-order variants of one physical system (same basis of physical states)."""
    rng = np.random.default_rng(7)
    base = random_modal_model(rng, n_pairs=10, n_real=2, n_in=N_IN, n_out=N_OUT)
    A, B, C = (base.meta[k] for k in ("A_phys", "B_phys", "C_phys"))
    dA = 2e-3 * rng.standard_normal(A.shape) / np.sqrt(A.shape[0])
    return [base, modal_from_physical(0.98 * A + dA, B, C, base.D, base.dt)]


def _multisine(rng: np.random.Generator, bins: list[int]) -> np.ndarray:
    """One period (N, N_IN): tones on DFT bins in the periodic columns, zero elsewhere."""
    k = np.arange(N)[:, None]
    u = np.zeros((N, N_IN))
    for b in bins:
        u[:, PERIODIC] += np.cos(2 * np.pi * b * k / N + rng.uniform(0, 2 * np.pi, PERIODIC.size))
    return u


@pytest.mark.parametrize("kind", ["multisine", "any periodic"])
def test_periodic_response_is_the_periodic_solution(variants, kind) -> None:
    """From ``x0``, one period of dlsim gives ``y`` and returns to ``x0``; ``state(k)``
    follows the recursion (a generic periodic input excites every bin)."""
    rng = np.random.default_rng(0)
    m = variants[0]
    u = _multisine(rng, [1, 2, 3, 5, 8]) if kind == "multisine" else np.zeros((N, N_IN))
    if kind != "multisine":
        u[:, PERIODIC] = rng.standard_normal((N, PERIODIC.size))
    pin = PeriodicInput(u)
    assert (pin.bins.size == 10) if kind == "multisine" else (pin.bins.size > 400)
    resp = PeriodicResponse.of(m, pin, np.arange(N_OUT))
    y = simulate_dlsim(m, np.vstack([u, u[:1]]), resp.x0)
    assert _rel(resp.y, y[:N]) < 1e-9
    fast = PeriodicResponse.of(m, pin, np.arange(N_OUT), fast=True)  # the fleet world's inverse-FFT path
    assert _rel(fast.y, resp.y) < 1e-12 and np.array_equal(fast.Xi, resp.Xi)
    assert _rel(y[N], y[0]) < 1e-9  # periodic: after one period the output repeats
    for k in (0, 1, 137, N - 1):
        nxt = m.lam * resp.state(k) + m.Bm @ u[k]
        assert np.allclose(resp.state(k + 1), nxt, rtol=0, atol=1e-10 * np.abs(resp.x0).max())
    assert np.allclose(resp.state(N), resp.x0, atol=1e-10 * np.abs(resp.x0).max())


def test_deviation_simulator_with_affine_switch_equals_full_simulation(variants) -> None:
    """Steady state + deviation (aperiodic inputs only, affine switch at sample 173 of
    block 2) equals the full-input simulator with a plain switch, to rounding."""
    rng = np.random.default_rng(3)
    u_per = _multisine(rng, [2, 3, 7])
    pin = PeriodicInput(u_per)
    outputs = np.arange(N_OUT)
    resp = [PeriodicResponse.of(m, pin, outputs) for m in variants]
    d = 0.1 * rng.standard_normal((1, 3 * N, APERIODIC.size))
    full = BlockSimulator(variants, 1)
    full.reset(state=resp[0].x0[None])
    dev = BlockSimulator([restrict_inputs(m, APERIODIC) for m in variants], 1)
    k_switch = 173
    y_full, y_dev = [], []
    for b in range(3):
        u = np.tile(u_per, (1, 1, 1))
        u[0, :, APERIODIC] = d[0, b * N : (b + 1) * N].T
        yd_ss = np.repeat(resp[0].y[None], 1, axis=0)
        if b == 1:
            full.set_model(0, 1, offset=k_switch)
            xa, xb = resp[0].state(k_switch), resp[1].state(k_switch)
            shift = dev.transition(1, 0) @ np.concatenate([xa.real, xa.imag]) - xb
            dev.set_model(0, 1, offset=k_switch, shift=shift)
            yd_ss = yd_ss.copy()
            yd_ss[0, k_switch:] = resp[1].y[k_switch:]
        elif b == 2:
            yd_ss = resp[1].y[None]
        y_full.append(full.step(u))
        y_dev.append(dev.step(np.ascontiguousarray(u[:, :, APERIODIC])) + yd_ss)
    assert _rel(np.concatenate(y_dev, axis=1), np.concatenate(y_full, axis=1)) < 1e-10
    assert _rel(dev.state, full.state - resp[1].x0) < 1e-9


def test_shift_state_adds_to_the_modal_state(variants) -> None:
    sim = BlockSimulator(variants, 2)
    delta = np.arange(variants[0].lam.size) * (1 + 1j)
    sim.shift_state([1], delta)
    assert np.all(sim.state[0] == 0)
    real = ~variants[0].is_pair
    assert np.allclose(sim.state[1][~real], delta[~real]) and np.all(sim.state[1][real].imag == 0)
