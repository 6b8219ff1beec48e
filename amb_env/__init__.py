"""amb-fault-gym: AMB centrifugal-pump model, fault simulation and Gymnasium environments.

``import amb_env`` registers ``amb_env/AMBPump-v0`` and ``amb_env/AMBPump-v1`` (with a
native vector entry point) and ``amb_env/AMBPumpActive-v0`` / ``-v1``: v0 is the ideal
world (the plant is the nominal model), v1 the fleet world (a pump unit per episode,
flow and water temperature drawn; see :class:`amb_env.envs.AMBPumpEnv`). Registration is
idempotent, so subprocesses that re-import the package (``SubprocVecEnv``, Dask workers) do not warn or fail.
"""

from __future__ import annotations

from importlib import metadata as _metadata

DISTRIBUTION = "amb-fault-gym"


def _package_version(distribution: str = DISTRIBUTION) -> str:
    """Version of the installed distribution (``pyproject.toml`` is the one place it is set).

    ``"0+unknown"`` when the distribution is not installed, e.g. a bare checkout on
    ``PYTHONPATH``.
    """
    try:
        return _metadata.version(distribution)
    except _metadata.PackageNotFoundError:
        return "0+unknown"


__version__ = _package_version()

ENV_ID = "amb_env/AMBPump-v0"
ACTIVE_ENV_ID = "amb_env/AMBPumpActive-v0"
FLEET_ENV_ID = "amb_env/AMBPump-v1"
FLEET_ACTIVE_ENV_ID = "amb_env/AMBPumpActive-v1"
#: kwargs of the v1 ids on top of the defaults (the realistic world); the same as
#: :data:`amb_env.envs.config.FLEET_WORLD`, kept literal so importing the package stays light
FLEET_KWARGS = {"unit": "random", "flow_range_rel": (0.5, 1.3), "temperature_range_c": (10.0, 60.0)}


def _register() -> None:
    import gymnasium as gym

    for env_id, kwargs in ((ENV_ID, {}), (FLEET_ENV_ID, FLEET_KWARGS)):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="amb_env.envs.ambpump:AMBPumpEnv", kwargs=dict(kwargs),
                         vector_entry_point="amb_env.envs.entry:make_vector_env", disable_env_checker=False)
    for env_id, kwargs in ((ACTIVE_ENV_ID, {}), (FLEET_ACTIVE_ENV_ID, FLEET_KWARGS)):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="amb_env.envs.active:AMBPumpActiveEnv", kwargs=dict(kwargs))


_register()
