"""Annular seal (wear ring) at the impeller: Lomakin forces, short-seal theory (eq. 3).

Childs' short-seal solution on Hirs' turbulent lubrication equations (Childs, "Dynamic
analysis of turbulent annular seals based on Hirs' lubrication equation", J. Lubr. Tech.
105 (1983) 429-436; Childs, *Turbomachinery Rotordynamics*, Wiley 1993, ch. 4), inlet
swirl 0.5 (the swirl terms of the finite-length solution vanish):

* Hirs' friction factor on the combined axial and circumferential bulk velocity,
  ``lambda = n0 Ra^m0 (1 + 1 / (4 b^2))^((1 + m0) / 2)`` with ``Ra = 2 V C / nu`` and
  ``b = V / (R w)`` (``b -> inf`` at standstill gives Blasius, ``n0 Ra^m0``);
* axial flow from ``dP = (1 + xi + 2 sigma) rho V^2 / 2`` with ``sigma = lambda L / C``
  (``lambda`` depends on ``V`` and ``w``: solved by fixed-point iteration);
* ``beta = 1 / (1 + 4 b^2)``, ``B = 1 + 4 b^2 beta (1 + m0)``, transit time ``T = L / V``,
  ``E = (1 + xi) / (2 (1 + xi + B sigma))``;
* ``mu0 = 2 sigma^2 E (1 - m0) / (1 + xi + 2 sigma)``,
  ``mu1 = 2 sigma^2 / (1 + xi + 2 sigma) (E / sigma + B (1/6 + E) / 2)``,
  ``mu2 = sigma (1/6 + E) / (1 + xi + 2 sigma)``, ``mu3 = pi R dP / lambda``;
* ``K = mu3 (mu0 - mu2 (w T)^2 / 4)``, ``k = mu3 mu1 w T / 2``, ``C = mu3 mu1 T``,
  ``c = mu3 mu2 w T^2``, ``M = mu3 mu2 T^2``.

``n0 = 0.079``, ``m0 = -0.25`` are Blasius' smooth-pipe constants with the hydraulic
diameter ``2 C`` (Childs fits ``n0 = 0.066`` to Yamada's seal data; the 17 % difference
is inside the seal's stated +-30 % model uncertainty). The direct stiffness ``mu3 mu0``
is the Lomakin effect; for ``m0 = 0`` at standstill it equals the first-principles
result ``pi R L dP (1 + xi) sigma / (C (1 + xi + 2 sigma)^2)``, which the tests check
independently, as they check all five coefficients against a separate hand calculation.
The force on the rotor is ``-[K k; -k K] q - [C c; -c C] q' - M q''``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from amb_env.model.components import _check_positive

N0_BLASIUS, M0_BLASIUS = 0.079, -0.25


@dataclass(frozen=True)
class SealCoefficients:
    """Rotordynamic coefficients [N/m, N/m, N s/m, N s/m, kg] and leakage [m^3/s]."""

    K: float
    k: float
    C: float
    c: float
    M: float
    leakage: float
    axial_velocity: float


@dataclass(frozen=True)
class SealParams:
    """Wear-ring geometry and fluid.

    Parameters
    ----------
    radius : float
        Seal radius [m].
    length : float
        Seal length [m].
    clearance : float
        Radial clearance [m].
    entrance_loss : float
        Entrance loss factor ``xi`` [-].
    rho, nu : float
        Fluid density [kg/m^3] and kinematic viscosity [m^2/s] (water, 20 C).
    head_fraction : float
        Fraction of the pump head that drops across the seal [-].
    fill : float
        Liquid fill of the gap, 1 = flooded, 0 = dry (dry-run fault) [-].
    cross_coupling : bool
        ``False`` drops the cross-coupled terms ``k``, ``c`` (effect catalog).
    cross_coupling_scale : float
        Factor on the cross-coupled stiffness ``k`` and damping ``c`` [-] (model
        uncertainty of the swirl; effect catalog).
    damping_scale : float
        Factor on the direct damping ``C`` [-].
    design_clearance : float or None
        Clearance the pump curve holds for [m] (set by the wear fault; ``None``: the
        clearance itself). A larger clearance leaks more and moves the impeller's
        operating point (:mod:`amb_env.model.hydraulics`). Left out of the ``repr``
        (cache keys): it is set only from a base parameter set, whose key is part of
        every variant's key.
    """

    radius: float = 0.040
    length: float = 0.020
    clearance: float = 0.20e-3
    entrance_loss: float = 0.1
    rho: float = 998.0
    nu: float = 1.0e-6
    head_fraction: float = 0.75
    fill: float = 1.0
    cross_coupling: bool = True
    cross_coupling_scale: float = 1.0
    damping_scale: float = 1.0
    design_clearance: float | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        _check_positive(self, "radius", "length", "clearance", "rho", "nu", "head_fraction")
        _check_positive(self, "cross_coupling_scale", "damping_scale", allow_zero=True)
        _check_positive(self, "entrance_loss", "fill", allow_zero=True)
        if self.design_clearance is not None and not self.design_clearance > 0:
            raise ValueError(f"SealParams.design_clearance = {self.design_clearance!r}: must be > 0 [m] or None")
        if self.fill > 1:
            raise ValueError(f"SealParams.fill = {self.fill!r}: must be in [0, 1]")

    def coefficients(self, head_m: float, speed_rpm: float) -> SealCoefficients:
        """Coefficients at pump head ``head_m`` [m] and shaft speed ``speed_rpm`` [rpm]."""
        dP = self.head_fraction * self.rho * 9.81 * max(head_m, 0.0)
        if dP <= 0 or self.fill == 0:
            return SealCoefficients(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        w = speed_rpm * 2 * math.pi / 60
        V, sigma = self._axial_flow(dP, w)
        xi, m0 = self.entrance_loss, M0_BLASIUS
        den = 1 + xi + 2 * sigma
        B = 1 + (1 + m0) * _axial_share(self.radius * w / V)  # 4 b^2 beta = 4 b^2 / (1 + 4 b^2)
        E = (1 + xi) / (2 * (1 + xi + B * sigma))
        mu0 = 2 * sigma**2 * E * (1 - m0) / den
        mu1 = 2 * sigma**2 / den * (E / sigma + B * (1 / 6 + E) / 2)
        mu2 = sigma * (1 / 6 + E) / den
        mu3 = math.pi * self.radius * dP * self.length / (sigma * self.clearance)
        T = self.length / V
        f = self.fill
        cc = self.cross_coupling_scale if self.cross_coupling else 0.0
        return SealCoefficients(
            K=f * mu3 * (mu0 - mu2 * (w * T) ** 2 / 4),
            k=f * cc * mu3 * mu1 * w * T / 2,
            C=f * self.damping_scale * mu3 * mu1 * T,
            c=f * cc * mu3 * mu2 * w * T**2,
            M=f * mu3 * mu2 * T**2,
            leakage=2 * math.pi * self.radius * self.clearance * V,
            axial_velocity=V,
        )

    def friction_factor(self, V: float, w: float) -> float:
        """Hirs' friction factor [-] at axial velocity ``V`` [m/s] and shaft speed ``w`` [rad/s]."""
        Ra = 2 * V * self.clearance / self.nu
        x = self.radius * w / V  # 1 / b: circumferential (rotor surface) over axial velocity
        return N0_BLASIUS * Ra**M0_BLASIUS * (1 + x * x / 4) ** ((1 + M0_BLASIUS) / 2)

    def _axial_flow(self, dP: float, w: float) -> tuple[float, float]:
        """Solve ``dP = (1 + xi + 2 sigma(V, w)) rho V^2 / 2`` by fixed-point iteration."""
        V = math.sqrt(2 * dP / (self.rho * (1 + self.entrance_loss)))
        sigma = 0.0
        for _ in range(200):
            sigma = self.friction_factor(V, w) * self.length / self.clearance
            V_new = math.sqrt(2 * dP / (self.rho * (1 + self.entrance_loss + 2 * sigma)))
            if abs(V_new - V) < 1e-12 * V:
                break
            V = 0.5 * (V + V_new)
        return V, sigma


def _axial_share(x: float) -> float:
    """``4 b^2 / (1 + 4 b^2)`` with ``b = 1 / x`` (``x = R w / V``), finite at standstill."""
    return 1.0 / (1.0 + x * x / 4)
