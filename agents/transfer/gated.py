"""A detector that alarms like one detector and names the fault like another.

On a unit the classifiers were not trained on, the paper's confidence regions on the
transfer factors (``ci_transfer_factor``) keep their false-alarm rate low (a block is a
fault only when it leaves the reference region), but they confuse the faults with each
other; the learned ``supervised`` classifier names the faults better but alarms more often.
:class:`Gated` takes the alarm from the *gate* and the fault's name from the *namer*:

* gate says reference -> reference (so the false alarms are at most the gate's);
* gate says fault, namer says a fault -> the namer's fault;
* gate says fault, namer says reference -> the gate's fault.

It needs no training of its own: :func:`gated` combines two fitted detectors.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import Agent

#: Name of the gated detector every strategy adds (gate ``ci_transfer_factor``, namer ``supervised``).
GATED = "ci_gated_supervised"


class Gated(Agent):
    """Alarm of ``gate``, fault name of ``namer`` (module docstring).

    Parameters
    ----------
    name : str
    gate, namer : Agent
        Fitted detectors on the same observations.
    """

    kind = "gated"

    def __init__(self, name: str, gate: Agent, namer: Agent) -> None:
        super().__init__(name, gate.signature)
        self.gate, self.namer = gate, namer
        self.needs = tuple(dict.fromkeys((*gate.needs, *namer.needs)))

    def _act(self, obs: Any, state: Any) -> tuple[np.ndarray, Any]:
        gs, ns = (None, None) if state is None else state
        g, gs = self.gate._act(obs, gs)
        n, ns = self.namer._act(obs, ns)
        g, n = np.asarray(g, np.int64), np.asarray(n, np.int64)
        return np.where(g == 0, 0, np.where(n != 0, n, g)), (gs, ns)

    def _clear_state(self, state: Any, starts: np.ndarray) -> Any:
        if state is None:
            return None
        gs, ns = state
        return (None if gs is None else self.gate._clear_state(gs, starts),
                None if ns is None else self.namer._clear_state(ns, starts))


def gated(detectors: dict[str, Agent], gate: str = "ci_transfer_factor", namer: str = "supervised") -> dict[str, Agent]:
    """``detectors`` plus :data:`GATED` built from two of them (unchanged if either is missing)."""
    if gate in detectors and namer in detectors:
        return {**detectors, GATED: Gated(GATED, detectors[gate], detectors[namer])}
    return detectors
