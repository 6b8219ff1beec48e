"""Rig model: FE against analytic beams, component formulas, discretisation, closed loop."""

from __future__ import annotations

import math
from dataclasses import replace

import control as ct
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import cont2discrete

from amb_env.model import seal as seal_mod
from amb_env.model.analysis import freq_response, iso_zone
from amb_env.model.build import build_model, full_loop
from amb_env.model.calibration import TARGET_HZ, calibrate, load_geometry
from amb_env.model.closed_loop import UnstableLoopError, discrete_plant
from amb_env.model.components import BearingParams, ControllerParams, PIDParams
from amb_env.model.faults import apply_fault
from amb_env.model.plant import plant
from amb_env.model.reduction import hinf_rel_error
from amb_env.model.rigs import rig
from amb_env.model.rotor import Disk, ShaftElement, assemble, free_free_bending_hz

# Free-free Euler-Bernoulli eigenvalues beta*L (Blevins, Formulas for Natural Frequency
# and Mode Shape, table 8-1).
BETA_L_FREE_FREE = np.array([4.730040745, 7.853204624, 10.99560784])


def test_fe_matches_analytic_free_free_euler_bernoulli():
    L, d, n = 1.0, 0.02, 40
    els = tuple(ShaftElement(L / n, d) for _ in range(n))
    f = free_free_bending_hz(els, (), shear=False, rotary=False)
    e = els[0]
    c = math.sqrt(e.E * e.I / (e.rho * e.area))
    f_exact = BETA_L_FREE_FREE**2 / (2 * math.pi * L**2) * c
    np.testing.assert_allclose(f, f_exact, rtol=1e-4)


def _timoshenko_ss_hz(e: ShaftElement, L: float, mode: int) -> float:
    """Closed-form simply supported Timoshenko beam (lower root of the frequency equation)."""
    k = mode * math.pi / L
    kGA = e.kappa * e.G * e.area
    EI, rA, rI = e.E * e.I, e.rho * e.area, e.rho * e.I
    # (kGA k^2 - rA w^2)(EI k^2 + kGA - rI w^2) - (kGA k)^2 = 0, quadratic in w^2
    a = rA * rI
    b = -(rA * (EI * k**2 + kGA) + rI * kGA * k**2)
    c = kGA * k**2 * (EI * k**2 + kGA) - (kGA * k) ** 2
    w2 = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    return math.sqrt(w2) / (2 * math.pi)


def test_fe_matches_analytic_simply_supported_timoshenko_thick_beam():
    L, d, n = 0.4, 0.08, 40  # L/d = 5: shear and rotary inertia matter (~10 % on mode 3)
    els = tuple(ShaftElement(L / n, d) for _ in range(n))
    rm = assemble(els, ())
    ix = np.arange(rm.n_dof).reshape(-1, 4)[:, [0, 2]].ravel()
    free = [i for i in ix if i not in (0, 4 * n)]  # pin the end translations (plane x)
    from scipy.linalg import eigh

    w2 = eigh(rm.K[np.ix_(free, free)], rm.M[np.ix_(free, free)], eigvals_only=True)
    f_fe = np.sqrt(np.sort(w2)[:3]) / (2 * math.pi)
    f_exact = [_timoshenko_ss_hz(els[0], L, m) for m in (1, 2, 3)]
    np.testing.assert_allclose(f_fe, f_exact, rtol=2e-3)
    f_eb = [(m * math.pi / L) ** 2 * math.sqrt(els[0].E * els[0].I / (els[0].rho * els[0].area)) / (2 * math.pi)
            for m in (1, 2, 3)]
    assert f_fe[2] < 0.93 * f_eb[2]  # the shear/rotary correction is really exercised


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(0.01, 0.1), st.floats(0.01, 0.1)), min_size=2, max_size=8),
       st.floats(0.0, 5.0))
