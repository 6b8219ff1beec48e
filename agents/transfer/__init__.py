"""Diagnosis that transfers to a pump unit it was not trained on (issue 19).

* :mod:`agents.transfer.worlds`: conditions, operating ranges, seeds, the commissioning
  record, and :class:`~agents.transfer.worlds.TransferContext` (what a strategy may use,
  with an audit of every episode set it received);
* :mod:`agents.transfer.strategies`: the strategy registry (``nominal``,
  ``fleet_randomized``, ``baseline_normalized``, ``calibrated_twin``, ``oracle``), each
  ``commission(unit_env_factory, commissioning_record, ctx) -> DetectorSet``;
* :mod:`agents.transfer.recentre`: features re-centred on a unit's healthy statistics;
* :mod:`agents.transfer.twin`: the calibrated twin of a unit from its identification record;
* :mod:`agents.transfer.run`: the benchmark (every strategy x condition, resumable);
* :mod:`agents.transfer.report`: its JSON, CSV and plots.

``scripts/benchmark_transfer.py`` is the command line.
"""

from agents.transfer.strategies import (
           DEFAULT_STRATEGIES,
           PLANNED,
           STRATEGIES,
           DetectorSet,
           Strategy,
           check_strategies,
           register_strategy,
)
from agents.transfer.worlds import DEFAULT_EFFECTS, Condition, TransferContext, conditions

__all__ = ["DEFAULT_EFFECTS", "DEFAULT_STRATEGIES", "PLANNED", "STRATEGIES", "Condition", "DetectorSet", "Strategy",
           "TransferContext", "check_strategies", "conditions", "register_strategy"]
