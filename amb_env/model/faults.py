"""The fault states as multiplicative parameter changes with a severity ``s`` in (0, 1].

=============  =============================================================  ================
The test-only faults of the AMB components (sensor gain drift, amplifier degradation,
coil short) are in :mod:`amb_env.model.component_faults`; :func:`apply_fault` applies them too.
"""

from __future__ import annotations

from dataclasses import replace

from amb_env.channels import ALL_STATES, COMPONENT_FAULTS
from amb_env.model.component_faults import apply_component_fault
from amb_env.model.rigs import RigParams

WEAR_CLEARANCE_GAIN = 1.5
NUT_STIFFNESS_LOSS = 0.6
NUT_DAMPING_GAIN = 4e-5  # [s]


def check_fault(state: str, severity: float) -> None:
    """Raise ``ValueError`` for an unknown state or a severity outside (0, 1] (the test-only
    component faults of :mod:`amb_env.model.component_faults` included)."""
    if state not in ALL_STATES:
        raise ValueError(f"fault state = {state!r}: unknown; allowed values are {ALL_STATES}")
    if state != "reference" and not 0 < severity <= 1:
        raise ValueError(f"severity = {severity!r}: must be in (0, 1] for fault {state!r}")


def apply_fault(params: RigParams, state: str, severity: float = 1.0) -> RigParams:
    """Parameters of ``params`` with fault ``state`` at ``severity`` applied."""
    check_fault(state, severity)
    s = float(severity)
    if state == "reference":
        return params
    if state in COMPONENT_FAULTS:
        return apply_component_fault(params, state, s)
    if state == "dry_run":
        return replace(
            params,
            seal=replace(params.seal, fill=params.seal.fill * (1 - s)),
            fluid_added_mass=params.fluid_added_mass * (1 - s),
        )
    if state == "wear":
        seal = params.seal
        design = seal.clearance if seal.design_clearance is None else seal.design_clearance
        return replace(params, seal=replace(seal, clearance=seal.clearance * (1 + WEAR_CLEARANCE_GAIN * s),
                                            design_clearance=design))
    hub = params.hub_element
    el = params.elements[hub]
    elements = list(params.elements)
    elements[hub] = replace(el, stiffness_factor=el.stiffness_factor * (1 - NUT_STIFFNESS_LOSS * s))
    return replace(params, elements=tuple(elements), joint_damping=params.joint_damping + NUT_DAMPING_GAIN * s)
