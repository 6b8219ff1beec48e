"""Faults of the AMB system's own components: test-only faults outside the detectors' menu.

A classifier trained on the pump's faults (dry run, wear, loose nut) has never seen a
fault of the bearing system itself. These three are simulated for evaluation only
(``unknown_menu`` of the environment): a detector should flag them ``unknown`` rather
than name them one of its menu faults.

=========================  ===================================================  =============================
state                      parameter change at severity ``s`` in (0, 1]         reasoning
=========================  ===================================================  =============================
``sensor_gain_drift``      gain of probe :data:`DRIFT_AXIS` ``x (1 - 0.15 s)``   a drifting eddy-current probe
                                                                                (target material, temperature,
                                                                                cable); the controller sees a
                                                                                smaller displacement on one axis
``amplifier_degradation``  amplifier bandwidth ``x (1 - 0.6 s)`` (40 % at 1)    aged power stage / current loop
                                                                                (all four axes, one drive)
``coil_short``             magnet constant of axis :data:`SHORT_AXIS`           shorted turns ``N -> N'``: the
                           ``x (1 - 0.2 s)``: its ``ki`` and ``ks`` both;        magnet constant ``k ~ N^2`` and
                           that axis's current-loop bandwidth                   with it ``ki = 4 k i0 / g0^2``
                           ``/ (1 - 0.2 s)``                                    and ``ks = 4 k i0^2 / g0^3``
                                                                                (bias and control current flow in
                                                                                the same coil); the coil
                                                                                inductance ``L ~ N^2`` falls by
                                                                                the same factor, so the current
                                                                                loop ``w = Kp / L`` gets faster
=========================  ===================================================  =============================

The shorted coil's current loop. The amplifier of each axis is a proportional current
controller driving the coil ``R, L`` (PWM averaged): ``L di/dt + R i = Kp (i_ref - i)``, so
``i / i_ref = Kp / (Kp + R) / (1 + s L / (Kp + R))``, the first-order block of
:func:`~amb_env.model.plant.amplifier_block` with bandwidth ``w = (Kp + R) / L ~ Kp / L``
(Schweitzer & Maslen, *Magnetic Bearings*, Springer 2009, the chapter on power amplifiers: the
small-signal current bandwidth of a switching amplifier is set by its loop gain over the
coil inductance). For the rigs' coils (``L`` = 17.7 / 20.3 mH, ``R`` = 0.25 Ohm, 1.5 kHz)
``Kp = w L`` = 167 / 191 V/A, so ``R / Kp < 0.2 %`` and the DC gain stays 1. The coil's
inductance is ``L = N^2 Lambda`` (``Lambda`` the permeance of the magnetic circuit, which
shorted turns leave alone) and its magnet constant ``k ~ N^2`` too, so both fall by
``(N' / N)^2 = 1 - 0.2 s``: the shorted axis's bandwidth is ``w' = w / (1 - 0.2 s)``
(``+25 %`` at ``s = 1``), carried per axis as :data:`AMPLIFIER_AXIS_BANDWIDTH`. Its
resistance ``R ~ N`` falls too, which moves the DC gain ``Kp / (Kp + R)`` by under 0.05 %
and is neglected. The amplifier's coil voltage is ``v = Kp (i_ref - i) = L' di/dt + R i``,
so the coil impedance ``v / i = R + s L'`` at the test lines measures ``L'`` directly.

Left out: the shorted turns also form a closed secondary circuit on the same flux. With
``n_s = N - N'`` turns and loop resistance ``R_s`` it carries ``i_2 = -n_s s Phi / R_s``, and
the magnet's flux becomes ``Phi = Lambda N' i / (1 + s tau_s)``, ``tau_s = n_s^2 Lambda / R_s``:
a first-order lag on the force and the coil flux of that axis. ``R_s`` is the resistance of
the fault path (the insulation breakdown's contact), which no data sheet gives. A bolted
short (``R_s`` = the ``n_s`` turns' copper, ``R_s / R = n_s / N``) has
``tau_s = (n_s / N) L / R``: 7.5 ms at ``s = 1`` and 3.6 ms at ``s = 0.5`` on rig A
(``L / R`` = 71 ms), corners of 21 and 44 Hz inside the test band, and such a coil burns out
within minutes. The model is the quasi-static limit
``tau_s -> 0`` (a high-resistance short): it adds no state, so the variant keeps the
reference model's coordinates, and it understates how visible a short is.

Per-axis changes are carried in :attr:`RigParams.extra <amb_env.model.rigs.RigParams>`
as ``(name, (f_x1, f_y1, f_x2, f_y2))`` pairs (:data:`SENSOR_AXIS_GAIN`,
:data:`MAGNET_AXIS_FACTOR`, :data:`AMPLIFIER_AXIS_BANDWIDTH`) and read by the plant
(:func:`axis_factors`), so the nominal parameter sets, their ``repr`` and so their model cache
keys are unchanged.

Stability. A degraded amplifier adds phase lag at the loop's crossover and can make a
unit's loop unstable: a real consequence of the fault (the bearing loses the rotor and the
machine trips), not a modelling error, so the severity scale is left as the issue states it.
Computed with :func:`~amb_env.model.closed_loop.closed_loop_direct` (bisection on ``s``, the
largest ``s`` with every pole inside the unit circle, over 2000/2500/3000 rpm x 0.5/1.3 x
nominal flow x 10/60 degC): rig A's nominal model and training-split units (1-4, 6-9) stay stable up
to ``s = 1`` at these corners; rig B's nominal model and units 2, 3, 4, 6, 8, 9 up to
``s = 1``, unit 1 up to 0.72 and unit 7 up to 0.57. Corners are not the whole box, so the
unknown benchmark also resets each component-fault episode first and lists an unstable one instead of scoring it
(:func:`agents.unknown_benchmark.stable_specs`, test ``tests/test_severity_unknown.py``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from amb_env.channels import AXES, COMPONENT_FAULTS
from amb_env.model.rigs import RigParams

SENSOR_DRIFT = 0.15  # gain loss of the drifting probe at s = 1 [-]
AMPLIFIER_BANDWIDTH_LOSS = 0.6  # bandwidth loss at s = 1 [-] (40 % left)
COIL_SHORT_LOSS = 0.2  # magnet-constant loss of the shorted axis at s = 1 [-]
#: The drifting probe (plane 1 = drive end for rig A, impeller side for rig B).
DRIFT_AXIS = "x1"
#: The axis of the shorted coil (the bearing of plane 2, vertical axis).
SHORT_AXIS = "y2"
#: ``RigParams.extra`` keys of the per-axis factors.
SENSOR_AXIS_GAIN = "sensor_axis_gain"
MAGNET_AXIS_FACTOR = "magnet_axis_factor"
AMPLIFIER_AXIS_BANDWIDTH = "amplifier_axis_bandwidth"


def axis_factors(params: RigParams, key: str) -> np.ndarray:
    """Per-axis factors ``(x1, y1, x2, y2)`` [-] stored under ``key`` in ``params.extra`` (ones if absent)."""
    out = np.ones(len(AXES))
    for name, value in params.extra:
        if name == key:
            out *= np.asarray(value, float)
    return out


def _scale_axis(params: RigParams, key: str, axis: str, factor: float) -> RigParams:
    f = [1.0] * len(AXES)
    f[AXES.index(axis)] = float(factor)
    return replace(params, extra=(*params.extra, (key, tuple(f))))


def apply_component_fault(params: RigParams, state: str, severity: float) -> RigParams:
    """Parameters of ``params`` with component fault ``state`` at ``severity`` in (0, 1] applied.

    Raises
    ------
    ValueError
        ``state`` not one of :data:`~amb_env.channels.COMPONENT_FAULTS`, or an ideal
        amplifier (``bandwidth_hz=None``) for ``amplifier_degradation``.
    """
    s = float(severity)
    if state == "sensor_gain_drift":
        return _scale_axis(params, SENSOR_AXIS_GAIN, DRIFT_AXIS, 1 - SENSOR_DRIFT * s)
    if state == "coil_short":
        turns2 = 1 - COIL_SHORT_LOSS * s  # (N' / N)^2: magnet constant and inductance alike
        return _scale_axis(_scale_axis(params, MAGNET_AXIS_FACTOR, SHORT_AXIS, turns2),
                           AMPLIFIER_AXIS_BANDWIDTH, SHORT_AXIS, 1 / turns2)
    if state == "amplifier_degradation":
        bw = params.amplifier.bandwidth_hz
        if bw is None:
            raise ValueError(f"amplifier.bandwidth_hz = None (ideal amplifier) on rig {params.name}: "
                             "amplifier_degradation lowers a finite bandwidth; set one first")
        amp = replace(params.amplifier, bandwidth_hz=bw * (1 - AMPLIFIER_BANDWIDTH_LOSS * s))
        return replace(params, amplifier=amp)
    raise ValueError(f"component fault = {state!r}: unknown; allowed values are {COMPONENT_FAULTS}")
