"""Signal names shared by the model, the simulator, the records and the detectors.

The four bearing axes are ordered ``x1, y1, x2, y2``: bearing plane 1 (drive end for
rig A, the bearing nearest the impeller for rig B) first, then plane 2.
"""

from __future__ import annotations

AXES: tuple[str, ...] = ("x1", "y1", "x2", "y2")

#: Closed-loop inputs, in order. ``u_test*`` [A] is added to each axis's current
#: reference, ``f_imp_*`` [N] is a force at the impeller (unbalance + hydraulic), and
#: ``n_sens*`` [m] is additive sensor noise / runout at each displacement sensor.
INPUTS: tuple[str, ...] = (
    *(f"u_test_{a}" for a in AXES),
    "f_imp_x",
    "f_imp_y",
    *(f"n_sens_{a}" for a in AXES),
)

#: Closed-loop outputs, in order: measured displacements [m] and coil currents [A]
#: (control current, i.e. the deviation from bias, as the amplifier delivers it).
OUTPUTS: tuple[str, ...] = (
    *(f"x_{a}" for a in AXES),
    *(f"i_{a}" for a in AXES),
)

N_AXES = len(AXES)
IDX_TEST = slice(0, 4)
IDX_FORCE = slice(4, 6)
IDX_NOISE = slice(6, 10)
IDX_DISP = slice(0, 4)
IDX_CURR = slice(4, 8)

FAULT_STATES: tuple[str, ...] = ("reference", "dry_run", "wear", "loose_nut")
#: Faults of the AMB system's own components, outside every detector's menu (test-only:
#: episodes with them never enter training; :mod:`amb_env.model.component_faults`).
COMPONENT_FAULTS: tuple[str, ...] = ("sensor_gain_drift", "amplifier_degradation", "coil_short")
#: Every simulated state: the menu states (indices 0-3, the diagnoses) then the test-only faults.
ALL_STATES: tuple[str, ...] = (*FAULT_STATES, *COMPONENT_FAULTS)
