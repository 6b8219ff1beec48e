"""The seal against a separate hand calculation of Childs' short-seal formulas, and the
default unbalance against ``m e Omega^2`` by hand.

The hand calculation below is written out from Childs (1983, J. Lubr. Tech. 105,
429-436; *Turbomachinery Rotordynamics*, 1993, ch. 4, inlet swirl 0.5) in Childs' own
variables: it solves for the friction factor ``lambda`` with a bracketing root finder
(scipy's ``brentq``) on the leakage equation, where the model iterates on the axial
velocity, and uses the Reynolds numbers ``Ra = 2 V C / nu``, ``Rc = R w C / nu`` and
``b = Ra / (2 Rc) = V / (R w)`` in place of the model's ``x = R w / V``. It shares no
code with :mod:`amb_env.model.seal`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from scipy.optimize import brentq

from amb_env.model.rigs import rig
from amb_env.model.tolerances import NOMINAL_BALANCE_GRADE
from amb_env.sim.disturbances import DisturbanceConfig, rotor_mass, unbalance_force

N0, M0 = 0.079, -0.25  # Blasius, Ra on the hydraulic diameter 2 C


def childs_by_hand(R, L, Cr, xi, rho, nu, dP, rpm):
    """K, k, C, c, M [N/m, N/m, N s/m, N s/m, kg] and V [m/s] of a short seal (Childs 1983)."""
    w = rpm * 2 * math.pi / 60

    def velocity(lam):  # leakage equation dP = (1 + xi + 2 lam L / Cr) rho V^2 / 2
        return math.sqrt(2 * dP / (rho * (1 + xi + 2 * lam * L / Cr)))

    def residual(lam):  # Hirs: lam = n0 Ra^m0 (1 + 1/(4 b^2))^((1 + m0)/2)
        V = velocity(lam)
        Ra, Rc = 2 * V * Cr / nu, R * w * Cr / nu
        b = Ra / (2 * Rc)
        return N0 * Ra**M0 * (1 + 1 / (4 * b**2)) ** ((1 + M0) / 2) - lam

    lam = brentq(residual, 1e-4, 1.0, xtol=1e-15, rtol=1e-14)
    V = velocity(lam)
    b = V / (R * w)
    sigma = lam * L / Cr
    beta = 1 / (1 + 4 * b**2)
    B = 1 + 4 * b**2 * beta * (1 + M0)
    T = L / V
    E = (1 + xi) / (2 * (1 + xi + B * sigma))
    mu0 = 2 * sigma**2 * E * (1 - M0) / (1 + xi + 2 * sigma)
    mu1 = 2 * sigma**2 / (1 + xi + 2 * sigma) * (E / sigma + B / 2 * (1 / 6 + E))
    mu2 = sigma * (1 / 6 + E) / (1 + xi + 2 * sigma)
    mu3 = math.pi * R * dP / lam
    return dict(K=mu3 * (mu0 - mu2 * w**2 * T**2 / 4), k=mu3 * mu1 * w * T / 2, C=mu3 * mu1 * T,
                c=mu3 * mu2 * w * T**2, M=mu3 * mu2 * T**2), V


CASES = [("A", 2500.0, 1.0), ("B", 2500.0, 1.0), ("A", 1500.0, 1.0), ("B", 3000.0, 1.0),
         ("A", 2500.0, 2.5)]  # last: a worn ring (2.5x clearance, the wear fault at s = 1)


@pytest.mark.parametrize(("name", "rpm", "clearance_factor"), CASES)
def test_seal_coefficients_match_childs_by_hand_to_1_percent(name, rpm, clearance_factor):
    p = rig(name)
    s = p.seal
    s = replace(s, clearance=s.clearance * clearance_factor)
    head = p.head_m(p.nominal)
    dP = s.head_fraction * s.rho * 9.81 * head
    hand, V = childs_by_hand(s.radius, s.length, s.clearance, s.entrance_loss, s.rho, s.nu, dP, rpm)
    sc = s.coefficients(head, rpm)
    for key, value in hand.items():
        assert getattr(sc, key) == pytest.approx(value, rel=0.01), key
    assert sc.axial_velocity == pytest.approx(V, rel=0.01)
    assert sc.leakage == pytest.approx(2 * math.pi * s.radius * s.clearance * V, rel=0.01)


def test_rotation_term_raises_friction_and_vanishes_at_standstill():
    s = rig("A").seal
    V = 10.0
    assert s.friction_factor(V, 0.0) == pytest.approx(N0 * (2 * V * s.clearance / s.nu) ** M0, rel=1e-12)
    w = 2500 * 2 * math.pi / 60  # b = V / (R w) = 0.95: the rotation term adds ~10 %
    ratio = s.friction_factor(V, w) / s.friction_factor(V, 0.0)
    b = V / (s.radius * w)
    assert ratio == pytest.approx((1 + 1 / (4 * b * b)) ** 0.375, rel=1e-12)
    assert 1.05 < ratio < 1.15


@pytest.mark.parametrize("name", ["A", "B"])
def test_default_unbalance_is_g6_3_and_its_force_is_m_e_omega_squared(name):
    assert DisturbanceConfig().balance_grade_mm_s == 6.3 == NOMINAL_BALANCE_GRADE
    p = rig(name)
    omega = 2500 * 2 * math.pi / 60  # [rad/s]
    e = 6.3e-3 / omega  # eccentricity [m] of grade G6.3: e Omega = 6.3 mm/s
    m = sum(el.mass for el in p.elements) + sum(d.mass for d in p.disks)
    assert rotor_mass(p) == pytest.approx(m, rel=1e-12)
    assert unbalance_force(p, 2500.0) == pytest.approx(m * e * omega**2, rel=1e-12)
    assert e == pytest.approx(24.06e-6, rel=1e-3)  # 6.3 mm/s / 261.8 rad/s
    expected_n = {"A": 38.4, "B": 40.5}[name]  # m e Omega^2 with m = 23.29 kg (A), 24.53 kg (B)
    assert unbalance_force(p, 2500.0) == pytest.approx(expected_n, rel=0.01)
