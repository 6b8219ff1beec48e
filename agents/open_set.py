"""Fitting the heads of :mod:`agents.heads` on the baselines, and their metrics.

Which head each baseline gets (on the observation entries it classifies on):

==================  ===========================================  ===========================================
detector            unknown score                                severity
==================  ===========================================  ===========================================
minimum_residual    own: smallest RMS residual over the bank     :class:`BankSeverity` (the paper's way)
nearest_mean        own: distance to the nearest class mean      :class:`BankSeverity`
ci_multi_model      own: ``min_c d_c^2 / threshold_c`` (paper)   :class:`BankSeverity`
ci_transfer_factor  own: as ci_multi_model                       :class:`BankSeverity`
supervised          :class:`UnknownHead` (k nearest neighbours)  :class:`EnsembleSeverity` (supervised way)
always_reference    none                                         none
==================  ===========================================  ===========================================

"own" scores are :class:`~agents.unknown_heads.OwnUnknown` (the detector's ``unknown_distance``).
The leave-one-out of :mod:`agents.unknown_benchmark` refits the detector-independent
:class:`~agents.unknown_heads.UnknownHead` on the same entries (the detector itself is not refitted).

Metric definitions (all on *settled* blocks, :func:`agents.baselines.stationary_mask`: a
fault at full severity at least ``SETTLE_S`` after its onset, and reference blocks):

* ``severity_mae``: mean ``|s_hat - s|`` over settled fault blocks *diagnosed correctly*
  (the estimate is of the diagnosed fault), overall (``all``), for ``s >= 0.3``
  (``s_ge_0.3``) and per fault;
* ``severity_interval_coverage``: fraction of those blocks whose 90 % interval holds ``s``;
* ``unknown_auroc``: area under the ROC of the unknown score, settled known blocks
  (reference and menu faults) against settled blocks of the held-out faults;
* ``unknown_recall_at_2pct``: fraction of those held-out blocks above the score's 98th
  percentile *on the known evaluation blocks* (a 2 % false-unknown rate on them), and
  ``unknown_recall_at_threshold`` / ``false_unknown_rate``: the same at the threshold chosen
  on training data.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from agents.base import Agent
from agents.baselines import stationary_mask
from agents.episodes import obs_of
from agents.heads import BankSeverity, EnsembleSeverity
from agents.supervised import episode_ids
from agents.unknown_heads import OwnUnknown, UnknownHead

FALSE_UNKNOWN_RATE = 0.02
#: Lowest true severity of the ``s_ge_0.3`` MAE (the issue's target range) [-].
MAE_MIN_SEVERITY = 0.3


def _sub(obs: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[mask] for k, v in obs.items()}


def head_keys(agent: Agent) -> tuple[str, ...]:
    """Observation entries the heads of ``agent`` use: the ones it classifies on."""
    keys = getattr(agent, "keys", None) or (getattr(agent, "key", None),)
    if keys == (None,):
        keys = agent.needs
    return tuple(k for k in keys if k)


def fit_heads(agents: dict[str, Agent], obs: dict[str, np.ndarray], truth: dict[str, np.ndarray],
              seed: int = 0, false_unknown_rate: float = FALSE_UNKNOWN_RATE) -> dict[str, Agent]:
    """Give every baseline with features its unknown and severity heads (table above), in place.

    Parameters
    ----------
    agents : dict of str to Agent
    obs, truth : dict of ndarray, each (n, ...)
        Flat training blocks (training seeds, menu faults only), episodes contiguous.
    seed : int
        Seed of the ensemble regressors.
    false_unknown_rate : float
        Stated false-unknown rate of the threshold, on held-out known training blocks.
    """
    if np.any(truth["state"] > 3):
        raise ValueError("fit_heads: the training blocks hold test-only faults (state > 3); they never enter "
                         "training")
    fit, cal = split_blocks(truth)
    if not cal.any() or not fit.any():
        warnings.warn("fit_heads: fewer than 16 training episodes (no held-out quarter of whole episodes to "
                      "calibrate on); the detectors get no unknown or severity heads", stacklevel=2)
        return agents
    st, sev = truth["state"], truth["severity"]
    for name, agent in agents.items():
        keys = head_keys(agent)
        if not keys or name == "always_reference":
            continue
        own = hasattr(agent, "unknown_distance")
        head = (OwnUnknown(agent, keys, false_unknown_rate) if own
                else UnknownHead(keys, false_unknown_rate=false_unknown_rate))
        agent.heads["unknown"] = head.fit(_sub(obs, fit), _sub(obs, cal))
        cls = EnsembleSeverity if name.startswith("supervised") else BankSeverity
        kw: dict[str, Any] = {"seed": seed} if cls is EnsembleSeverity else {}
        try:
            agent.heads["severity"] = cls(keys, **kw).fit(_sub(obs, fit), st[fit], sev[fit],
                                                          _sub(obs, cal), st[cal], sev[cal])
        except ValueError as e:  # a fault without settled blocks in the fit part
            warnings.warn(f"fit_heads: {name}: no severity head ({e})", stacklevel=2)
    return agents


def split_blocks(truth: dict[str, np.ndarray], cycle: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(fit, calibration) masks: settled blocks of three quarters / the held-out quarter of whole episodes.

    ``cycle``: episodes per turn of the forced states (4 for the full menu; 3 when one fault's
    episodes are dropped), so that the held-out groups are balanced over the states
    (:func:`agents.supervised.validation_mask` for ``cycle = 4``).
    """
    stat = stationary_mask(truth)
    held = (episode_ids(truth["time_s"]) // cycle) % 4 == 3
    return stat & ~held, stat & held


def episode_details(agent: Agent, batch: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Diagnoses (E, T) and the heads' outputs (E, T) on stacked episode records, block by block
    (the order and episode starts of :func:`agents.evaluation.predict_episodes`)."""
    obs = obs_of(batch)
    E, T = batch["state"].shape
    pred = np.empty((E, T), np.int64)
    out: dict[str, np.ndarray] = {}
    state = None
    for t in range(T):
        o = {k: v[:, t] for k, v in obs.items()}
        a, state, info = agent.predict(o, state=state, episode_start=np.full(E, t == 0), details=True)
        pred[:, t] = np.asarray(a).reshape(E)
        for k, v in info.items():
            out.setdefault(k, np.empty((E, T), np.asarray(v).dtype))[:, t] = v
    return pred, out


def _flat_truth(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: batch[k].reshape(-1) for k in ("state", "severity", "fault_severity", "time_since_onset_s")}


def severity_metrics(pred: np.ndarray, info: dict[str, np.ndarray], batch: dict[str, np.ndarray],
                     faults: tuple[str, ...]) -> dict[str, Any]:
    """``severity_mae`` and ``severity_interval_coverage`` (module docstring); ``{}`` without a head."""
    if "severity" not in info:
        return {}
    truth = _flat_truth(batch)
    s, p = truth["state"], pred.reshape(-1)
    ok = stationary_mask(truth) & (s >= 1) & (s <= 3) & (p == s)
    est, lo, hi = (info[k].reshape(-1) for k in ("severity", "severity_low", "severity_high"))
    err, cov = np.abs(est - truth["severity"]), (lo <= truth["severity"] + 1e-9) & (truth["severity"] <= hi + 1e-9)

    def group(mask: np.ndarray) -> tuple[float | None, float | None, int]:
        n = int(mask.sum())
        return (float(err[mask].mean()) if n else None, float(cov[mask].mean()) if n else None, n)

    groups = {"all": ok, f"s_ge_{MAE_MIN_SEVERITY:g}": ok & (truth["severity"] >= MAE_MIN_SEVERITY - 1e-9)}
    groups.update({f: ok & (s == k + 1) for k, f in enumerate(faults)})
    res = {g: group(m) for g, m in groups.items()}
    return {"severity_mae": {g: r[0] for g, r in res.items()},
            "severity_interval_coverage": {g: r[1] for g, r in res.items()},
            "severity_blocks": {g: r[2] for g, r in res.items()},
            "_severity_points": {"fault": s[ok], "true": truth["severity"][ok], "estimate": est[ok],
                                 "low": lo[ok], "high": hi[ok]}}


def auroc(neg: np.ndarray, pos: np.ndarray) -> float | None:
    """Area under the ROC curve of scores ``pos`` (positives) against ``neg`` (ties count half)."""
    neg, pos = np.asarray(neg, float), np.asarray(pos, float)
    if not neg.size or not pos.size:
        return None
    from scipy.stats import rankdata

    ranks = rankdata(np.concatenate([neg, pos]))  # mid-ranks of ties (Mann-Whitney U)
    return float((ranks[neg.size:].sum() - pos.size * (pos.size + 1) / 2) / (neg.size * pos.size))


def unknown_metrics(known_scores: np.ndarray, novel_scores: np.ndarray, threshold: float,
                    rate: float = FALSE_UNKNOWN_RATE) -> dict[str, Any]:
    """``unknown_auroc``, ``unknown_recall_at_2pct`` and the figures at the training threshold."""
    cut = float(np.quantile(known_scores, 1 - rate)) if known_scores.size else float("nan")
    return {"unknown_auroc": auroc(known_scores, novel_scores),
            "unknown_recall_at_2pct": float(np.mean(novel_scores > cut)) if novel_scores.size else None,
            "unknown_recall_at_threshold": float(np.mean(novel_scores > threshold)) if novel_scores.size else None,
            "false_unknown_rate": float(np.mean(known_scores > threshold)) if known_scores.size else None,
            "known_blocks": int(known_scores.size), "novel_blocks": int(novel_scores.size)}


def settled_scores(head: UnknownHead, batch: dict[str, np.ndarray], states: tuple[int, ...]) -> np.ndarray:
    """Unknown scores of the settled blocks of ``batch`` (stacked records) whose state is in ``states``
    (the score of a block depends on that block's observation only)."""
    truth = _flat_truth(batch)
    sel = stationary_mask(truth) & np.isin(truth["state"], states)
    if not sel.any():
        return np.zeros(0)
    obs = {k: v.reshape(-1, *v.shape[2:])[sel] for k, v in obs_of(batch).items()}
    return head.score(obs)
