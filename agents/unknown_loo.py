"""Leave-one-out over the menu faults for the unknown study's block score (issue 20).

For each menu fault ``f`` (dry_run, wear, loose_nut): the study's ``manifold_blocks`` heads
(:func:`agents.unknown_study.window_scores`: the same features, windows and cross-fitted
threshold) are fitted without the training episodes of ``f``; the held-out "unknown" are the
settled windows of state ``f`` in the known evaluation episodes of ``f``, the known are the
windows of every other known evaluation episode. So ``f`` plays a fault the monitor was never
trained on, with the study's full feature vector (the detectors' own leave-one-out,
:func:`agents.unknown_benchmark.leave_one_out`, refits a kNN head on each detector's features).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from agents.episodes import FAULT_STATES
from agents.open_set import FALSE_UNKNOWN_RATE, unknown_metrics
from agents.unknown_windows import FOLDS, episode_bootstrap, window_ends


def _episodes(b: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    return {key: v[keep] for key, v in b.items()}


def study_leave_one_out(sets: dict[str, tuple[dict, np.ndarray]], centres: dict[int, np.ndarray] | None,
                        k: int, window_scores: Callable[..., tuple[dict, float]], kind: str = "full",
                        rate: float = FALSE_UNKNOWN_RATE) -> dict[str, Any]:
    """``{fault: metrics}`` (:func:`agents.open_set.unknown_metrics`, with the false-unknown rate's
    episode-bootstrap interval) for each menu fault held out (module docstring).

    ``sets``: the study's ``train`` and ``known`` sets (:func:`agents.unknown_study.study_sets`; the
    ``novel`` set is not used); ``centres``, ``k``, ``kind`` as :func:`agents.unknown_study.study_scores`.
    ``window_scores``: the study's scorer, :func:`agents.unknown_study.window_scores` (passed in: the
    study calls this function, so this module does not import the study).
    The training folds stay those of the whole set (whole rounds over the units).
    """
    tr_b, tr_u = sets["train"]
    kn_b, kn_u = sets["known"]
    n_units = len(np.unique(tr_u))
    E = tr_b["state"].shape[0]
    rounds = (np.arange(E) // (len(FAULT_STATES) * n_units)) % FOLDS
    out: dict[str, Any] = {}
    for f in range(1, len(FAULT_STATES)):
        keep = tr_b["episode_fault"][:, 0] != f
        held = kn_b["episode_fault"][:, 0] == f
        if not held.any():
            raise ValueError(f"leave-one-out: the known evaluation set has no episode of {FAULT_STATES[f]}")
        sub = {"train": (_episodes(tr_b, keep), tr_u[keep]), "known": (_episodes(kn_b, ~held), kn_u[~held]),
               "novel": (_episodes(kn_b, held), kn_u[held])}
        win, threshold = window_scores(sub, centres, k, rate, kind, rounds=rounds[keep])
        known, known_ep = win["known"]
        e, t = window_ends(sub["novel"][0], k)
        novel = win["novel"][0][sub["novel"][0]["state"][e, t] == f]  # the fault's own windows
        res = unknown_metrics(known, novel, threshold, rate)
        res["false_unknown_rate_ci90"] = episode_bootstrap(known > threshold, known_ep)
        out[FAULT_STATES[f]] = res
    return out
