"""The inlined PCG64 stream and ziggurat normals against numpy's own Generator."""

import numba
import numpy as np
import pytest

from amb_env.model.rigs import OperatingPoint, rig
from amb_env.sim._pcg64 import fill_standard_normal, get_state, next_uint64, set_state
from amb_env.sim.disturbances import DisturbanceConfig, DisturbanceGenerator

pytestmark = pytest.mark.numerics  # numba kernels against numpy's Generator: tools/test.sh reruns it


@numba.njit
def _raw(state, n):
    out = np.empty(n, np.uint64)
    hi, lo = state[0], state[1]
    for k in range(n):
        hi, lo, out[k] = next_uint64(hi, lo, state[2], state[3])
    return out


@pytest.mark.parametrize("seed", [0, 1, 12345, 2**63 - 1])
def test_raw_draws_equal_numpy(seed):
    g = np.random.default_rng(seed)
    st = get_state(g)
    assert np.array_equal(_raw(st, 5000), g.bit_generator.random_raw(5000))  # bitwise: integer arithmetic


@pytest.mark.parametrize("seed", [3, 77])
def test_normals_equal_numpy_tails_included(seed):
    g = np.random.default_rng(seed)
    st = get_state(g)
    out = np.empty((100_000, 2))
    fill_standard_normal(st, out)
    ref = g.standard_normal((100_000, 2))
    # rtol=1e-14: the same ziggurat, compiled twice; all but the tail and wedge branches are one
    # IEEE product, those call libm's log1p/exp (<= 1 ulp each, may differ between builds).
    # Measured: 0. A different branch decision would desync the stream: the state check below.
    np.testing.assert_allclose(out, ref, rtol=1e-14, atol=0)
    # beyond the ziggurat's base strip r = 3.654 only the tail branch returns: it ran
    assert np.sum(np.abs(out) > 3.6541528853610088) > 10
    # the advanced state is numpy's after the same draws (bitwise: integers)
    assert np.array_equal(st, get_state(g))


def test_state_round_trip_and_errors():
    g = np.random.default_rng(9)
    g.standard_normal(17)
    h = np.random.default_rng(0)
    set_state(h, get_state(g))
    assert np.array_equal(h.standard_normal(50), g.standard_normal(50))  # bitwise: numpy's own stream twice
    with pytest.raises(TypeError, match="PCG64"):
        get_state(np.random.Generator(np.random.MT19937(1)))


def test_disturbance_generator_rng_is_a_snapshot():
    gen = DisturbanceGenerator(rig("A"), OperatingPoint(2500.0, 18.0), DisturbanceConfig(), 4)
    first = gen.rng.standard_normal(6)
    assert np.array_equal(gen.rng.standard_normal(6), first)  # a copy: the stream did not move
    gen.generate(10)
    assert not np.array_equal(gen.rng.standard_normal(6), first)
