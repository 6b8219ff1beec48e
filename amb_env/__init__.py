"""amb-fault-gym: AMB centrifugal-pump model, fault simulation and Gymnasium environments.

``import amb_env`` registers ``amb_env/AMBPump-v0`` (with a native vector entry point)
and ``amb_env/AMBPumpActive-v0``. Registration is idempotent, so subprocesses that
re-import the package (``SubprocVecEnv``, Dask workers) do not warn or fail.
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


def _register() -> None:
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="amb_env.envs.ambpump:AMBPumpEnv",
                     vector_entry_point="amb_env.envs.entry:make_vector_env", disable_env_checker=False)
    if ACTIVE_ENV_ID not in gym.registry:
        gym.register(id=ACTIVE_ENV_ID, entry_point="amb_env.envs.active:AMBPumpActiveEnv")


_register()
