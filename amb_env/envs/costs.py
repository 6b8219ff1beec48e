"""Diagnosis cost matrix: the environment's reward is minus an entry of it.

Rows are the true state in the order of :data:`amb_env.channels.ALL_STATES` (reference,
dry_run, wear, loose_nut, then the test-only component faults), columns the diagnosis:
the four states of :data:`amb_env.channels.FAULT_STATES`, and with ``unknown_action=True``
a fifth, ``unknown`` (:data:`UNKNOWN_ACTION`).

A test-only fault is a fault: diagnosed ``reference`` it costs ``missed_fault``, named one
of the menu faults ``wrong_class``, flagged ``unknown`` nothing. ``unknown`` on a known
state (reference or a menu fault) costs ``unknown``. The default 4-action rows 0-3 are the
matrix of earlier versions.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from amb_env.channels import ALL_STATES, FAULT_STATES

#: Index of the ``unknown`` diagnosis (with ``unknown_action=True``).
UNKNOWN_ACTION = len(FAULT_STATES)
#: Diagnosis names of the 5-action space (``unknown_action=True``).
DIAGNOSES: tuple[str, ...] = (*FAULT_STATES, "unknown")
#: The default novel states: the test-only component faults.
DEFAULT_NOVEL: tuple[int, ...] = tuple(range(len(FAULT_STATES), len(ALL_STATES)))


@dataclass(frozen=True)
class CostConfig:
    """Costs of one block's diagnosis [-].

    Parameters
    ----------
    false_alarm : float
        Reference operation diagnosed as any fault.
    missed_fault : float
        A fault diagnosed as reference.
    wrong_class : float
        A fault diagnosed as another fault.
    delay_per_s : float
        Extra cost of a missed or wrong diagnosis per second since the fault's onset, so
        that late detection costs more than early detection.
    unknown : float
        The ``unknown`` diagnosis (``unknown_action=True``) of a known state, reference or
        a menu fault: cheaper than a wrong name by default (a technician looks, nothing is
        repaired wrongly), dearer than nothing.
    """

    false_alarm: float = 1.0
    missed_fault: float = 1.0
    wrong_class: float = 0.5
    delay_per_s: float = 0.5
    unknown: float = 0.3

    def __post_init__(self) -> None:
        for name in self.keys():
            value = getattr(self, name)
            number = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
            if not (number and np.isfinite(value) and value >= 0):
                raise ValueError(f"costs[{name!r}] = {value!r}: must be a finite number >= 0")
            object.__setattr__(self, name, float(value))

    @classmethod
    def from_kwarg(cls, costs: CostConfig | dict | None) -> CostConfig:
        if costs is None:
            return cls()
        if isinstance(costs, CostConfig):
            return costs
        if not isinstance(costs, dict):
            raise ValueError(f"costs = {costs!r}: must be a dict with keys {cls.keys()} or a CostConfig")
        unknown = set(costs) - set(cls.keys())
        if unknown:
            raise ValueError(f"costs: unknown keys {sorted(unknown)}; allowed keys are {cls.keys()}")
        return cls(**costs)

    @staticmethod
    def keys() -> tuple[str, ...]:
        return ("false_alarm", "missed_fault", "wrong_class", "delay_per_s", "unknown")

    @cached_property
    def matrix_(self) -> np.ndarray:
        return self.matrix(unknown_action=True)

    @cached_property
    def _novel_matrices(self) -> dict[tuple[int, ...], np.ndarray]:
        return {}

    def matrix(self, unknown_action: bool = False, novel: tuple[int, ...] | None = None) -> np.ndarray:
        """Base cost matrix ``C[true, diagnosis]`` (without the delay term).

        Parameters
        ----------
        unknown_action : bool
            Add the ``unknown`` column: shape ``(len(ALL_STATES), 5)``, else ``(.., 4)``.
        novel : tuple of int, optional
            States (indices into ``ALL_STATES``) outside the detector's menu; default the
            component faults. A menu fault held out of training (leave-one-out) is novel
            too: its row is then that of a test-only fault.
        """
        n, k = len(FAULT_STATES), len(FAULT_STATES) + int(unknown_action)
        novel = DEFAULT_NOVEL if novel is None else novel
        C = np.full((len(ALL_STATES), k), self.wrong_class)
        C[0, :] = self.false_alarm
        C[:, 0] = self.missed_fault
        np.fill_diagonal(C[:n, :n], 0.0)
        C[list(novel), 1:n] = self.wrong_class
        if unknown_action:
            C[:, UNKNOWN_ACTION] = self.unknown
            C[list(novel), UNKNOWN_ACTION] = 0.0
        return C

    def cost(self, true: np.ndarray, diagnosis: np.ndarray, time_since_onset_s: np.ndarray,
             novel: tuple[int, ...] | None = None) -> np.ndarray:
        """Cost per run of one block: matrix entry + delay term for wrong fault blocks
        (a novel state, default a test-only fault, is diagnosed right only as ``unknown``)."""
        true, diagnosis = np.asarray(true), np.asarray(diagnosis)
        if novel is None or novel == DEFAULT_NOVEL:
            base = self.matrix_[true, diagnosis]
            is_novel = true >= len(FAULT_STATES)
        else:
            if novel not in self._novel_matrices:
                self._novel_matrices[novel] = self.matrix(True, novel)
            base = self._novel_matrices[novel][true, diagnosis]
            is_novel = np.isin(true, novel)
        right = np.where(is_novel, diagnosis == UNKNOWN_ACTION, diagnosis == true)
        late = np.where((true != 0) & ~right, np.maximum(time_since_onset_s, 0.0), 0.0)
        return base + self.delay_per_s * late
