"""The fault states as multiplicative parameter changes with a severity ``s`` in (0, 1].

==============  ==============================================================  =======================
state           parameter change at severity ``s``                              reasoning
==============  ==============================================================  =======================
``reference``   none                                                            healthy pump
``dry_run``     seal fill ``1 - s``; impeller fluid added mass ``x (1 - s)``;   no liquid in the gap: no
                developed head, broadband and blade-pass force ``x (1 - s)``    Lomakin forces, no
                (:mod:`amb_env.model.hydraulics`)                               entrained fluid, no
                                                                                liquid-borne forcing
``wear``        seal clearance ``x (1 + 1.5 s)`` (2.5x at ``s = 1``); the       worn wear ring; Lomakin
                impeller delivers flow + leakage: head, seal ``dP`` and the     stiffness and damping
                hydraulic excitation follow the pump curve                      fall, leakage rises
                (:mod:`amb_env.model.hydraulics`)
``loose_nut``   hub joint looseness ``s``: stiffness ``k_clamped^(1-s)          the nut backs off: the
                k_loose^s``, loss factor ``eta_loose s``                        hub face loses contact
                (:mod:`amb_env.model.joint`); the impeller shifts on its fit    stiffness and slips
                by ``s c / 2`` (:func:`~amb_env.sim.fit_shift.                  (friction damping)
                loose_fit_unbalance`)
==============  ==============================================================  =======================

The test-only faults of the AMB components (sensor gain drift, amplifier degradation,
coil short) are in :mod:`amb_env.model.component_faults`; :func:`apply_fault` applies them too.
"""

from __future__ import annotations

from dataclasses import replace

from amb_env.channels import ALL_STATES, COMPONENT_FAULTS
from amb_env.model.component_faults import apply_component_fault
from amb_env.model.rigs import RigParams

WEAR_CLEARANCE_GAIN = 1.5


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
    return replace(params, joint=replace(params.joint, looseness=s))
