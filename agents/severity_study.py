"""Severity of the supervised way in the fleet world, per strategy (issue 20).

Moved out of :mod:`agents.unknown_study` (which calls :func:`study_severity` for its
``severity`` key): the study's episode sets ``{"train" | "known": (stacked batch, unit per
episode)}`` in, :func:`agents.open_set.severity_metrics` out. This module imports nothing of
the unknown study, so the unknown study can import it.

``centres``: each unit's healthy commissioning centre per feature key
(:func:`agents.unknown_study.commissioning_centres`), the ``baseline_normalized`` strategy;
``None``: the features as observed (``nominal``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.episodes import FAULT_STATES, obs_of
from agents.open_set import split_blocks


def _centre_keys(centres: dict[int, dict[str, np.ndarray]]) -> tuple[str, ...]:
    return tuple(next(iter(centres.values())))


def recentred_batch(batch: dict[str, np.ndarray], centres: dict[int, dict[str, np.ndarray]],
                    units: np.ndarray) -> dict[str, np.ndarray]:
    """A stacked batch with the centres' keys minus each episode's unit centre, plus the centre
    (every key, concatenated) as ``obs/commissioning`` (as :func:`agents.transfer.recentre.recentre`,
    on every key the centres hold)."""
    from agents.transfer.recentre import CENTRE_KEY

    keys = _centre_keys(centres)
    obs = obs_of(batch)
    E, T = batch["state"].shape
    out = {k: v for k, v in batch.items() if not k.startswith("obs/")}
    for k in keys:
        out[f"obs/{k}"] = np.asarray(obs[k], float) - np.stack([centres[int(u)][k] for u in units])[:, None]
    flat = {u: np.concatenate([np.ravel(c[k]) for k in keys]) for u, c in centres.items()}
    out[f"obs/{CENTRE_KEY}"] = np.broadcast_to(np.stack([flat[int(u)] for u in units])[:, None],
                                               (E, T, flat[int(units[0])].size)).copy()
    return out


#: Observation entry of the measured shaft speed, ``(n - 2500 rpm) / 500 rpm`` [-] (severity inputs).
SPEED_KEY = "speed"


def with_speed(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``batch`` plus ``obs/speed``: each block's measured shaft speed, scaled (:data:`SPEED_KEY`)."""
    return {**batch, f"obs/{SPEED_KEY}": ((np.asarray(batch["speed_rpm"], float) - 2500.0) / 500.0)[..., None]}


def study_severity(sets: dict[str, tuple[dict, np.ndarray]], centres: dict[int, dict[str, np.ndarray]] | None,
                   space: Any, seed: int, speed: bool = False, keys: tuple[str, ...] | None = None
                   ) -> dict[str, Any]:
    """Severity of the supervised way on one strategy's inputs, scored as the detector benchmark does.

    A :class:`~agents.supervised.SupervisedClassifier` and its
    :class:`~agents.heads.EnsembleSeverity` head (fit on three quarters of the training
    episodes, conformal on the held-out quarter) on the study's training set;
    :func:`agents.open_set.severity_metrics` on the known evaluation set (settled, correctly
    diagnosed fault blocks). ``centres``: ``baseline_normalized`` (re-centred inputs and the
    centre, as the transfer issue's supervised detector), ``None``: ``nominal``. ``speed``: the
    severity regressors also read the measured shaft speed (:func:`with_speed`). Off by default:
    measured on rig A (training seeds of set 0, known evaluation set 0), it made the MAE at
    ``s >= 0.3`` worse, 0.108 against 0.099, and the coverage 0.75 against 0.94 (the regressors
    fit the speed of the few training episodes per fault and severity). ``keys``: the feature
    entries, in this order (default: the centres' keys, else every entry of ``space``).
    """
    from agents.episodes import flat_blocks
    from agents.heads import EnsembleSeverity
    from agents.open_set import episode_details, severity_metrics
    from agents.supervised import SupervisedClassifier, episode_ids
    from agents.transfer.recentre import CENTRE_KEY

    train, known = sets["train"], sets["known"]
    if keys is None:
        keys = _centre_keys(centres) if centres is not None else tuple(space.spaces)
    tb, kb = train[0], known[0]
    if centres is not None:
        keys = (*keys, CENTRE_KEY)
        tb, kb = recentred_batch(tb, centres, train[1]), recentred_batch(kb, centres, known[1])
    if speed:
        tb, kb = with_speed(tb), with_speed(kb)
    obs, truth = flat_blocks(tb)
    sup = SupervisedClassifier("supervised", space, keys=keys, seed=seed).fit(
        {k: obs[k] for k in keys}, truth["state"], groups=episode_ids(truth["time_s"]))
    fit, cal = split_blocks(truth)
    skeys = (*keys, SPEED_KEY) if speed else keys
    sub = {k: {key: obs[key][m] for key in skeys} for k, m in (("fit", fit), ("cal", cal))}
    sup.heads["severity"] = EnsembleSeverity(skeys, seed=seed).fit(
        sub["fit"], truth["state"][fit], truth["severity"][fit],
        sub["cal"], truth["state"][cal], truth["severity"][cal])
    pred, info = episode_details(sup, kb)
    m = severity_metrics(pred, info, kb, FAULT_STATES[1:])  # its "_severity_points": the per-block arrays (plots)
    m["accuracy"] = float(np.mean(pred == kb["state"]))
    return m
