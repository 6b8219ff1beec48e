"""Operating point of the impeller: head, impeller flow and wear-ring leakage, per fault.

The rig's pump curve :meth:`~amb_env.model.rigs.RigParams.head_m` is the *net* curve of
the healthy pump (Table 1: head at the delivered flow ``Q``). Its impeller delivers
``Q + Q_L`` (``Q_L``: the wear-ring leakage back to the eye, here through the annular
seal of :mod:`amb_env.model.seal`), so the impeller's own curve is
``H_imp(Q + Q_L0) = H(Q)`` with ``Q_L0`` the leakage at the design clearance. Two faults
move the operating point (Gülich, *Centrifugal Pumps*, 3rd ed., Springer 2014, sec. 3.6
(leakage losses), sec. 4.2 (head curve), sec. 6.7 (two-phase flow and dry run)):

* **wear** (clearance ``c > c_design``): the leakage grows to ``Q_L(c, H)``, the impeller
  must deliver ``Q + Q_L`` and moves out on its curve,
  ``H = H(Q + Q_L(c, H) - Q_L0)``, solved by fixed-point iteration (the seal's ``dP``
  follows the head: ``dP = head_fraction rho g H``). The seal's coefficients are
  evaluated at this head, the hydraulic excitation at the impeller flow ``Q + dQ``.
* **dry run** (seal fill ``f = 1 - s``): a fraction ``f`` of the impeller passage holds
  liquid. The developed head and every liquid-borne force (broadband hydraulic force,
  blade-pass force) scale with ``f``; the seal coefficients carry their own factor
  ``f`` (:class:`~amb_env.model.seal.SealParams` ``fill``) at the liquid's head, so
  the seal law is unchanged.

The reference state, loose_nut and a dry run are at ``dQ = 0`` (their seal and head are
exactly the curve's); only a clearance above ``SealParams.design_clearance`` moves the
point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from amb_env.model.rigs import REFERENCE_TEMPERATURE_C, OperatingPoint, RigParams
from amb_env.model.seal import SealParams
from amb_env.model.water import water_ratios

__all__ = ["PumpPoint", "hydraulic_factor", "pump_point"]

M3H = 3600.0  # [m^3/h] per [m^3/s]
#: Growth of the liquid-borne excitation away from best-efficiency flow:
#: ``1 + OFF_BEP_GAIN (Q_imp / Q_n - 1)^2`` (an estimate, +200 % at 0 and 2 Q_n).
OFF_BEP_GAIN = 2.0


@dataclass(frozen=True)
class PumpPoint:
    """Where the impeller runs.

    Attributes
    ----------
    head_m : float
        Developed head [m] (``fill`` times the liquid head).
    liquid_head_m : float
        Head of the liquid on the pump curve at the impeller flow [m]; the seal's ``dP``.
    impeller_flow_m3h : float
        Flow through the impeller, delivered flow plus the leakage above the design
        leakage [m^3/h].
    leakage_m3h : float
        Wear-ring leakage at this point [m^3/h].
    design_leakage_m3h : float
        Leakage of the design clearance at the healthy point [m^3/h].
    fill : float
        Liquid fill of the pump [-] (1 flooded, 0 dry).
    seal : SealParams
        The seal with the water's density and viscosity at the point's temperature.
    """

    head_m: float
    liquid_head_m: float
    impeller_flow_m3h: float
    leakage_m3h: float
    design_leakage_m3h: float
    fill: float
    seal: SealParams


def _leakage_m3h(seal: SealParams, clearance: float, head_m: float, speed_rpm: float) -> float:
    flooded = replace(seal, clearance=clearance, fill=1.0)
    return flooded.coefficients(head_m, speed_rpm).leakage * M3H


def pump_point(params: RigParams, op: OperatingPoint) -> PumpPoint:
    """The impeller's operating point of ``params`` (fault applied) at ``op`` (module docstring).

    Raises
    ------
    RuntimeError
        If the wear fixed point does not converge (never seen: ``|dH/dH| < 0.1`` on
        both rigs).
    """
    seal = params.seal
    if op.temperature_c != REFERENCE_TEMPERATURE_C:
        rho_ratio, nu_ratio = water_ratios(op.temperature_c, REFERENCE_TEMPERATURE_C)
        seal = replace(seal, rho=seal.rho * rho_ratio, nu=seal.nu * nu_ratio)
    h0 = params.head_m(op)
    c_design = seal.clearance if seal.design_clearance is None else seal.design_clearance
    q_l0 = _leakage_m3h(seal, c_design, h0, op.speed_rpm)
    head, dq, q_l = h0, 0.0, q_l0
    if seal.clearance != c_design:
        for _ in range(100):
            q_l = _leakage_m3h(seal, seal.clearance, head, op.speed_rpm)
            dq = q_l - q_l0
            new = params.head_m(replace(op, flow_m3h=op.flow_m3h + dq))
            if abs(new - head) <= 1e-12 * max(abs(head), 1.0):
                head = new
                break
            head = new
        else:
            raise RuntimeError(f"pump_point: the wear operating point did not converge (head {head!r} m)")
    f = seal.fill
    return PumpPoint(head_m=f * head, liquid_head_m=head, impeller_flow_m3h=op.flow_m3h + dq,
                     leakage_m3h=q_l, design_leakage_m3h=q_l0, fill=f, seal=seal)


def hydraulic_factor(params: RigParams, op: OperatingPoint) -> float:
    """Scale of the liquid-borne excitation at ``op`` relative to the nominal point [-].

    ``(rho / rho_ref) (n / n_n)^2 (1 + 2 (Q_imp / Q_n - 1)^2) f``: the affinity law
    (force ~ rho n^2 D^4, Gülich sec. 9.3 / 10.7), a rise away from best-efficiency
    flow (recirculation at part load, impeller-volute interaction at over-load; an
    estimate), the impeller flow ``Q_imp`` of :func:`pump_point` (wear moves it out on
    the curve) and the liquid fill ``f`` (dry run). Exactly the healthy law when
    ``Q_imp = Q`` and ``f = 1``.
    """
    nr = op.speed_rpm / params.nominal.speed_rpm
    point = pump_point(params, op) if _moves(params) else None
    q = op.flow_m3h if point is None else point.impeller_flow_m3h
    qr = q / params.nominal.flow_m3h
    factor = nr**2 * (1.0 + OFF_BEP_GAIN * (qr - 1.0) ** 2)
    if op.temperature_c != REFERENCE_TEMPERATURE_C:
        factor *= water_ratios(op.temperature_c, REFERENCE_TEMPERATURE_C)[0]
    if params.seal.fill != 1.0:
        factor *= params.seal.fill
    return factor


def _moves(params: RigParams) -> bool:
    """Whether the seal's clearance differs from its design clearance (worn)."""
    c = params.seal.design_clearance
    return c is not None and not math.isclose(c, params.seal.clearance, rel_tol=0, abs_tol=0)
