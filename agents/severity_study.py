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
                    units: np.ndarray, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """A stacked batch with its ``keys`` entries (default: every key the centres hold) minus each
    episode's unit centre, plus the centre (those keys, concatenated) as ``obs/commissioning``
    (as :func:`agents.transfer.recentre.recentre`, on more keys)."""
    from agents.transfer.recentre import CENTRE_KEY

    keys = _centre_keys(centres) if keys is None else tuple(keys)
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
    from agents.open_set import episode_details, severity_metrics

    train, known = sets["train"], sets["known"]
    base = input_keys(keys, None, space) if keys is not None or centres is None else _centre_keys(centres)
    keys = input_keys(base, centres, space)
    tb, kb = strategy_batch(train, centres, speed, base), strategy_batch(known, centres, speed, base)
    sup = fit_classifier(tb, keys, space, seed)
    skeys = (*keys, SPEED_KEY) if speed else keys
    sup.heads["severity"] = fit_severity_heads(tb, skeys, seed, ("ensemble",))["ensemble"]
    pred, info = episode_details(sup, kb)
    m = severity_metrics(pred, info, kb, FAULT_STATES[1:])  # its "_severity_points": the per-block arrays (plots)
    m["accuracy"] = float(np.mean(pred == kb["state"]))
    return m


def input_keys(keys: tuple[str, ...] | None, centres: dict[int, dict[str, np.ndarray]] | None,
                space: Any) -> tuple[str, ...]:
    """The classifier's and the heads' entries: ``keys`` (default: the centres' keys, else every
    entry of ``space``), plus the centre entry when ``centres`` re-centre them."""
    from agents.transfer.recentre import CENTRE_KEY

    if keys is None:
        keys = _centre_keys(centres) if centres is not None else tuple(space.spaces)
    return (*keys, CENTRE_KEY) if centres is not None else tuple(keys)


