"""Discrete closed loop of plant and digital controller, interconnected by signal name.

The continuous plant is sampled with a zero-order hold at ``fs``. The loop, with the
signal names of :mod:`amb_env.channels`::

    x_* = s_* + n_sens_*                       (measured displacement, with noise)
    u_c_* = -C(z) x_*                          (controller)
    u_d_* = z^-d u_c_*                         (computation delay)
    i_ref_* = u_d_* + u_test_*                 (test signal added to the current reference)

Inputs: ``u_test_*`` [A], ``f_imp_x/y`` [N], ``n_sens_*`` [m]. Outputs: ``x_*`` [m],
``i_*`` [A].
"""

from __future__ import annotations

import control as ct
import numpy as np

from amb_env.channels import AXES, INPUTS, OUTPUTS
from amb_env.model.controller import controller_block, delay_block
from amb_env.model.plant import plant
from amb_env.model.rigs import OperatingPoint, RigParams


class UnstableLoopError(ValueError):
    """The closed loop has poles outside the unit circle."""


def discrete_plant(p: RigParams, op: OperatingPoint, basis: np.ndarray | None = None) -> ct.StateSpace:
    """The continuous plant sampled with a zero-order hold at the controller rate."""
    P = plant(p, op, basis)
    Pd = ct.sample_system(P, p.controller.dt, method="zoh")
    return ct.ss(Pd, inputs=P.input_labels, outputs=P.output_labels, name="plant_d")


def closed_loop(p: RigParams, op: OperatingPoint, *, check: bool = True,
                basis: np.ndarray | None = None) -> ct.StateSpace:
    """Full discrete closed loop (all physical and controller states).

    Raises
    ------
    UnstableLoopError
        If ``check`` and a pole lies on or outside the unit circle; the message lists
        the unstable poles as frequency [Hz] and growth rate.

    ``basis`` is the mechanical Ritz basis (default: the one of ``p`` itself); pass the
    reference rig's so that fault variants share their physical coordinates.
    """
    dt = p.controller.dt
    Pd = discrete_plant(p, op, basis)
    meas = [ct.summing_junction([f"s_{a}", f"n_sens_{a}"], f"x_{a}", name=f"meas_{a}") for a in AXES]
    ref = [ct.summing_junction([f"u_d_{a}", f"u_test_{a}"], f"i_ref_{a}", name=f"ref_{a}") for a in AXES]
    sys = ct.interconnect(
        [Pd, controller_block(p.controller), delay_block(p.controller), *meas, *ref],
        inputs=list(INPUTS), outputs=list(OUTPUTS), dt=dt, name=f"loop_{p.name}",
    )
    if check:
        check_stable(sys, p)
    return sys


def unstable_poles(sys: ct.StateSpace) -> np.ndarray:
    """Discrete poles with ``|z| >= 1``."""
    z = np.linalg.eigvals(sys.A)
    return z[np.abs(z) >= 1 - 1e-12]


def check_stable(sys: ct.StateSpace, p: RigParams) -> None:
    """Raise :class:`UnstableLoopError` naming the unstable poles and the controller."""
    bad = unstable_poles(sys)
    if bad.size:
        dt = p.controller.dt
        desc = ", ".join(
            f"{abs(np.angle(z)) / (2 * np.pi * dt):.1f} Hz (|z| = {abs(z):.4f})" for z in bad if z.imag >= 0
        )
        raise UnstableLoopError(
            f"closed loop of rig {p.name} is unstable with controller {p.controller}: "
            f"unstable poles at {desc}. Fix: retune controller.plane1/plane2 (kp, Td) or "
            f"reduce the delay."
        )
