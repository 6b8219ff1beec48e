"""The impeller hub joint (loose_nut): matrices, clamping law, mode shifts, 1x change, reduction error."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import eigh

from amb_env.model.analysis import process_sensitivity
from amb_env.model.build import full_loop
from amb_env.model.fault_report import (
    F_BAND,
    fault_reduction_errors,
    loose_nut_unbalance_change,
    mode_shifts,
    unbalance_response,
)
from amb_env.model.faults import apply_fault
from amb_env.model.joint import HubJointParams, add_body, fit_eccentricity, planar_joint
from amb_env.model.rigs import rig
from amb_env.model.rotor import Disk
from amb_env.sim.fit_shift import add_loose_fit_unbalance, loose_fit_unbalance


def _two_body(kr: float, kt: float, m1: float, j1: float, body: Disk) -> tuple[np.ndarray, np.ndarray]:
    """One free seat node (mass m1, inertia j1) and the body, joined by add_body."""
    n = 8
    M, D, K, G = (np.zeros((n, n)) for _ in range(4))
    M[:4, :4] = np.diag([m1, m1, j1, j1])
    joint = HubJointParams(kr, kt, kr, kt)
    add_body(joint, (body,), 0, 4, 2 * math.pi * 300.0, M, D, K, G)
    assert np.all(D == 0)  # clamped: no friction damping
    np.testing.assert_array_equal(G, -G.T)
    assert G[6, 7] == body.Ip
    return M, K


def test_joint_matrices_match_the_two_mass_oscillator():
    """Two masses on a spring: omega^2 = k (m1 + m2) / (m1 m2), per plane, for translation
    (radial spring, masses) and tilt (tilt spring, diametral inertias)."""
    m1, j1, kr, kt = 3.0, 0.01, 2e8, 4e5
    body = Disk(0, 2.5, 0.0083, 0.0043, "impeller")
    M, K = _two_body(kr, kt, m1, j1, body)
    w2 = np.sort(eigh(K, M, eigvals_only=True))
    expect = sorted([0.0] * 4 + [kr * (m1 + body.mass) / (m1 * body.mass)] * 2
                    + [kt * (j1 + body.Id) / (j1 * body.Id)] * 2)
    np.testing.assert_allclose(w2[4:], expect[4:], rtol=1e-12)
    np.testing.assert_allclose(w2[:4], 0.0, atol=1e-6 * w2[-1])
    # per plane on (w_s, phi_s, w_b, phi_b): k [[1, -1], [-1, 1]] on each pair, no coupling
    P = planar_joint(kr, kt)
    np.testing.assert_array_equal(P[[0, 0, 2, 2], [0, 2, 0, 2]], [kr, -kr, -kr, kr])
    np.testing.assert_array_equal(P[[1, 1, 3, 3], [1, 3, 1, 3]], [kt, -kt, -kt, kt])
    assert P[0, 1] == P[0, 3] == 0


def test_friction_damping_is_the_loss_factor_viscous_equivalent():
    joint = replace(rig("A").joint, looseness=0.5)
    n, w1 = 8, 2 * math.pi * 288.0
    M, D, K, G = (np.zeros((n, n)) for _ in range(4))
    add_body(joint, (Disk(0, 1.0, 0.0, 1e-3),), 0, 4, w1, M, D, K, G)
    np.testing.assert_allclose(D, K * joint.loss_factor / w1, rtol=1e-15)
    assert joint.loss_factor == pytest.approx(0.5 * joint.loose_loss_factor)


def test_clamping_law_is_geometric_between_clamped_and_loose():
    j = rig("B").joint
    assert j.radial_stiffness == j.clamped_radial_stiffness and j.loss_factor == 0
    half = replace(j, looseness=0.5)
    assert half.tilt_stiffness == pytest.approx(math.sqrt(j.clamped_tilt_stiffness * j.loose_tilt_stiffness))
    assert replace(j, looseness=1.0).radial_stiffness == j.loose_radial_stiffness
    assert fit_eccentricity(j, 1.0) == j.fit_clearance / 2 and fit_eccentricity(j, 0.0) == 0.0
    with pytest.raises(ValueError, match="HubJointParams.looseness = 1.5"):
        replace(j, looseness=1.5)
    with pytest.raises(ValueError, match="HubJointParams.loose_tilt_stiffness = 0"):
        replace(j, loose_tilt_stiffness=0)


def test_loose_nut_leaves_the_shaft_and_changes_only_the_joint():
    p = rig("A")
    q = apply_fault(p, "loose_nut", 0.7)
    assert q.elements == p.elements and q.disks == p.disks and q.seal == p.seal
    assert q.joint == replace(p.joint, looseness=0.7)


@pytest.mark.parametrize("name", ["A", "B"])
def test_clamped_joint_reproduces_the_rigid_impeller(name):
    """Tolerance 1e-3 of the peak test -> displacement response (the reduction error bound):
    the clamped joint against a 1000x stiffer one, which is rigid to rounding."""
    p = rig(name)
    rigid = replace(p, joint=replace(p.joint, clamped_radial_stiffness=1e15, clamped_tilt_stiffness=1e12))
    H = process_sensitivity(full_loop(p, ritz=False, check=False), F_BAND[::4])
    Hr = process_sensitivity(full_loop(rigid, ritz=False, check=False), F_BAND[::4])
    err = max(np.linalg.norm(a - b, 2) for a, b in zip(H, Hr, strict=True)) / max(np.linalg.norm(b, 2) for b in Hr)
    assert err < 1e-3


@pytest.mark.parametrize("name", ["A", "B"])
def test_loose_nut_moves_no_mode_below_1200_hz_by_more_than_5_percent(name):
    shifts = mode_shifts(name, "loose_nut", 1.0)
    assert len(shifts) >= 10 and all(m["faulted_hz"] is not None for m in shifts)  # every mode paired
    worst = max(abs(m["shift_rel"]) for m in shifts)
    assert 0.005 < worst < 0.05  # visible, but a few per cent
    assert all(m["mac"] > 0.9 for m in shifts)


def test_loose_fit_unbalance_grows_with_severity_and_reaches_the_1x_response():
    p = rig("A")
    f = [loose_fit_unbalance(p, 2500.0, s) for s in (0.0, 0.25, 0.5, 1.0)]
    omega = 2 * math.pi * 2500 / 60
    assert f[0] == 0 and f[3] == pytest.approx(2.5 * 15e-6 * omega**2, rel=1e-12)  # m_imp c/2 Omega^2
    np.testing.assert_allclose(f, np.array([0.0, 0.25, 0.5, 1.0]) * f[3], rtol=1e-12)  # linear in s
    x_ref = unbalance_response(p, "reference", 1.0, 15.0)
    change = [np.linalg.norm(unbalance_response(p, "loose_nut", s, 15.0 + f_s) - x_ref)
              for s, f_s in zip((0.25, 0.5, 1.0), f[1:], strict=True)]
    assert change[0] < change[1] < change[2]
    u = loose_nut_unbalance_change(p, 15.0, 1.0)
    assert abs(u["s=1"]["amplitude_ratio"] - 1) > abs(u["s=0.5"]["amplitude_ratio"] - 1) > 0


def test_add_loose_fit_unbalance_is_a_function_of_the_sample_index():
    p = rig("B")
    sev = np.full(1000, 0.8)
    whole = np.zeros((1000, 2))
    add_loose_fit_unbalance(whole, p, 2500.0, 0.3, sev, 123)
    parts = np.zeros((1000, 2))
    add_loose_fit_unbalance(parts[:400], p, 2500.0, 0.3, sev[:400], 123)
    add_loose_fit_unbalance(parts[400:], p, 2500.0, 0.3, sev[400:], 523)
    np.testing.assert_array_equal(whole, parts)
    amp = loose_fit_unbalance(p, 2500.0, 0.8)
    np.testing.assert_allclose(np.hypot(whole[:, 0], whole[:, 1]), amp, rtol=1e-12)


def test_rig_simulator_adds_the_fit_shift_only_while_loose():
    from amb_env.sim.disturbances import DisturbanceConfig
    from amb_env.sim.fit_shift import loose_fit_phase
    from amb_env.sim.rig_simulator import RigSimulator
    from amb_env.sim.scenario import FaultEvent, Scenario
    from amb_env.sim.signals import make_test_signal

    cfg = DisturbanceConfig(hydraulic=False, sensor_noise=False, runout=False)
    sig = make_test_signal("multisine", seed=3)
    runs = []
    for sc in (Scenario(), Scenario((FaultEvent("loose_nut", 1.0, 0.01),))):
        sim = RigSimulator("A", 1, sig, cfg, seeds=[4])
        sim.reset([sc], [4])
        runs.append(sim._inputs(200)[0, :, 4:6])
    k = np.arange(200)
    added = runs[1] - runs[0]
    np.testing.assert_array_equal(added[:100], 0.0)  # onset at 0.01 s = sample 100
    arg = 2 * np.pi * 2500 / 60 * k[100:] / 1e4 + loose_fit_phase(4)
    amp = loose_fit_unbalance(rig("A"), 2500.0, 1.0)
    np.testing.assert_allclose(added[100:, 0], amp * np.cos(arg), atol=1e-12 * amp)


@pytest.mark.parametrize("name", ["A", "B"])
def test_fault_reduction_error_within_1e_3(name):
    errs = fault_reduction_errors(name)
    assert set(errs) == {"dry_run", "wear", "loose_nut"}
    assert max(errs.values()) <= 1e-3, errs