def test_matrices_symmetric_positive_definite_and_skew_gyroscopic(segs, disk_mass):
    els = tuple(ShaftElement(length=le, d_outer=d) for le, d in segs)
    rm = assemble(els, (Disk(node=1, mass=disk_mass, Ip=0.01 * disk_mass, Id=0.005 * disk_mass),))
    np.testing.assert_allclose(rm.M, rm.M.T, atol=1e-12 * np.abs(rm.M).max())
    np.testing.assert_allclose(rm.K, rm.K.T, atol=1e-9 * np.abs(rm.K).max())
    np.testing.assert_allclose(rm.G, -rm.G.T, atol=1e-12 * max(np.abs(rm.G).max(), 1e-30))
    assert np.linalg.eigvalsh(rm.M).min() > 0
    assert np.linalg.eigvalsh(rm.K).min() > -1e-6 * np.abs(rm.K).max()  # free-free: PSD


@pytest.mark.parametrize("name", ["A", "B"])
def test_calibrated_bending_modes_within_2_percent(name):
    els, disks, _ = load_geometry(name)
    f = free_free_bending_hz(els, disks)
    np.testing.assert_allclose(f, TARGET_HZ[name], rtol=0.02)
    assert len(els) + 1 == 24  # 24 nodes, 96 DOF (paper)


def test_calibration_is_reproducible_from_the_layout():
    res = calibrate("A")
    els, _, _ = load_geometry("A")
    np.testing.assert_allclose([e["d_outer"] for e in res["elements"]], [e.d_outer for e in els], rtol=1e-6)


def test_bearing_factors_follow_push_pull_linearisation():
    b = BearingParams(g0=0.5e-3, i0=3.5, turns=120, pole_area=9.77e-4)
    k = 4e-7 * math.pi * 120**2 * 9.77e-4 * math.cos(math.radians(22.5)) / 4
    # F = k ((i0+i)^2/(g0-x)^2 - (i0-i)^2/(g0+x)^2): numerical derivatives at 0
    F = lambda i, x: k * ((3.5 + i) ** 2 / (0.5e-3 - x) ** 2 - (3.5 - i) ** 2 / (0.5e-3 + x) ** 2)  # noqa: E731
    assert b.ki == pytest.approx((F(1e-4, 0) - F(-1e-4, 0)) / 2e-4, rel=1e-6)
    assert b.ks == pytest.approx((F(0, 1e-9) - F(0, -1e-9)) / 2e-9, rel=1e-5)


@pytest.mark.parametrize("name", ["A", "B"])
def test_peak_force_matches_table_1(name):
    p = rig(name)
    assert p.bearing1.peak_force == pytest.approx(p.radial_force_n, rel=0.10)


def test_seal_direct_stiffness_equals_first_principles_lomakin(monkeypatch):
    monkeypatch.setattr(seal_mod, "M0_BLASIUS", 0.0)
    s = seal_mod.SealParams()
    sc = s.coefficients(head_m=21.0, speed_rpm=0.0)
    dP = s.head_fraction * s.rho * 9.81 * 21.0
    # recompute sigma with the same (now Reynolds-independent exponent) friction law
    V = sc.axial_velocity
    sigma = seal_mod.N0_BLASIUS * s.length / s.clearance
    xi = s.entrance_loss
    assert dP == pytest.approx((1 + xi + 2 * sigma) * s.rho * V**2 / 2, rel=1e-9)
    K_lomakin = math.pi * s.radius * s.length * dP * (1 + xi) * sigma / (s.clearance * (1 + xi + 2 * sigma) ** 2)
    assert sc.K == pytest.approx(K_lomakin, rel=1e-9)


def test_seal_magnitudes_and_fault_trends():
    p = rig("A")
    ref = p.seal.coefficients(21.0, 2500.0)
    assert 1e5 < ref.K < 5e5 and 5e4 < ref.k < 3e5 and 300 < ref.C < 3000  # docs/physics_parameters.md sec. 6
    worn = apply_fault(p, "wear", 1.0).seal.coefficients(21.0, 2500.0)
    assert worn.K < ref.K and worn.C < ref.C and worn.leakage > 2 * ref.leakage
    dry = apply_fault(p, "dry_run", 1.0)
    assert dry.seal.coefficients(21.0, 2500.0).K == 0 and dry.fluid_added_mass == 0
    nut = apply_fault(p, "loose_nut", 1.0)  # the joint loosens; the shaft FE is not softened
    assert nut.elements == p.elements and nut.joint.looseness == 1.0
    assert nut.joint.tilt_stiffness == p.joint.loose_tilt_stiffness < p.joint.tilt_stiffness


