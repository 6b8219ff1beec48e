"""Discrete closed loop of plant and digital controller, interconnected by signal name.

The continuous plant is sampled with a zero-order hold at ``fs``. The loop, with the
signal names of :mod:`amb_env.channels`::

    x_* = s_* + n_sens_*                       (measured displacement, with noise)
    u_c_* = -C(z) x_*                          (controller)
    u_d_* = z^-d u_c_*                         (computation delay)
    i_ref_* = u_d_* + u_test_*                 (test signal added to the current reference)

Inputs: ``u_test_*`` [A], ``f_imp_x/y`` [N], ``n_sens_*`` [m]. Outputs: ``x_*`` [m],
``i_*`` [A].

Two equivalent assemblies: :func:`closed_loop` joins the blocks with
:func:`control.interconnect` (the reference path, kept for the nominal rigs so that their
models stay bit-identical), :func:`closed_loop_direct` writes the same interconnection
as matrices (:func:`connect`) and samples the plant with one matrix exponential: the same
blocks, the same state order, about 10x faster; the two agree to rounding (checked in
``tests/test_fleet.py``). Fleet units are built with the direct path.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import control as ct
import numpy as np
import scipy.linalg

from amb_env.channels import AXES, INPUTS, OUTPUTS
from amb_env.model.controller import controller_block, delay_block
from amb_env.model.plant import amplifier_block, eddy_block, plant, rotor_block, sensor_block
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


def connect(blocks: Sequence[ct.StateSpace], wiring: Mapping[str, Sequence[str]], inputs: Sequence[str],
            outputs: Mapping[str, Sequence[str]]) -> tuple[np.ndarray, ...]:
    """Interconnect state-space blocks by signal name, as matrices ``(A, B, C, D)``.

    Parameters
    ----------
    blocks : sequence of control.StateSpace
        Blocks with labelled signals (all continuous or all of one sample time); the
        states are stacked in block order, as :func:`control.interconnect` does.
    wiring : mapping
        Every block input name -> the signals summed into it (block outputs or ``inputs``).
    inputs : sequence of str
        External input names (columns of ``B``, ``D``).
    outputs : mapping
        External output name -> the signals summed into it (rows of ``C``, ``D``).

    With block outputs ``y = C x + D u`` and block inputs ``u = F y + G w``, the loop is
    solved once, ``y = (I - D F)^-1 (C x + D G w)`` (an algebraic loop raises
    ``numpy.linalg.LinAlgError``).
    """
    A = _block_diag([b.A for b in blocks])
    B = _block_diag([b.B for b in blocks])
    C = _block_diag([b.C for b in blocks])
    D = _block_diag([b.D for b in blocks])
    y_idx = {name: k for k, name in enumerate(n for b in blocks for n in b.output_labels)}
    w_idx = {name: k for k, name in enumerate(inputs)}
    F, G = _routing([n for b in blocks for n in b.input_labels], wiring, y_idx, w_idx)
    H, J = _routing(list(outputs), outputs, y_idx, w_idx)
    L = np.linalg.solve(np.eye(len(y_idx)) - D @ F, np.hstack([C, D @ G]))
    Ly_x, Ly_w = L[:, : A.shape[0]], L[:, A.shape[0]:]
    return (A + B @ F @ Ly_x, B @ (F @ Ly_w + G), H @ Ly_x, H @ Ly_w + J)


def _block_diag(mats: Sequence[np.ndarray]) -> np.ndarray:
    """Block-diagonal matrix of ``mats`` (2-D, empty dimensions allowed), like
    :func:`scipy.linalg.block_diag` but several times faster for a few small blocks."""
    mats = [np.atleast_2d(np.asarray(m, dtype=float)) for m in mats]
    out = np.zeros((sum(m.shape[0] for m in mats), sum(m.shape[1] for m in mats)))
    r = c = 0
    for m in mats:
        out[r:r + m.shape[0], c:c + m.shape[1]] = m
        r, c = r + m.shape[0], c + m.shape[1]
    return out


def _routing(names: Sequence[str], sources: Mapping[str, Sequence[str]], y_idx: Mapping[str, int],
             w_idx: Mapping[str, int]) -> tuple[np.ndarray, np.ndarray]:
    """0/1 matrices summing block outputs (``y_idx``) and inputs (``w_idx``) into ``names``."""
    Fy, Fw = np.zeros((len(names), len(y_idx))), np.zeros((len(names), len(w_idx)))
    for r, name in enumerate(names):
        for src in sources[name]:
            if src in y_idx:
                Fy[r, y_idx[src]] += 1.0
            elif src in w_idx:
                Fw[r, w_idx[src]] += 1.0
            else:
                raise KeyError(f"connect: signal {src!r} (into {name!r}) is neither a block output nor an input")
    return Fy, Fw


def _zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold sampling with one exponential of ``[[A, B], [0, 0]] dt``
    (the method of :func:`scipy.signal.cont2discrete`)."""
    n, m = B.shape
    em = scipy.linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * dt)
    return em[:n, :n], em[:n, n:]


def closed_loop_direct(p: RigParams, op: OperatingPoint, *, check: bool = True,
                       basis: np.ndarray | None = None, theta: np.ndarray | None = None) -> ct.StateSpace:
    """:func:`closed_loop` assembled as matrices (same blocks, same state order).

    ``theta`` overrides the impeller coefficients of ``op``
    (:func:`~amb_env.model.plant.impeller_coefficients`).

    The controller and delay blocks are cached per :class:`ControllerParams`, so a fleet
    of units with one controller discretises it once.
    """
    dt = p.controller.dt
    i_ref, i_ = [f"i_ref_{a}" for a in AXES], [f"i_{a}" for a in AXES]
    blocks = [amplifier_block(p), eddy_block(p), rotor_block(p, op, basis, theta), sensor_block(p)]
    wiring = {n: [n] for b in blocks for n in b.input_labels}  # each block input from its namesake
    p_in, p_out = [*i_ref, "f_imp_x", "f_imp_y"], {**{f"s_{a}": [f"s_{a}"] for a in AXES}, **{s: [s] for s in i_}}
    Ac, Bc, Cc, Dc = connect(blocks, wiring, p_in, p_out)
    Ad, Bd = _zoh(Ac, Bc, dt)
    Pd = ct.ss(Ad, Bd, Cc, Dc, dt, inputs=p_in, outputs=list(p_out), name="plant_d")
    loop_wiring = {**{f"i_ref_{a}": [f"u_d_{a}", f"u_test_{a}"] for a in AXES},
                   "f_imp_x": ["f_imp_x"], "f_imp_y": ["f_imp_y"],
                   **{f"x_{a}": [f"s_{a}", f"n_sens_{a}"] for a in AXES},
                   **{f"u_c_{a}": [f"u_c_{a}"] for a in AXES}}
    outs = {**{f"x_{a}": [f"s_{a}", f"n_sens_{a}"] for a in AXES}, **{s: [s] for s in i_}}
    mats = connect([Pd, controller_block(p.controller), delay_block(p.controller)], loop_wiring, INPUTS, outs)
    sys = ct.ss(*mats, dt, inputs=list(INPUTS), outputs=list(OUTPUTS), name=f"loop_{p.name}")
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
