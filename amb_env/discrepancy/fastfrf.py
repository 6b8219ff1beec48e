"""Fast closed-loop responses on a few bins, without building the reduced model.

The discrete loop of :mod:`amb_env.model.closed_loop` is closed in the frequency domain, bin by
bin: with the ZOH-sampled plant ``Pd(z)`` (inputs ``i_ref``, ``f_imp``; outputs sensor
``s`` and current ``i``), the controller ``C(z)`` (``u_c = C x``, sign included) and the
delay ``D(z)``, the test signal enters as ``i_ref = D C x + u``, so::

    x = (I - Ps D C)^-1 Ps u,     i = Pi (D C x + u).

The controller and delay responses are cached per controller; the mechanical Ritz basis
is the nominal's (as in :func:`amb_env.model.build.full_loop`, up to the basis choice), so one
evaluation costs one plant assembly (as matrices, no python-control interconnection) and one
eigendecomposition (~15 ms on one core, against ~0.6 s for :func:`amb_env.model.build.build_model`).
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np

from amb_env.channels import AXES
from amb_env.model.components import ControllerParams, PIDParams
from amb_env.model.controller import delay_tf, pid_discrete
from amb_env.model.plant import amplifier_block, eddy_block, ritz_basis, rotor_block, sensor_block
from amb_env.model.rigs import RigParams


def _tf_at(tf, z: np.ndarray) -> np.ndarray:
    num, den = tf.num[0][0], tf.den[0][0]
    return np.polyval(num, z) / np.polyval(den, z)


@lru_cache(maxsize=64)
def _pid_frf(pid: PIDParams, dt: float, f_key: tuple[float, ...]) -> np.ndarray:
    return -_tf_at(pid_discrete(pid, dt), np.exp(2j * np.pi * np.asarray(f_key) * dt))


def _controller_frf(c: ControllerParams, f_key: tuple[float, ...]) -> tuple[np.ndarray, ...]:
    z = np.exp(2j * np.pi * np.asarray(f_key) * c.dt)
    return _pid_frf(c.plane1, c.dt, f_key), _pid_frf(c.plane2, c.dt, f_key), _tf_at(
        delay_tf(c), z)


_BASES: dict[tuple, np.ndarray] = {}


def _basis(p: RigParams) -> np.ndarray:
    """Ritz basis, shared by all parameter sets with the same mechanical DOF layout.

    The first parameter set seen per (rig, housing on/plane, shaft) layout defines it;
    the residual static flexibility keeps the projection exact at DC, and fits are
    anchored by the nominal correction of :class:`~amb_env.discrepancy.fit.Evaluator`.
    """
    key = (p.name, p.housing.enabled, p.housing.plane, len(p.elements))
    if key not in _BASES:
        _BASES[key] = ritz_basis(p)
    return _BASES[key]


_PLANTS: dict[tuple, np.ndarray] = {}


def _plant_frf(p: RigParams, op: tuple, f: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """ZOH-sampled plant response (K, 8, 4), cached on the plant's parameters."""
    key = (replace(p, controller=replace(p.controller, extra_delay_s=0.0, delay_samples=0)), op,
           tuple(f.tolist()), basis.shape)
    if key not in _PLANTS:
        if len(_PLANTS) > 256:
            _PLANTS.clear()
        _PLANTS[key] = _plant_frf_uncached(p, op, f, basis)
    return _PLANTS[key]


def _plant_frf_uncached(p: RigParams, op: tuple, f: np.ndarray,
                        basis: np.ndarray) -> np.ndarray:
    """The plant's blocks joined as matrices (:func:`~amb_env.model.closed_loop.connect`, the
    same blocks and wiring as :func:`~amb_env.model.plant.plant`), then the ZOH response from
    one eigendecomposition of the continuous ``A = V diag(lam) V^-1``: ``Ad = V diag(e^(lam dt))
    V^-1``, ``Bd = V diag((e^(lam dt) - 1) / lam) V^-1 B``, so ``Pd(z) = C V diag(1 / (z -
    e^(lam dt))) V^-1 Bd + D`` (the plant's poles are distinct; no matrix exponential)."""
    from amb_env.model.build import operating_point
    from amb_env.model.closed_loop import connect

    blocks = [amplifier_block(p), eddy_block(p), rotor_block(p, operating_point(p, *op), basis), sensor_block(p)]
    wiring = {n: [n] for b in blocks for n in b.input_labels}
    i_ref = [f"i_ref_{a}" for a in AXES]
    outs = {**{f"s_{a}": [f"s_{a}"] for a in AXES}, **{f"i_{a}": [f"i_{a}"] for a in AXES}}
    A, B, C, D = connect(blocks, wiring, [*i_ref, "f_imp_x", "f_imp_y"], outs)
    B, D = B[:, :4], D[:, :4]
    dt = p.controller.dt
    lam, V = np.linalg.eig(A)
    ld = lam * dt
    small = np.abs(ld) < 1e-8
    zoh = np.where(small, dt, np.expm1(ld) / np.where(small, 1.0, lam))  # (e^(lam dt) - 1) / lam
    CV, WB = C @ V, zoh[:, None] * np.linalg.solve(V, B)
    z = np.exp(2j * np.pi * f * dt)
    return np.einsum("om,km,mi->koi", CV, 1.0 / (z[:, None] - np.exp(ld)[None, :]), WB) + D


def closed_loop_frf(p: RigParams, speed_rpm: float, f_hz: np.ndarray,
                    basis_of: RigParams | None = None, flow_m3h: float | None = None,
                    temperature_c: float | None = None) -> np.ndarray:
    """Closed-loop responses ``u_test -> (x_*, i_*)`` at ``f_hz``, shape (K, 8, 4).

    Parameters
    ----------
    p : RigParams
        Parameter set of the loop.
    speed_rpm : float
        Shaft speed [rpm].
    f_hz : ndarray
        Frequencies [Hz] (below Nyquist).
    basis_of : RigParams, optional
        Parameter set whose Ritz basis projects the mechanics (default ``p``'s).
    flow_m3h, temperature_c : float, optional
        Flow [m^3/h] and water temperature [degC] (seal coefficients, added mass); the
        rig's nominal flow and the reference temperature by default.

    Returns
    -------
    ndarray, complex, shape (K, 8, 4)
        Outputs in :data:`amb_env.channels.OUTPUTS` order [m/A, A/A].
    """
    f = np.asarray(f_hz, dtype=float)
    op = (speed_rpm, flow_m3h, temperature_c)
    Pd = _plant_frf(p, op, f, _basis(basis_of if basis_of is not None else p))
    c1, c2, d = _controller_frf(p.controller, tuple(f.tolist()))
    dc = np.zeros((f.size, 4, 4), complex)
    for a, c in enumerate((c1, c1, c2, c2)):
        dc[:, a, a] = d * c
    Ps, Pi = Pd[:, :4], Pd[:, 4:]
    eye = np.eye(4)[None]
    x = np.linalg.solve(eye - Ps @ dc, Ps)
    i = Pi @ (dc @ x + eye)
    return np.concatenate([x, i], axis=1)
