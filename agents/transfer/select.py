"""Each strategy's headline detector, chosen before evaluation on training data only.

The rule (:func:`choose`): among the strategy's detectors, the most accurate one on
held-out *training* data whose false-alarm rate there is at most :data:`MAX_FALSE_ALARM`;
if none qualifies, the one with the fewest false alarms. The held-out data never include
an evaluation unit or an evaluation seed:

* strategies trained on one plant (``nominal``, ``oracle``, ``calibrated_twin``): the last
  :data:`HOLDOUT_SHARE` of their training episodes (their own simulated plant, training
  seeds) are held out (:func:`split_episodes`);
* fleet strategies (``fleet_randomized``, ``baseline_normalized``): the training episodes
  of the last :data:`HOLDOUT_SHARE` of the training-split units are held out
  (:func:`split_units`), so the choice is scored on units the detectors did not see.

The detectors are fitted on the rest, scored on the held-out part, and then every
detector is re-fitted on all the training data; the choice stands. The evaluation reports
every detector, and the headline (gap closed, README table) is the chosen one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from agents.evaluation import predict_episodes, summarize

#: Largest held-out false-alarm rate of a headline detector.
MAX_FALSE_ALARM = 0.02
#: Share of the training episodes (or units) held out for the choice.
HOLDOUT_SHARE = 0.25


def take(batch: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
    """The episodes ``rows`` of a stacked batch (E, T, ...)."""
    return {k: v[rows] for k, v in batch.items()}


def split_episodes(batch: dict[str, np.ndarray], share: float = HOLDOUT_SHARE) -> tuple[np.ndarray, np.ndarray]:
    """(fit rows, held-out rows): the last ``share`` of the episodes held out, at least one of each
    kind when the set has more than one episode."""
    E = batch["state"].shape[0]
    n = min(max(int(round(E * share)), 1), E - 1)
    return np.arange(E - n), np.arange(E - n, E)


def split_units(owner: np.ndarray, n_units: int, share: float = HOLDOUT_SHARE) -> tuple[np.ndarray, np.ndarray]:
    """(fit rows, held-out rows) of episodes whose unit index is ``owner`` (E,): the episodes of the
    last ``share`` of the ``n_units`` units held out (at least one unit, at least one left to fit)."""
    if n_units < 2:
        raise ValueError(f"fleet units = {n_units}: the headline choice holds out whole units, so at least 2 "
                         "training-split units are needed (--fleet-units 2 or more)")
    k = min(max(int(round(n_units * share)), 1), n_units - 1)
    held = owner >= n_units - k
    return np.flatnonzero(~held), np.flatnonzero(held)


def score(detectors: dict[str, Any], batch: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Accuracy and false-alarm rate of every detector on a stacked batch."""
    out = {}
    for name, agent in detectors.items():
        m = summarize(predict_episodes(agent, batch), batch)
        out[name] = {"accuracy": float(m["accuracy"]), "false_alarm_rate": float(m["false_alarm_rate"])}
    return out


def choose(scores: dict[str, dict[str, float]], max_false_alarm: float = MAX_FALSE_ALARM) -> str:
    """The headline detector of held-out ``scores`` (module docstring); ties go to the first name."""
    if not scores:
        raise ValueError("no detectors to choose from")
    ok = [n for n, m in scores.items() if m["false_alarm_rate"] <= max_false_alarm]
    if ok:
        return max(ok, key=lambda n: scores[n]["accuracy"])
    return min(scores, key=lambda n: (scores[n]["false_alarm_rate"], -scores[n]["accuracy"]))


def fit_and_choose(fit: Callable[[np.ndarray], dict[str, Any]], validate: Callable[[dict[str, Any]], dict],
                   rows: tuple[np.ndarray, np.ndarray], n_rows: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """Fit on the fit rows, score on the held-out ones, choose, re-fit on all rows.

    Parameters
    ----------
    fit : callable
        ``fit(rows) -> {name: agent}`` on the training episodes ``rows``.
    validate : callable
        ``validate(agents) -> scores`` on the held-out episodes (:func:`score`).
    rows : (ndarray, ndarray)
        Fit and held-out episode rows.
    n_rows : int
        Number of training episodes.

    Returns
    -------
    (dict, dict)
        The detectors fitted on all rows, and ``{"headline", "holdout"}`` (the choice and its
        held-out scores).
    """
    scores = validate(fit(rows[0]))
    return fit(np.arange(n_rows)), {"headline": choose(scores), "holdout": scores}
