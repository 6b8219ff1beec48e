"""The loose impeller's 1x force (loose_nut): the impeller shifted on its fit adds an unbalance.

At severity ``s`` the impeller (mass ``m_imp``) sits ``e = s c / 2`` off-centre in its bore
(``c`` the diametral fit clearance, :class:`amb_env.model.joint.HubJointParams`), which
adds a rotating force ``m_imp e Omega^2`` at the impeller, ``x cos, y sin`` like the
residual unbalance of :mod:`amb_env.sim.disturbances`, at a phase of its own drawn from
the run's seed (:func:`loose_fit_phase`). The rig simulator and the environment add it to
the disturbance generator's ``f_imp_x, f_imp_y`` where the truth says ``loose_nut``, so
records and episodes see the same force. It is a function of the absolute sample index
alone (block splits do not change it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from amb_env.channels import FAULT_STATES
from amb_env.model.joint import fit_unbalance_force
from amb_env.model.rigs import RigParams

__all__ = ["add_loose_fit_unbalance", "loose_fit_phase", "loose_fit_unbalance", "loose_nut_severity"]

LOOSE_NUT_INDEX = FAULT_STATES.index("loose_nut")


def loose_fit_unbalance(params: RigParams, speed_rpm: float, severity: float | np.ndarray) -> float | np.ndarray:
    """Amplitude of the added 1x force of an impeller shifted on its fit [N]:
    :func:`amb_env.model.joint.fit_unbalance_force`, ``m_imp (s c / 2) Omega^2``."""
    return fit_unbalance_force(params, speed_rpm, severity)


def loose_fit_phase(seed: int) -> float:
    """Angular position of the impeller's shift on its fit [rad]: uniform, from the run's seed
    alone (its own stream, so the other disturbances of the run are unchanged)."""
    return float(np.random.default_rng([int(seed) % 2**63, 0x1005E]).uniform(0.0, 2 * np.pi))


def add_loose_fit_unbalance(out: np.ndarray, params: RigParams, speed_rpm: float, phase_rad: float,
                            severity: np.ndarray, start_sample: int, fs: float = 1e4) -> None:
    """Add the loose-fit 1x force to ``out[:, 0]`` (``f_imp_x``) and ``out[:, 1]`` (``f_imp_y``), in place.

    Parameters
    ----------
    out : ndarray, shape (n, >= 2)
        Disturbance block [N in the first two columns].
    params : RigParams
        The plant (impeller mass, fit clearance).
    speed_rpm : float
        Shaft speed [rpm].
    phase_rad : float
        Angular position of the shift [rad] (:func:`loose_fit_phase`).
    severity : ndarray, shape (n,)
        loose_nut severity per sample (0 where the nut is tight).
    start_sample : int
        Absolute index of the block's first sample (the force is a function of it alone).
    fs : float
        Sample rate [Hz].
    """
    amp = loose_fit_unbalance(params, speed_rpm, severity)
    arg = 2 * np.pi * speed_rpm / 60.0 * (start_sample + np.arange(len(out))) / fs + phase_rad
    out[:, 0] += amp * np.cos(arg)
    out[:, 1] += amp * np.sin(arg)


def loose_nut_severity(scenario: Any, start_sample: int, n: int, fs: float = 1e4) -> np.ndarray | None:
    """loose_nut severity per sample of a block (0 elsewhere), or ``None`` if the scenario
    (a :class:`~amb_env.sim.scenario.Scenario`) has no loose_nut event."""
    if not any(e.state == "loose_nut" for e in scenario.events):
        return None
    t = (start_sample + np.arange(n)) / fs
    loose = scenario.state_at(t) == LOOSE_NUT_INDEX
    return np.where(loose, scenario.severity_at(t), 0.0)
