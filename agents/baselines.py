"""Baseline detectors acting on the environment's Dict observations.

* :class:`AlwaysReference`: the floor, always diagnoses ``reference``.
* :class:`MinimumResidual`: the bank model with the smallest balanced residual. The
  ``multi_model`` entry is ``log(sigma[m, a] / sigma_ref[a])`` in model-major order
  (model ``m`` of reference, dry_run, wear, loose_nut; axis ``a`` of x1, y1, x2, y2); the
  rule takes ``argmin_m sqrt(mean_a exp(2 * entry[m, a]))`` (RMS over axes of the
  normalised residual std).
* :class:`NearestMean`: nearest class mean of the standardised features.
* :class:`ConfidenceInterval`: the paper's confidence-region classifier
  (:func:`detectors.classify.fit_classifier`) on one feature entry (multi-model: the
  balanced residual power per model). A block inside no
  region (``unknown``) keeps the previous diagnosis of the episode (``reference`` at the
  episode start); overlaps are resolved by the smallest Mahalanobis distance
  (``resolve_ambiguous=True``), or kept like unknown when disabled. Counts of unknown and
  ambiguous blocks are in :attr:`ConfidenceInterval.stats`.

Fitting uses *stationary* blocks only (:func:`stationary_mask`): reference blocks, and
fault blocks at full severity at least ``settle_s`` after onset (the multi-model feature
averages over 12 blocks, so earlier blocks mix the two states).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.base import Agent
from detectors.classify import AMBIGUOUS, UNKNOWN, ClassifierConfig, ConfidenceClassifier, fit_classifier
from detectors.multimodel import residual_power

N_MODELS = 4
N_AXES = 4
SETTLE_S = 0.6


def stationary_mask(truth: dict[str, np.ndarray], settle_s: float = SETTLE_S) -> np.ndarray:
    """Blocks whose state has been steady for the feature window (see module docstring)."""
    state = truth["state"]
    tso = np.nan_to_num(truth["time_since_onset_s"], nan=-1.0)
    full = truth["severity"] >= truth["fault_severity"] - 1e-9
    return (state == 0) | ((tso >= settle_s) & full)


def _features(obs: dict[str, np.ndarray], keys: tuple[str, ...]) -> np.ndarray:
    return np.concatenate([np.asarray(obs[k], float).reshape(len(obs[k]), -1) for k in keys], axis=1)


class AlwaysReference(Agent):
    """Always diagnoses ``reference`` (0): the floor every detector must beat."""

    kind = "always_reference"
    needs = ()

    def check_space(self, observation_space) -> None:  # acts on anything
        return None

    def _act(self, obs, state):
        n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
        return np.zeros(n, np.int64), state


class MinimumResidual(Agent):
    """Smallest RMS-over-axes balanced residual of the model bank (no fitting)."""

    kind = "minimum_residual"
    needs = ("multi_model",)

    def _act(self, obs, state):
        mm = np.asarray(obs["multi_model"], float)
        r = mm.reshape(len(mm), N_MODELS, -1)
        rms = np.sqrt(np.mean(np.exp(2 * r), axis=-1))
        return np.argmin(rms, axis=1), state

    def unknown_distance(self, obs) -> np.ndarray:
        """The bank's own unknown score: the smallest RMS residual over the models (no model fits)."""
        r = np.asarray(obs["multi_model"], float).reshape(len(obs["multi_model"]), N_MODELS, -1)
        return np.sqrt(np.mean(np.exp(2 * r), axis=-1)).min(axis=1)


class NearestMean(Agent):
    """Nearest class mean in features standardised by the pooled within-class std.

    Parameters
    ----------
    name, observation_space : see :class:`~agents.base.Agent`
    keys : tuple of str
        Observation entries used (concatenated).
    """

    kind = "nearest_mean"

    def __init__(self, name: str, observation_space: spaces.Space | dict,
                 keys: tuple[str, ...] = ("multi_model", "transfer_factor")) -> None:
        super().__init__(name, observation_space)
        self.keys = tuple(keys)
        self.needs = self.keys
        self.means: np.ndarray | None = None
        self.scale: np.ndarray | None = None

    def fit(self, obs: dict[str, np.ndarray], labels: np.ndarray) -> NearestMean:
        """Class means and pooled std from labelled blocks (every class must occur)."""
        X = _features(obs, self.keys)
        self.means = np.stack([X[labels == c].mean(axis=0) for c in range(N_MODELS)])
        resid = X - self.means[labels]
        self.scale = np.maximum(resid.std(axis=0), 1e-9)
        return self

    def _act(self, obs, state):
        return np.argmin(self._d2(obs), axis=1), state

    def _d2(self, obs) -> np.ndarray:
        if self.means is None or self.scale is None:
            raise RuntimeError(f"{self.name}: not fitted; call fit() or load a saved agent first")
        X = _features(obs, self.keys) / self.scale
        return ((X[:, None, :] - (self.means / self.scale)[None]) ** 2).sum(-1)

    def unknown_distance(self, obs) -> np.ndarray:
        """Its own unknown score: the standardised distance to the nearest class mean."""
        return np.sqrt(self._d2(obs).min(axis=1))

    def _state_dict(self):
        return {"keys": self.keys, "means": self.means, "scale": self.scale}

    def _load_state(self, s):
        self.keys = tuple(str(k) for k in s["keys"])
        self.means, self.scale = (None if s[k] is None else np.asarray(s[k], float) for k in ("means", "scale"))
        self.needs = self.keys


