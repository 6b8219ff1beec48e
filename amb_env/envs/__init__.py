"""The Gymnasium environments: ``amb_env/AMBPump-v0`` and ``amb_env/AMBPumpActive-v0``.

``AMBPumpEnv`` loads on first use (:pep:`562`), so importing a light submodule such as
:mod:`amb_env.envs.config` (a script's argument checks) does not import the simulator.
"""

from __future__ import annotations

from typing import Any


def __getattr__(name: str) -> Any:
    if name == "AMBPumpEnv":
        from amb_env.envs.ambpump import AMBPumpEnv

        return AMBPumpEnv
    raise AttributeError(f"module 'amb_env.envs' has no attribute {name!r}")


__all__ = ["AMBPumpEnv"]
