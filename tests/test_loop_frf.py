"""The fast frequency responses against dense solves and scipy.signal."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from amb_env.model.loop_frf import state_space_frf

pytestmark = pytest.mark.numerics  # different computation paths of one response


def _random_stable(n: int, n_in: int, n_out: int, seed: int):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.95 / np.abs(np.linalg.eigvals(A)).max()
    return A, rng.standard_normal((n, n_in)), rng.standard_normal((n_out, n)), rng.standard_normal((n_out, n_in))


@pytest.mark.parametrize("seed", [0, 1])
def test_hessenberg_frf_matches_dense_solve_and_scipy(seed):
    A, B, C, D = _random_stable(60, 3, 4, seed)
    w = np.linspace(0.01, np.pi, 37)  # [rad/sample]
    z = np.exp(1j * w)
    fast = state_space_frf(A, B, C, D, z)
    dense = np.array([C @ np.linalg.solve(zk * np.eye(60) - A, B) + D for zk in z])
    # both are backward stable solves of the same pencil: they agree to a few hundred ulps of the peak
    assert np.abs(fast - dense).max() <= 1e-10 * np.abs(dense).max()
    for i, o in ((0, 0), (2, 3)):  # scipy.signal's own evaluation (SISO only), an independent implementation
        sys = scipy.signal.StateSpace(A, B[:, [i]], C[[o]], D[[o]][:, [i]], dt=1.0)
        _, h = scipy.signal.dfreqresp(sys, w)
        assert np.abs(fast[:, o, i] - h).max() <= 1e-8 * np.abs(dense).max()


def test_hessenberg_frf_needs_pivoting():
    # a zero leading diagonal entry of z I - A at z = 0: without row exchanges the elimination divides by zero
    A = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.5]])
    B, C, D = np.eye(3), np.eye(3), np.zeros((3, 3))
    got = state_space_frf(A, B, C, D, np.array([0.0 + 0j]))[0]
    assert np.allclose(got, np.linalg.inv(-A), rtol=0, atol=1e-14)


def test_diagonal_response_matches_real_state_space():
    from amb_env.envs.config import rig_params
    from amb_env.model.build import build_model

    m = build_model(rig_params("A"), "reference", 1.0)
    assert m.is_pair.any() and (~m.is_pair).any()  # both kinds of stored mode take part
    f = np.geomspace(1.0, 1000.0, 48)
    ref = m.frequency_response(f)
    got = m.diagonal_response(f)
    # per-channel peaks span decades: compare each block to its own peak (the check's scaling)
    peak = np.abs(ref).max(axis=0)
    assert np.all(np.abs(got - ref).max(axis=0) <= 1e-9 * peak + 1e-300)
