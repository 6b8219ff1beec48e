"""What an environment needs once per configuration: plant parameters and detectors.

Both are cached: the plant variants on disk by :mod:`amb_env.model.build`, the fitted
feature extractor (identified bank, balancing filter, significant frequencies,
classifiers) on disk by :func:`amb_env.envs.extractor.build_default_extractor`, and both in
memory per process, so a vector of environments or a second ``gym.make`` is quick.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from amb_env.envs.config import EnvConfig
from amb_env.model.rigs import RigParams, rig


@dataclass(frozen=True, eq=False)
class Resources:
    params: RigParams
    extractor: object
    test_block: np.ndarray  # (500, 4) [A], one period of the test signal


def _is_unit_file(path: str) -> bool:
    """True for a unit JSON of :meth:`amb_env.model.fleet.Unit.save` (its ``format`` key)."""
    import json

    from amb_env.model.fleet import FORMAT

    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, UnicodeDecodeError, ValueError):
        return False  # load_augmented reports what is wrong with the file
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def plant_params(cfg: EnvConfig) -> RigParams:
    """The rig, the augmented model saved by the discrepancy workflow, or a unit file
    (``model=FILE``: detectors built on that unit, e.g. the transfer benchmark's oracle)."""
    if cfg.model is None:
        return rig(cfg.rig)
    from amb_env.discrepancy import load_augmented
    from amb_env.model.fleet import load_unit

    params = load_unit(cfg.model).params if _is_unit_file(cfg.model) else load_augmented(cfg.model)
    if params.name != cfg.rig:
        raise ValueError(f"model = {cfg.model!r} is a model of rig {params.name!r}, but rig = {cfg.rig!r}; "
                         f"pass rig={params.name!r}")
    return params


#: Peak amplitude per axis of the multisine the default extractor is trained with [A].
TRAINING_AMPLITUDE_A = 0.25


@lru_cache(maxsize=8)
def _extractor(params: RigParams):
    from amb_env.envs.extractor import build_default_extractor

    return build_default_extractor(params)


def load_resources(cfg: EnvConfig) -> Resources:
    """Plant parameters, fitted detectors, and the test signal scaled to ``test_amplitude_a``.

    The bank models are identified from a separate broadband experiment, so they do not
    depend on the monitoring amplitude; the bank's predicted responses are linear in the
    test signal and follow its scaling (``detectors.synchronous``).
    """
    params = plant_params(cfg)
    ex = _extractor(params)
    block = np.array(ex.u_period, dtype=float) * (cfg.test_amplitude_a / TRAINING_AMPLITUDE_A)
    return Resources(params=params, extractor=ex, test_block=block)