def strategy_batch(episodes: tuple[dict, np.ndarray], centres: dict[int, dict[str, np.ndarray]] | None,
                   speed: bool = False, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """One episode set ``(stacked batch, unit per episode)`` as a strategy's detectors see it:
    its ``keys`` (default: the centres') re-centred on each unit with ``centres``, plus the
    measured speed with ``speed``."""
    b = episodes[0] if centres is None else recentred_batch(episodes[0], centres, episodes[1], keys)
    return with_speed(b) if speed else b


def fit_classifier(tb: dict[str, np.ndarray], keys: tuple[str, ...], space: Any, seed: int) -> Any:
    """A :class:`~agents.supervised.SupervisedClassifier` on every block of the training batch ``tb``."""
    from agents.episodes import flat_blocks
    from agents.supervised import SupervisedClassifier, episode_ids

    obs, truth = flat_blocks(tb)
    return SupervisedClassifier("supervised", space, keys=keys, seed=seed).fit(
        {k: obs[k] for k in keys}, truth["state"], groups=episode_ids(truth["time_s"]))


#: Severity heads of :func:`fit_severity_heads`: the ensemble on the severity (``ensemble``) or
#: on its logit (``ensemble_logit``), and the paper's bank interpolation (``bank``).
HEAD_KINDS = ("ensemble", "ensemble_logit", "bank")


def fit_severity_heads(tb: dict[str, np.ndarray], keys: tuple[str, ...], seed: int,
                       kinds: tuple[str, ...] = HEAD_KINDS) -> dict[str, Any]:
    """Severity heads of ``kinds`` (:data:`HEAD_KINDS`) fitted on the settled blocks of three
    quarters of the training episodes of ``tb``, conformal on the held-out quarter
    (:func:`agents.open_set.split_blocks`: whole episodes)."""
    from agents.episodes import flat_blocks
    from agents.heads import BankSeverity, EnsembleSeverity

    obs, truth = flat_blocks(tb)
    fit, cal = split_blocks(truth)
    sub = {k: {key: obs[key][m] for key in keys} for k, m in (("fit", fit), ("cal", cal))}
    args = (sub["fit"], truth["state"][fit], truth["severity"][fit],
            sub["cal"], truth["state"][cal], truth["severity"][cal])
    out: dict[str, Any] = {}
    for kind in kinds:
        if kind == "ensemble":
            out[kind] = EnsembleSeverity(keys, seed=seed).fit(*args)
        elif kind == "ensemble_logit":
            out[kind] = EnsembleSeverity(keys, seed=seed, target="logit").fit(*args)
        elif kind == "bank":
            out[kind] = BankSeverity(keys).fit(*args)
        else:
            raise ValueError(f"severity head {kind!r}: allowed values are {HEAD_KINDS}")
    return out


def running_median(est: np.ndarray, diag: np.ndarray, window: int) -> np.ndarray:
    """Causal episode-level estimate: at block ``t`` the median of ``est`` over the last ``window``
    blocks of the current run of one diagnosis (a run starts where the diagnosis changes).

    Parameters
    ----------
    est : ndarray (E, T)
        Block estimates [-] (NaN where the diagnosis is not a fault).
    diag : ndarray (E, T) of int
        Diagnosis of each block.
    window : int
        Most blocks in the median (1: the block estimate itself).

    Returns
    -------
    ndarray (E, T)
        Uses blocks ``<= t`` only, so a monitor can report it at block ``t``.
    """
    if int(window) < 1:
        raise ValueError(f"running_median: window = {window}; need an integer >= 1")
    est, diag = np.asarray(est, float), np.asarray(diag)
    out = np.full(est.shape, np.nan)
    for e in range(est.shape[0]):
        start = 0
        for t in range(est.shape[1]):
            if t and diag[e, t] != diag[e, t - 1]:
                start = t
            seg = est[e, max(start, t - int(window) + 1):t + 1]
            if np.isfinite(seg).any():
                out[e, t] = np.nanmedian(seg)
    return out


class AggregatedSeverity:
    """A fitted block severity head, its estimate and spread taken through :func:`running_median`.

    The conformal half-widths are recalibrated through the same aggregation on the held-out
    quarter of the training episodes (whole episodes, the head's own calibration set; the
    diagnosis there is the true state, as in :func:`agents.heads._calibrate`), so the 90 %
    intervals hold for the aggregated estimate. ``window = 1`` reproduces the head's intervals.

    Parameters
    ----------
    head : BankSeverity or EnsembleSeverity
    window : int
    coverage : float
    """

    def __init__(self, head: Any, window: int, coverage: float = 0.9) -> None:
        self.head, self.window, self.coverage = head, int(window), float(coverage)
        self.q = np.ones(3)

    def _point(self, batch: dict[str, np.ndarray], diag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from agents.episodes import flat_blocks

        obs, _ = flat_blocks(batch)
        E, T = batch["state"].shape
        ok = (diag >= 1) & (diag <= 3)
        est, scale = self.head.point({k: obs[k] for k in self.head.keys}, np.where(ok, diag, 0).reshape(-1))
        est = np.where(ok, est.reshape(E, T), np.nan)
        return running_median(est, diag, self.window), running_median(np.where(ok, scale.reshape(E, T), np.nan),
                                                                      diag, self.window)

    def calibrate(self, tb: dict[str, np.ndarray]) -> AggregatedSeverity:
        """Half-widths on the held-out training episodes of ``tb`` (:func:`agents.open_set.split_blocks`)."""
        from agents.baselines import stationary_mask
        from agents.heads import conformal_quantile

        E = tb["state"].shape[0]
        held = (np.arange(E) // 4) % 4 == 3  # split_blocks' held-out episodes of a stacked batch
        cal = {k: v[held] for k, v in tb.items()}
        st = cal["state"]
        est, scale = self._point(cal, st)
        settled = stationary_mask({k: cal[k] for k in ("state", "severity", "fault_severity", "time_since_onset_s")})
        for f in (1, 2, 3):
            m = settled & (st == f)
            self.q[f - 1] = conformal_quantile(np.abs(est[m] - cal["severity"][m]) / scale[m], self.coverage)
        return self

    def details(self, batch: dict[str, np.ndarray], diag: np.ndarray) -> dict[str, np.ndarray]:
        """``severity``, ``severity_low``, ``severity_high`` (E, T) of a stacked batch diagnosed ``diag``."""
        est, scale = self._point(batch, diag)
        half = self.q[np.clip(diag - 1, 0, 2)] * scale
        return {"severity": est, "severity_low": np.clip(est - half, 0.0, 1.0),
                "severity_high": np.clip(est + half, 0.0, 1.0)}


def severity_runs(tb: dict[str, np.ndarray], kb: dict[str, np.ndarray], keys: tuple[str, ...], space: Any,
                  seed: int, kinds: tuple[str, ...] = HEAD_KINDS, windows: tuple[int, ...] = (1,)
                  ) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """Fit the classifier and every head on ``tb``; diagnoses (E, T) of ``kb`` and each
    ``"<kind> w=<window>"`` head's outputs on them."""
    from agents.open_set import episode_details

    sup = fit_classifier(tb, keys, space, seed)
    pred, _ = episode_details(sup, kb)
    heads = fit_severity_heads(tb, keys, seed, kinds)
    infos = {f"{kind} w={w}": AggregatedSeverity(h, w).calibrate(tb).details(kb, pred)
             for kind, h in heads.items() for w in windows}
    return pred, infos


def severity_table(pred: np.ndarray, infos: dict[str, dict[str, np.ndarray]], kb: dict[str, np.ndarray]
                   ) -> dict[str, Any]:
    """Per head: :func:`agents.open_set.severity_metrics` plus ``error_severity_corr`` (correlation
    of the error with the true severity: negative is shrinkage towards the middle) and the
    classifier's block ``accuracy``; ``_severity_points`` kept for plots."""
    from agents.open_set import severity_metrics

    out: dict[str, Any] = {"accuracy": float(np.mean(pred == kb["state"]))}
    for name, info in infos.items():
        m = severity_metrics(pred, info, kb, FAULT_STATES[1:])
        p = m["_severity_points"]
        err = p["estimate"] - p["true"]
        m["error_severity_corr"] = float(np.corrcoef(err, p["true"])[0, 1]) if err.size > 2 else None
        out[name] = m
    return out
