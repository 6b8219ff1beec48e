"""The impeller as its own rigid body on the shaft seat, held by a clamped joint.

The impeller (every disk at the ``impeller`` node) is not part of the shaft FE model: it
is a rigid body with four DOF ``(x, y, phi_x, phi_y)`` appended after the shaft nodes,
joined to the shaft seat node by a joint with a radial and a tilt spring and their
(viscous-equivalent) friction damping. Per bending plane, with ``w`` a translation and
``phi`` a rotation, the joint's energy is

.. math:: V = \\tfrac12 k_r (w_b - w_s)^2 + \\tfrac12 k_t (\\varphi_b - \\varphi_s)^2

(no radial-tilt coupling: the joint's elastic centre is taken at the seat node). The wear
ring (the ``seal`` node's axial position) and the entrained liquid belong to the impeller,
so the seal forces act on the body at the offset ``a = z_seal - z_impeller`` (a point of
the body moves ``w_b + a phi_b``) and the added mass on its translations.

Clamping law (see ``docs/physics_parameters.md``, section 12a). The
clamped joint is stiff enough to act as part of the shaft, as in the model the geometry
was calibrated with (its modes lie above 25 kHz; the closed loop differs from a rigid
attachment by < 3e-4 of the peak test -> displacement response). As the nut loosens, the
contact stiffness of the hub face falls with the clamping preload (rough flat contacts:
stiffness proportional to load, Kendall & Tabor 1971), down to the stiffness of the
loose hub held by its fit, key and axial thrust. Severity ``s`` in [0, 1] runs
geometrically between the two (equal severity steps, equal stiffness ratios; a preload
that falls linearly would leave the joint rigid until the last per cent of ``s``):

.. math:: k(s) = k_{clamped}^{1 - s} k_{loose}^{s}, \\qquad c = \\eta(s)\\,k(s) / \\omega_1,
   \\qquad \\eta(s) = \\eta_{loose}\\,s

with the joint loss factor growing as the hub starts to slip (micro-slip friction; Beards
1982; Gaul & Nitsche 2001), turned into a viscous equivalent at the first free-free
bending frequency ``omega_1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from amb_env.model.rotor import Disk, add_disk

#: DOF of the impeller body, appended after the shaft nodes.
BODY_DOF = 4


@dataclass(frozen=True)
class HubJointParams:
    """The impeller hub joint on the shaft seat (SI units).

    Parameters
    ----------
    clamped_radial_stiffness, clamped_tilt_stiffness : float
        Radial [N/m] and tilt [N m/rad] stiffness of the clamped joint (nominal nut preload).
    loose_radial_stiffness, loose_tilt_stiffness : float
        The same with the nut loose (severity 1): hub held by fit, key and axial thrust.
    looseness : float
        Severity of the loosening in [0, 1] (0: clamped); set by the ``loose_nut`` fault.
    loose_loss_factor : float
        Joint loss factor at ``looseness = 1`` [-] (0 when clamped, linear in between).
    fit_clearance : float
        Diametral clearance of the hub bore on the seat [m]; the impeller can shift by
        half of it (:func:`fit_eccentricity`).
    """

    clamped_radial_stiffness: float
    clamped_tilt_stiffness: float
    loose_radial_stiffness: float
    loose_tilt_stiffness: float
    looseness: float = 0.0
    loose_loss_factor: float = 0.1
    fit_clearance: float = 30e-6

    def __post_init__(self) -> None:
        for name in ("clamped_radial_stiffness", "clamped_tilt_stiffness", "loose_radial_stiffness",
                     "loose_tilt_stiffness"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"HubJointParams.{name} = {value!r}: must be finite and > 0 [N/m or N m/rad]")
        for name in ("loose_loss_factor", "fit_clearance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"HubJointParams.{name} = {value!r}: must be finite and >= 0")
        if not 0.0 <= self.looseness <= 1.0:
            raise ValueError(f"HubJointParams.looseness = {self.looseness!r}: must be in [0, 1] (0 = clamped)")

    @property
    def radial_stiffness(self) -> float:
        """Radial joint stiffness at the current looseness [N/m]."""
        return _geometric(self.clamped_radial_stiffness, self.loose_radial_stiffness, self.looseness)

    @property
    def tilt_stiffness(self) -> float:
        """Tilt joint stiffness at the current looseness [N m/rad]."""
        return _geometric(self.clamped_tilt_stiffness, self.loose_tilt_stiffness, self.looseness)

    @property
    def loss_factor(self) -> float:
        """Joint loss factor at the current looseness, ``eta_loose s`` [-]."""
        return self.loose_loss_factor * self.looseness


def _geometric(clamped: float, loose: float, s: float) -> float:
    return clamped ** (1.0 - s) * loose**s if 0.0 < s < 1.0 else (clamped if s == 0.0 else loose)


def fit_eccentricity(joint: HubJointParams, severity: float) -> float:
    """Added eccentricity of the impeller mass from its shift on the fit [m].

    The loosened impeller settles off-centre in its bore: ``e = s c / 2`` at severity
    ``s`` in [0, 1], ``c`` the diametral :attr:`HubJointParams.fit_clearance` (at ``s = 1``
    the hub touches the seat on one side).
    """
    if not 0.0 <= severity <= 1.0:
        raise ValueError(f"severity = {severity!r}: must be in [0, 1]")
    return severity * joint.fit_clearance / 2.0


def fit_unbalance_force(params: Any, speed_rpm: float, severity: float | np.ndarray) -> float | np.ndarray:
    """Amplitude of the added 1x force of an impeller shifted on its fit [N].

    ``F = m_imp e(s) Omega^2`` with the impeller's mass ``m_imp`` (the disks at the
    ``impeller`` node of ``params``, a :class:`~amb_env.model.rigs.RigParams`) and
    ``e(s) = s c / 2`` (:func:`fit_eccentricity`); ``severity`` may be an array (one value
    per sample).
    """
    s = np.asarray(severity, dtype=float)
    if np.any((s < 0) | (s > 1)):
        raise ValueError(f"severity = {severity!r}: must be in [0, 1]")
    imp = params.node("impeller")
    mass = sum(d.mass for d in params.disks if d.node == imp)
    omega = 2 * np.pi * speed_rpm / 60.0
    out = mass * s * params.joint.fit_clearance / 2.0 * omega**2
    return float(out) if out.ndim == 0 else out


def planar_joint(kr: float, kt: float) -> np.ndarray:
    """Joint stiffness (or damping) of one plane on ``(w_s, phi_s, w_b, phi_b)`` [N/m, N m/rad]."""
    out = np.zeros((4, 4))
    for i, k in ((0, kr), (1, kt)):
        out[np.ix_([i, i + 2], [i, i + 2])] = k * np.array([[1.0, -1.0], [-1.0, 1.0]])
    return out


def split_disks(disks: tuple[Disk, ...], impeller_node: int) -> tuple[tuple[Disk, ...], tuple[Disk, ...]]:
    """``(shaft disks, body disks)``: the disks at the impeller node make up the body."""
    return (tuple(d for d in disks if d.node != impeller_node),
            tuple(d for d in disks if d.node == impeller_node))


def add_body(joint: HubJointParams, body: tuple[Disk, ...], seat: int, nb: int, w1: float,
             M: np.ndarray, D: np.ndarray, K: np.ndarray, G: np.ndarray) -> None:
    """Add the impeller body (DOF ``nb .. nb + 3``) and its joint to the seat node, in place.

    Parameters
    ----------
    joint : HubJointParams
        Joint parameters (stiffness at its preload, loss factor).
    body : tuple of Disk
        The impeller's disks (mass [kg], ``Id``, ``Ip`` [kg m^2]).
    seat : int
        Shaft node of the seat.
    nb : int
        First DOF of the body.
    w1 : float
        Angular frequency the loss factor is converted at [rad/s].
    M, D, K, G : ndarray
        Mass, damping, stiffness and gyroscopic (per rad/s) matrices.
    """
    for d in body:
        add_disk(M, G, d, nb)
    kj = planar_joint(joint.radial_stiffness, joint.tilt_stiffness)
    cj = kj * (joint.loss_factor / w1)
    for w, p in ((0, 2), (1, 3)):  # plane x: (x, phi_x); plane y: (y, phi_y)
        idx = [4 * seat + w, 4 * seat + p, nb + w, nb + p]
        K[np.ix_(idx, idx)] += kj
        D[np.ix_(idx, idx)] += cj
