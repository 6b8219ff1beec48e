"""Continuous-time plant: elastic rotor + seal + housing + bearings + amplifiers + sensors.

The blocks are python-control state-space systems with named signals, joined with
:func:`control.interconnect`:

``i_ref_* -> [amplifier] -> i_* -> [eddy lag] -> i_eff_* -> [rotor+bearings] -> d_* ->
[sensor] -> s_*``, with the impeller force ``f_imp_x, f_imp_y`` as a second rotor input.

The rotor block includes the impeller as a rigid body on its hub joint
(:mod:`amb_env.model.joint`), the negative bearing stiffness ``ks``, the seal forces, the
housing mode (eq. 4-5) and gyroscopics at the given speed. Its displacement outputs are
taken in the sensor planes, relative to the housing the sensors are mounted on.
"""

from __future__ import annotations

import math
from functools import lru_cache

import control as ct
import numpy as np

from amb_env.channels import AXES
from amb_env.model.component_faults import (
    AMPLIFIER_AXIS_BANDWIDTH,
    MAGNET_AXIS_FACTOR,
    SENSOR_AXIS_GAIN,
    axis_factors,
)
from amb_env.model.hydraulics import pump_point
from amb_env.model.joint import BODY_DOF, add_body, split_disks
from amb_env.model.rigs import REFERENCE_TEMPERATURE_C, OperatingPoint, RigParams
from amb_env.model.rotor import assemble, free_free_bending_hz
from amb_env.model.water import water_ratios