def test_zoh_discretisation_matches_scipy_cont2discrete():
    p = rig("A")
    P = plant(p, p.nominal)
    Pd = discrete_plant(p, p.nominal)
    Ad, Bd, Cd, Dd, _ = cont2discrete((P.A, P.B, P.C, P.D), p.controller.dt, method="zoh")
    np.testing.assert_allclose(Pd.A, Ad, atol=1e-10)
    np.testing.assert_allclose(Pd.B, Bd, atol=1e-10 * np.abs(Bd).max())


def test_closed_loop_response_matches_time_domain_multisine():
    """python-control's frequency response against a periodic simulation of the loop."""
    sys = full_loop("A")
    N, fs = 500, 1e4
    bins = np.arange(2, 51, 4)  # 40 .. 1000 Hz
    rng = np.random.default_rng(0)
    u = np.zeros((N, 10))
    phases = rng.uniform(0, 2 * np.pi, bins.size)
    t = np.arange(N) / fs
    u[:, 0] = np.sum(0.1 * np.cos(2 * np.pi * np.outer(t, bins * fs / N) + phases), axis=1)
    periods = 12
    _, y = ct.forced_response(sys, T=np.arange(N * periods) / fs, U=np.tile(u, (periods, 1)).T)
    Y = np.fft.rfft(y[:, -N:], axis=1)[:, bins]
    U = np.fft.rfft(u[:, 0])[bins]
    H_sim = Y[0] / U
    H_ct = ct.frequency_response(sys[0, 0], 2 * np.pi * bins * fs / N).complex
    np.testing.assert_allclose(H_sim, np.ravel(H_ct), rtol=0.01)


@pytest.mark.parametrize("name", ["A", "B"])
def test_reduction_error_below_one_percent(name):
    full = full_loop(name, ritz=False)
    red = build_model(name)
    f = np.geomspace(1, 1000, 150)
    assert hinf_rel_error((full.A, full.B, full.C, full.D), red, f) <= 0.01


def test_reduced_model_response_consistent_with_analysis():
    red = build_model("B", "wear", 0.5)
    f = np.array([50.0, 300.0, 800.0])
    H = freq_response(full_loop("B", "wear", 0.5), f)
    np.testing.assert_allclose(red.frequency_response(f), H, atol=2e-3 * np.abs(H).max())


def test_bad_parameters_name_field_value_and_rule():
    with pytest.raises(ValueError, match=r"BearingParams.g0 = -0.0005.*> 0"):
        BearingParams(g0=-0.5e-3)
    with pytest.raises(ValueError, match=r"ControllerParams.fs = 0"):
        ControllerParams(plane1=PIDParams(1e4, 0.1, 1e-3), plane2=PIDParams(1e4, 0.1, 1e-3), fs=0)
    with pytest.raises(ValueError, match="severity"):
        apply_fault(rig("A"), "wear", 1.5)
    with pytest.raises(ValueError, match="allowed values"):
        rig("C")


def test_unstable_controller_is_refused_with_its_poles():
    p = rig("A")
    weak = replace(p.controller, plane1=replace(p.controller.plane1, kp=3e3))  # kp ki < ks
    with pytest.raises(UnstableLoopError, match=r"unstable poles at .*Hz"):
        full_loop(replace(p, controller=weak))


def test_iso_zones():
    assert [iso_zone(v) for v in (2.0, 3.5, 4.5, 6.0)] == ["A", "B", "C", "D"]


def test_eddy_current_lag_approximates_half_order_lag():
    from amb_env.model.plant import eddy_lag_tf

    G = eddy_lag_tf(800.0)
    f = np.geomspace(10, 3000, 30)
    s = 2j * np.pi * f
    exact = 1 / (1 + np.sqrt(s / (2 * np.pi * 800.0)))
    approx = np.array([complex(G(si)) for si in s])
    np.testing.assert_allclose(np.abs(approx / exact), 1.0, atol=0.03)
    np.testing.assert_allclose(np.angle(approx / exact), 0.0, atol=0.03)
