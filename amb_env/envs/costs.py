"""Diagnosis cost matrix: the environment's reward is minus an entry of it.

Rows are the true state, columns the diagnosis, both in the order of
:data:`amb_env.channels.FAULT_STATES` (reference, dry_run, wear, loose_nut).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from amb_env.channels import FAULT_STATES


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
    """

    false_alarm: float = 1.0
    missed_fault: float = 1.0
    wrong_class: float = 0.5
    delay_per_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("false_alarm", "missed_fault", "wrong_class", "delay_per_s"):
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
        return ("false_alarm", "missed_fault", "wrong_class", "delay_per_s")

    @cached_property
    def matrix_(self) -> np.ndarray:
        return self.matrix()

    def matrix(self) -> np.ndarray:
        """The 4x4 base cost matrix ``C[true, diagnosis]`` (without the delay term)."""
        n = len(FAULT_STATES)
        C = np.full((n, n), self.wrong_class)
        C[0, :] = self.false_alarm
        C[:, 0] = self.missed_fault
        np.fill_diagonal(C, 0.0)
        return C

    def cost(self, true: np.ndarray, diagnosis: np.ndarray, time_since_onset_s: np.ndarray) -> np.ndarray:
        """Cost per run of one block: matrix entry + delay term for wrong fault blocks."""
        true, diagnosis = np.asarray(true), np.asarray(diagnosis)
        base = self.matrix_[true, diagnosis]
        late = np.where((true != 0) & (diagnosis != true), np.maximum(time_since_onset_s, 0.0), 0.0)
        return base + self.delay_per_s * late