def mechanical_matrices(p: RigParams, op: OperatingPoint,
                        theta: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Second-order matrices ``M, D, K`` (speed terms included), and force/output maps.

    DOF order: the shaft nodes (4 each), the impeller body (4, :mod:`amb_env.model.joint`),
    then the housing (1, if enabled). ``theta`` overrides the impeller coefficients of
    ``op`` (:func:`impeller_coefficients`: seal ``K, k, C, c, M`` and the fluid added mass),
    e.g. to differentiate the loop with respect to them.

    Returns
    -------
    dict
        ``M, D, K`` (n, n); ``B_bearing`` (n, 4) per N of axis force; ``B_imp`` (n, 2) on
        the impeller body; ``C_sensor`` (4, n) sensor-plane displacement relative to the
        housing.
    """
    shaft_disks, body = split_disks(p.disks, p.node("impeller"))
    rm = _rotor_matrices(p.elements, shaft_disks)
    n_r, nh = rm.n_dof, rm.n_dof + BODY_DOF  # shaft DOF, then the impeller body's, then the housing's
    has_h = p.housing.enabled
    n = nh + (1 if has_h else 0)
    M, K, D, G = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    M[:n_r, :n_r], K[:n_r, :n_r], G[:n_r, :n_r] = rm.M, rm.K, rm.G
    w1 = 2 * math.pi * _first_bending_hz(p.elements, p.disks)
    D[:n_r, :n_r] = (2 * p.shaft_damping / w1) * rm.K
    add_body(p.joint, body, p.node("impeller"), n_r, w1, M, D, K, G)
    omega = (op.speed_rpm if p.gyro_speed_rpm is None else p.gyro_speed_rpm) * 2 * math.pi / 60
    if p.gyroscopic:
        D += omega * G
    _add_impeller(p, impeller_coefficients(p, op) if theta is None else np.asarray(theta, float), M, D, K, n_r)
    B = np.zeros((n, 4))
    C = np.zeros((4, n))
    gain = p.sensor.gain * axis_factors(p, SENSOR_AXIS_GAIN)
    ks = np.array([(p.bearing1 if ax[1] == "1" else p.bearing2).ks for ax in AXES]) * axis_factors(
        p, MAGNET_AXIS_FACTOR)
    for a, axis in enumerate(AXES):
        plane = int(axis[1])
        dof = 0 if axis[0] == "x" else 1
        ib = 4 * p.node(f"bearing{plane}") + dof
        sensor_node = p.node(f"bearing{plane}") if p.sensor.collocated else p.node(f"sensor{plane}")
        K[ib, ib] -= ks[a]
        B[ib, a] = 1.0
        C[a, 4 * sensor_node + dof] = gain[a]
        if has_h and plane == p.housing.plane:
            e = _housing_direction(p)[dof]
            # bearing acts on the relative displacement x_r - e h (energy -ks/2 (x_r - e h)^2)
            K[ib, nh] += ks[a] * e
            K[nh, ib] += ks[a] * e
            K[nh, nh] -= ks[a] * e * e
            B[nh, a] = -e
            C[a, nh] = -gain[a] * e
    if has_h:
        h = p.housing
        wh = 2 * math.pi * h.f0_hz
        M[nh, nh] += h.modal_mass
        K[nh, nh] += h.modal_mass * wh**2
        D[nh, nh] += 2 * h.damping * wh * h.modal_mass
    B_imp = np.zeros((n, 2))
    B_imp[n_r, 0] = B_imp[n_r + 1, 1] = 1.0  # on the impeller body
    return dict(M=M, D=D, K=K, B_bearing=B, B_imp=B_imp, C_sensor=C)


@lru_cache(maxsize=64)
def _rotor_matrices(elements: tuple, disks: tuple):
    """The free-free rotor FE (:func:`assemble`), cached: the fault variants, speeds and operating
    points of a unit share it (read-only arrays; callers copy them into their matrices)."""
    rm = assemble(elements, disks)
    for a in (rm.M, rm.K, rm.G):
        a.flags.writeable = False
    return rm


@lru_cache(maxsize=256)
def _first_bending_hz(elements: tuple, disks: tuple) -> float:
    """First free-free bending frequency [Hz] (cached: the fault variants of a unit share it)."""
    return float(free_free_bending_hz(elements, disks, n=1)[0])


def _housing_direction(p: RigParams) -> tuple[float, float]:
    ang = math.radians(p.housing.direction_deg)
    return math.cos(ang), math.sin(ang)


#: The impeller coefficients of :func:`impeller_coefficients`, in order, and their units.
IMPELLER_COEFFICIENTS: tuple[tuple[str, str], ...] = (
    ("seal_K", "N/m"), ("seal_k", "N/m"), ("seal_C", "N s/m"), ("seal_c", "N s/m"), ("seal_M", "kg"),
    ("added_mass", "kg"))


def impeller_coefficients(p: RigParams, op: OperatingPoint) -> np.ndarray:
    """The operating point's only way into the mechanics: seal (eq. 3) and added mass.

    Returns ``[K, k, C, c, M, m_a]``: the seal's direct and cross-coupled stiffness [N/m],
    direct and cross-coupled damping [N s/m] and added mass [kg] at the seal node, and the
    impeller's fluid added mass [kg] (:data:`IMPELLER_COEFFICIENTS`). The seal sees the
    liquid head of :func:`~amb_env.model.hydraulics.pump_point` (flow acts through the pump
    curve's head, moved out on the curve by a worn seal's extra leakage). Away from the
    reference water temperature the seal's ``rho``, ``nu`` and the added mass follow
    :func:`~amb_env.model.water.water_ratios` (at the reference: untouched); speed also
    acts through the gyroscopic matrix.
    """
    point = pump_point(p, op)
    seal, added = point.seal, p.fluid_added_mass
    if op.temperature_c != REFERENCE_TEMPERATURE_C:
        added = added * water_ratios(op.temperature_c, REFERENCE_TEMPERATURE_C)[0]
    sc = seal.coefficients(point.liquid_head_m, op.speed_rpm)
    return np.array([sc.K, sc.k, sc.C, sc.c, sc.M, added], dtype=float)


def _add_impeller(p: RigParams, theta: np.ndarray, M: np.ndarray, D: np.ndarray, K: np.ndarray,
                  nb: int) -> None:
    """Stamp the impeller coefficients ``theta`` (:func:`impeller_coefficients`): seal forces
    at the seal node, fluid added mass on the impeller body (first DOF ``nb``).

    The seal stays on the shaft node, as in the model the geometry was calibrated with
    (on the impeller body at the same axial position it would move the third bending
    pair by -0.6 % (A) and -0.5 % (B) through the shaft's local bending).
    """
    sk, sk_x, sc, sc_x, sm, added = (float(v) for v in theta)
    s = 4 * p.node("seal")
    ix = [s, s + 1]
    K[np.ix_(ix, ix)] += np.array([[sk, sk_x], [-sk_x, sk]])
    D[np.ix_(ix, ix)] += np.array([[sc, sc_x], [-sc_x, sc]])
    M[np.ix_(ix, ix)] += sm * np.eye(2)
    M[nb, nb] += added
    M[nb + 1, nb + 1] += added


#: Mechanical modes up to this frequency are kept as states; the rest act quasi-statically.
RITZ_CUTOFF_HZ = 10_000.0


@lru_cache(maxsize=64)
def ritz_basis(p: RigParams, cutoff_hz: float = RITZ_CUTOFF_HZ) -> np.ndarray:
    """Undamped modes of the rig's *reference* mechanics at 0 rpm below ``cutoff_hz``,
    enriched with the static attachment modes of the places the faults change.

    Every fault variant and speed of a rig is projected on this one basis, so that all
    variants share the same physical coordinates (needed for continuous fault switching).
    Modes of the bearing-supported rotor (``K`` includes ``-ks``) are real; unstable
    (negative ``omega^2``) ones are kept as well. The faults change the mechanics locally:
    the seal's forces (dry_run, wear), the impeller's added mass (dry_run) and the hub
    joint (loose_nut). The static responses ``K^-1 F`` to unit forces at the seal node and
    on the impeller body, and to unit force and moment pairs across the joint, are added
    (Craig & Bampton's constraint-mode idea; a local change ``dK`` has its modes in the span
    of the low modes and these vectors, to first order), and the enriched space is
    re-diagonalised (Rayleigh-Ritz), so the basis stays ``M``-orthonormal. Cached per
    parameter set (read-only array), so the variants of a unit compute it once.
    """
    from scipy.linalg import eigh

    mm = mechanical_matrices(p, OperatingPoint(0.0, p.nominal.flow_m3h))
    M, K = mm["M"], mm["K"]
    w2, phi = eigh(K, M)
    modes = phi[:, w2 < (2 * math.pi * cutoff_hz) ** 2]
    static = np.linalg.solve(K, _attachment_loads(p, K.shape[0]))
    # M-orthogonalise the static vectors against the modes, then Rayleigh-Ritz on the span
    static -= modes @ (modes.T @ (M @ static))
    q, r = np.linalg.qr(static)
    q = q[:, np.abs(np.diag(r)) > 1e-10 * np.abs(np.diag(r)).max()]
    span = np.hstack([modes, q])
    w2r, zr = eigh(span.T @ K @ span, span.T @ M @ span)
    out = span @ zr
    out.flags.writeable = False
    return out


def _attachment_loads(p: RigParams, n: int) -> np.ndarray:
    """Unit loads (n, 10): x, y at the seal node; x, y on the impeller body; radial and
    tilt pairs across the hub joint in both planes."""
    seal, seat, nb = 4 * p.node("seal"), 4 * p.node("impeller"), 4 * p.n_nodes
    F = np.zeros((n, 10))
    F[seal, 0] = F[seal + 1, 1] = 1.0
    F[nb, 2] = F[nb + 1, 3] = 1.0
    for k in range(4):  # x, y, phi_x, phi_y: +1 on the body, -1 on the seat
        F[nb + k, 4 + k], F[seat + k, 4 + k] = 1.0, -1.0
    F[nb + 2, 8] = F[nb + 3, 9] = 1.0  # moments on the body alone
    return F


def rotor_block(p: RigParams, op: OperatingPoint, basis: np.ndarray | None = None,
                theta: np.ndarray | None = None) -> ct.StateSpace:
    """Rotor with bearings' ``ks``, seal and housing: inputs ``i_eff_*``, ``f_imp_*``.

    The mechanics are projected on ``basis`` (default: :func:`ritz_basis`), and the
    modes left out enter as residual static flexibility, ``K^-1 - Phi K_r^-1 Phi^T``, a
    direct feedthrough from force to displacement: exact at DC. ``theta``: see
    :func:`mechanical_matrices`.
    """
    mm = mechanical_matrices(p, op, theta)
    M, D, K = mm["M"], mm["D"], mm["K"]
    phi = ritz_basis(p) if basis is None else basis
    ki = np.array([(p.bearing1 if ax[1] == "1" else p.bearing2).ki for ax in AXES]) * axis_factors(
        p, MAGNET_AXIS_FACTOR)
    Bf = np.hstack([mm["B_bearing"] * ki, mm["B_imp"]])
    Mr, Dr, Kr = phi.T @ M @ phi, phi.T @ D @ phi, phi.T @ K @ phi
    m = Mr.shape[0]
    Mr_inv = np.linalg.inv(Mr)
    A = np.block([[np.zeros((m, m)), np.eye(m)], [-Mr_inv @ Kr, -Mr_inv @ Dr]])
    B = np.vstack([np.zeros((m, Bf.shape[1])), Mr_inv @ phi.T @ Bf])
    Cq = mm["C_sensor"]
    C = np.hstack([Cq @ phi, np.zeros((4, m))])
    flex = np.linalg.solve(K, Bf) - phi @ np.linalg.solve(Kr, phi.T @ Bf)
    return ct.ss(A, B, C, Cq @ flex, inputs=[f"i_eff_{a}" for a in AXES] + ["f_imp_x", "f_imp_y"],
                 outputs=[f"d_{a}" for a in AXES], name="rotor")


def amplifier_block(p: RigParams) -> ct.StateSpace:
    """First-order current amplifiers, one per axis: ``i_ref_* -> i_*``, ``k_SR w_a / (s + w_a)``.

    ``w_a = 2 pi bandwidth_hz f_a`` with the per-axis factors ``f_a`` of
    :data:`~amb_env.model.component_faults.AMPLIFIER_AXIS_BANDWIDTH` (ones but on a shorted
    coil: a proportional current loop on an ``R, L`` coil has ``w = (Kp + R) / L``, and
    shorted turns lower ``L``; derivation in :mod:`amb_env.model.component_faults`). An
    ideal amplifier (``bandwidth_hz = None``) stays ideal whatever the factors.
    """
    amp = p.amplifier
    if amp.bandwidth_hz is None:
        sys = ct.ss([], [], [], amp.gain * np.eye(4))
    else:
        w = 2 * math.pi * amp.bandwidth_hz * axis_factors(p, AMPLIFIER_AXIS_BANDWIDTH)
        sys = ct.ss(-np.diag(w), np.diag(w * amp.gain), np.eye(4), 0)
    return ct.ss(sys, inputs=[f"i_ref_{a}" for a in AXES], outputs=[f"i_{a}" for a in AXES],
                 name="amplifier")


def eddy_lag_tf(corner_hz: float, order: int = 2) -> ct.TransferFunction:
    """Rational approximation of the eddy-current lag ``1 / (1 + sqrt(s / w_e))``.

    ``sqrt(s)`` is replaced by Oustaloup's recursive pole-zero approximation with
    ``2 order + 1`` pairs over 1 Hz .. 50 kHz, scaled to be exact at the band's geometric
    centre, so the phase lag grows like sqrt(omega) through the bearing bandwidth and the
    static gain is 1 (checked in the tests against the exact expression).
    """
    wb, wh, a, N = 2 * math.pi * 1.0, 2 * math.pi * 5.0e4, 0.5, order
    num, den = np.array([1.0]), np.array([1.0])
    for k in range(-N, N + 1):
        wz = wb * (wh / wb) ** ((k + N + 0.5 - a / 2) / (2 * N + 1))
        wp = wb * (wh / wb) ** ((k + N + 0.5 + a / 2) / (2 * N + 1))
        num, den = np.polymul(num, [1 / wz, 1]), np.polymul(den, [1 / wp, 1])
    wc = math.sqrt(wb * wh)
    jc = 1j * wc
    gain = wc**a / abs(np.polyval(num, jc) / np.polyval(den, jc))  # s^a ~ gain * num / den
    we = 2 * math.pi * corner_hz
    # 1 / (1 + s^a / we^a) = den / (den + gain / we^a * num)
    return ct.tf(den, np.polyadd(den, gain / we**a * num))


def eddy_block(p: RigParams) -> ct.StateSpace:
    """Force lag from eddy currents in the bearing laminations, ``i_* -> i_eff_*``."""
    ins, outs = [f"i_{a}" for a in AXES], [f"i_eff_{a}" for a in AXES]
    corner = p.bearing1.eddy_corner_hz
    if corner is None:
        return ct.ss([], [], [], np.eye(4), inputs=ins, outputs=outs, name="eddy")
    one = ct.ss(eddy_lag_tf(corner))
    sys = ct.append(*([one] * 4))
    return ct.ss(sys, inputs=ins, outputs=outs, name="eddy")


def sensor_block(p: RigParams) -> ct.StateSpace:
    """First-order sensor bandwidth, ``d_* -> s_*``."""
    w = 2 * math.pi * p.sensor.bandwidth_hz
    return ct.ss(-w * np.eye(4), w * np.eye(4), np.eye(4), 0, inputs=[f"d_{a}" for a in AXES],
                 outputs=[f"s_{a}" for a in AXES], name="sensor")


def plant(p: RigParams, op: OperatingPoint, basis: np.ndarray | None = None) -> ct.StateSpace:
    """The continuous plant: inputs ``i_ref_*, f_imp_x, f_imp_y``; outputs ``s_*, i_*``."""
    blocks = [amplifier_block(p), eddy_block(p), rotor_block(p, op, basis), sensor_block(p)]
    return ct.interconnect(
        blocks,
        inputs=[f"i_ref_{a}" for a in AXES] + ["f_imp_x", "f_imp_y"],
        outputs=[f"s_{a}" for a in AXES] + [f"i_{a}" for a in AXES],
        name="plant",
    )
