"""Decentralised digital position controller (eq. 6) and the computation delay.

One PID with derivative filter and 2nd-order low-pass per axis, parameters equal within
a bearing plane and slightly different between the planes, discretised with Tustin at
``fs``. Its output is delayed by ``delay_samples`` whole samples (the computation
delay) plus ``extra_delay_s`` more, realised as further whole samples and a first-order
Thiran all-pass for the fractional part.
"""

from __future__ import annotations

import math
from functools import lru_cache

import control as ct
import numpy as np

from amb_env.channels import AXES
from amb_env.model.components import ControllerParams, PIDParams


def pid_tf(c: PIDParams) -> ct.TransferFunction:
    """Continuous ``C(s)`` of one axis [A/m]."""
    s = ct.tf("s")
    wlp = 2 * math.pi * c.f_lp_hz
    pid = c.kp * (1 + 1 / (c.Ti * s) + c.Td * s / (1 + c.Td * s / c.N))
    return pid / (1 + s / wlp) ** 2


def pid_discrete(c: PIDParams, dt: float) -> ct.TransferFunction:
    """Tustin discretisation of :func:`pid_tf`, factor by factor (well conditioned)."""
    s = ct.tf("s")
    wlp = 2 * math.pi * c.f_lp_hz
    tust = lambda g: ct.sample_system(g, dt, method="tustin")  # noqa: E731
    pid = c.kp * (1 + tust(1 / (c.Ti * s)) + tust(c.Td * s / (1 + c.Td * s / c.N)))
    return pid * tust(1 / (1 + s / wlp)) ** 2


@lru_cache(maxsize=32)
def controller_block(c: ControllerParams) -> ct.StateSpace:
    """Discrete controller, inputs ``x_*`` (measured) -> outputs ``u_c_*`` (negative feedback).

    Cached per parameter set (a pure function of ``c``): the units of a fleet share one
    controller, which is discretised once. Do not modify the returned system.
    """
    axes = []
    for axis in AXES:
        pid = c.plane1 if axis.endswith("1") else c.plane2
        axes.append(ct.ss(-pid_discrete(pid, c.dt)))
    sys = ct.append(*axes)
    return ct.ss(sys, inputs=[f"x_{a}" for a in AXES], outputs=[f"u_c_{a}" for a in AXES], name="controller")


def delay_tf(c: ControllerParams) -> ct.TransferFunction:
    """Total controller output delay as a discrete transfer function."""
    total = c.delay_samples + c.extra_delay_s * c.fs
    whole = int(math.floor(total + 1e-9))
    frac = total - whole
    num, den = np.array([1.0]), np.array([1.0])
    if frac > 1e-6:
        # first-order Thiran all-pass with low-frequency group delay d; it absorbs one
        # whole sample when there is one (d in [1, 2) is its best-behaved range)
        d = frac + 1.0 if whole >= 1 else frac
        whole -= 1 if whole >= 1 else 0
        a = (1 - d) / (1 + d)
        num, den = np.array([a, 1.0]), np.array([1.0, a])
    den = np.concatenate([den, np.zeros(max(whole, 0))])
    return ct.tf(num, den, c.dt)


@lru_cache(maxsize=32)
def delay_block(c: ControllerParams) -> ct.StateSpace:
    """Delay of the controller output, ``u_c_* -> u_d_*`` (cached like :func:`controller_block`)."""
    one = ct.ss(delay_tf(c))
    sys = ct.append(*([one] * 4)) if one.nstates else ct.ss([], [], [], np.eye(4), dt=c.dt)
    return ct.ss(sys, inputs=[f"u_c_{a}" for a in AXES], outputs=[f"u_d_{a}" for a in AXES], name="delay")
