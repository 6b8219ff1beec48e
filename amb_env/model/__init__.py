"""The plant model: rig parameters → rotor FE, bearings, seal, controller → reduced closed loop.

Data flow inside this package:

* :mod:`~amb_env.model.components`, :mod:`~amb_env.model.seal`, :mod:`~amb_env.model.rotor`
  and :mod:`~amb_env.model.calibration`: the physical parts and the calibrated geometry;
* :mod:`~amb_env.model.rigs`: the two test rigs as frozen parameter sets;
* :mod:`~amb_env.model.faults` and :mod:`~amb_env.model.effects`: fault states and the
  catalog of physical effects, both as changes of the parameters;
* :mod:`~amb_env.model.plant`, :mod:`~amb_env.model.controller`,
  :mod:`~amb_env.model.closed_loop`: the continuous plant, the discrete controller and
  their interconnection;
* :mod:`~amb_env.model.modal`, :mod:`~amb_env.model.reduction`, :mod:`~amb_env.model.build`:
  modal truncation and the cached builder;
* :mod:`~amb_env.model.variants` (the environment's grid of variants) and
  :mod:`~amb_env.model.analysis` (modes, sensitivity, stability).

The public entry points are re-exported here: ``from amb_env.model import build_model``.
The re-exports load on first use (:pep:`562`), so importing one light submodule (e.g.
:mod:`~amb_env.model.effects` for a script's argument checks) does not import the
builder and its control-systems dependencies.
"""

from __future__ import annotations

from typing import Any

_BUILD = ("N_STATES", "build_model", "full_loop", "operating_point", "resolve")
_RIGS = ("RIGS", "OperatingPoint", "RigParams", "rig")


def __getattr__(name: str) -> Any:
    if name in _BUILD:
        from amb_env.model import build

        return getattr(build, name)
    if name in _RIGS:
        from amb_env.model import rigs

        return getattr(rigs, name)
    raise AttributeError(f"module 'amb_env.model' has no attribute {name!r}")


__all__ = ["N_STATES", "RIGS", "OperatingPoint", "RigParams", "build_model", "full_loop",
           "operating_point", "resolve", "rig"]