class ConfidenceInterval(Agent):
    """The paper's confidence-region classifier on one observation entry.

    Parameters
    ----------
    name, observation_space : see :class:`~agents.base.Agent`
    key : str
        ``"multi_model"`` or ``"transfer_factor"``.
    config : ClassifierConfig, optional
        Defaults to ``level=0.99, resolve_ambiguous=True``.
    mm_features : {"power", "log"}
        For ``key="multi_model"``: classify on the balanced residual power per model,
        summed over the axes (4 features, :func:`detectors.multimodel.residual_power`;
        the common noise term cancels in the ellipsoids, as in
        ``scripts/reproduce_paper.py``), or on the 16 ``log`` std entries as observed.
    """

    kind = "confidence_interval"

    def __init__(self, name: str, observation_space: spaces.Space | dict, key: str = "multi_model",
                 config: ClassifierConfig | None = None, mm_features: str = "power") -> None:
        super().__init__(name, observation_space)
        if mm_features not in ("power", "log"):
            raise ValueError(f"mm_features = {mm_features!r}: allowed values are ('power', 'log')")
        self.key = key
        self.needs = (key,)
        self.config = config or ClassifierConfig(level=0.99, resolve_ambiguous=True)
        self.mm_features = mm_features
        self.clf: ConfidenceClassifier | None = None
        self._init_defaults()

    def _inputs(self, obs) -> np.ndarray:
        """Classifier input of a batch of observations."""
        X = _features(obs, (self.key,))
        if self.key == "multi_model" and self.mm_features == "power":
            # entries are log(std / 0.3 um): power in (0.3 um)^2, one feature per model
            return residual_power(X, X.shape[1] // N_AXES, scale_m=1.0)
        return X

    def _init_defaults(self) -> None:
        self.stats = {"blocks": 0, "unknown": 0, "ambiguous": 0}

    def fit(self, obs: dict[str, np.ndarray], labels: np.ndarray) -> ConfidenceInterval:
        """Fit one confidence region per state from labelled stationary blocks."""
        X = self._inputs(obs)
        from amb_env.channels import FAULT_STATES

        self.clf = fit_classifier({FAULT_STATES[c]: X[labels == c] for c in range(N_MODELS)}, self.config)
        return self

    def _act(self, obs, state):
        if self.clf is None:
            raise RuntimeError(f"{self.name}: not fitted; call fit() or load a saved agent first")
        X = self._inputs(obs)
        raw = self.clf.predict_index(X)
        ins = self.clf.inside(X).sum(axis=1)
        self.stats["blocks"] += len(raw)
        self.stats["unknown"] += int(np.sum(ins == 0))
        self.stats["ambiguous"] += int(np.sum(ins > 1))
        last = np.zeros(len(raw), np.int64) if state is None else np.asarray(state, np.int64)
        act = np.where((raw == UNKNOWN) | (raw == AMBIGUOUS), last, raw)
        return act, act.copy()

    def _clear_state(self, state, starts):
        state = np.asarray(state, np.int64).copy()
        state[starts] = 0
        return state

    def unknown_distance(self, obs) -> np.ndarray:
        """The paper's unknown, graded: ``min_c d_c^2 / threshold_c`` over the confidence regions
        (> 1: inside no region, the classifier's ``unknown``)."""
        if self.clf is None:
            raise RuntimeError(f"{self.name}: not fitted; call fit() or load a saved agent first")
        return (self.clf.mahalanobis2(self._inputs(obs)) / self.clf.threshold[None, :]).min(axis=1)

    def fallback_rates(self) -> dict[str, float]:
        """Fractions of predicted blocks inside no region / several regions."""
        n = max(self.stats["blocks"], 1)
        return {"unknown_rate": self.stats["unknown"] / n, "ambiguous_rate": self.stats["ambiguous"] / n}

    def _state_dict(self) -> dict[str, Any]:
        clf = None if self.clf is None else {
            "classes": list(self.clf.classes), "means": self.clf.means, "inv_covs": self.clf.inv_covs,
            "stds": self.clf.stds, "threshold": self.clf.threshold, "cfg": asdict(self.clf.cfg)}
        return {"key": self.key, "config": asdict(self.config), "clf": clf, "mm_features": self.mm_features}

    def _load_state(self, s):
        c = s["clf"]
        clf = None if c is None else ConfidenceClassifier(
            tuple(str(k) for k in c["classes"]), np.asarray(c["means"], float), np.asarray(c["inv_covs"], float),
            np.asarray(c["stds"], float), np.asarray(c["threshold"], float), ClassifierConfig(**c["cfg"]))
        self._set_state(s, clf)

    def _load_legacy_state(self, s):
        """State of a format-1 pickle file: ``clf`` is the unpickled ConfidenceClassifier."""
        self._set_state(s, s["clf"])

    def _set_state(self, s, clf) -> None:
        self.key, self.clf = s["key"], clf
        self.mm_features = s.get("mm_features", "log")  # files of earlier versions: log std
        self.config = ClassifierConfig(**s["config"])
        self.needs = (self.key,)
