"""Supervised block classifier on the generated features, model family chosen on held-out episodes.

Candidates (``FAMILIES``), each on standardised ``multi_model`` + ``transfer_factor``:

* ``"qda"``: one Gaussian per state (``QuadraticDiscriminantAnalysis``, covariance
  shrinkage ``reg_param``). Data-efficient: on rig A it needs ~100 training episodes to
  saturate, where the MLP still improves at 1000.
* ``"mlp"``: ``MLPClassifier`` (Adam, early stopping on a random 10 % of the blocks).
  Better where the classes are not Gaussian (rig B) and on low-severity faults.
* ``"qda+mlp"``: the mean of the two posteriors.

:meth:`SupervisedClassifier.fit` fits every candidate on the training episodes except a
held-out quarter (whole episodes, :func:`validation_mask`), scores each on the held-out
blocks (block accuracy), and refits the best on all episodes. Every block of an episode is
used, labelled with the block's true state (transitional blocks included, so the model
also learns the feature build-up after onset).

A short history of observations (frame stacks, first differences, stacked per-block
posteriors) was tried and did not help on rig A: the errors left are the first blocks
after onset and incipient (ramped) faults, where the 4-block average holds too little
of the fault, not noise a longer history would average out.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.base import Agent
from agents.baselines import _features

FAMILIES = ("qda", "mlp", "qda+mlp")
QDA_REG = 0.03
DEFAULT_KEYS = ("multi_model", "transfer_factor")


def episode_ids(time_s: np.ndarray) -> np.ndarray:
    """Episode index of every block of concatenated episodes (a new one where time restarts).

    Parameters
    ----------
    time_s : ndarray, shape (n,)
        Block end times (``truth["time_s"]``), episodes one after the other.

    Returns
    -------
    ndarray of int, shape (n,)
    """
    t = np.asarray(time_s, float)
    return np.concatenate([[0], np.cumsum(np.diff(t) <= 0)]).astype(np.int64) if t.size else np.zeros(0, np.int64)


def validation_mask(groups: np.ndarray, fraction: float = 0.25) -> np.ndarray:
    """Blocks of the held-out episodes: every ``round(1 / fraction)``-th group of four episodes.

    Episodes ``i`` of a set force the fault ``i % 4`` (:mod:`agents.episodes`), so holding
    out whole groups of four keeps both parts balanced over the states.

    Parameters
    ----------
    groups : ndarray of int, shape (n,)
        Episode index of each block (:func:`episode_ids`).
    fraction : float
        Approximate held-out fraction of the episodes.
    """
    every = max(int(round(1.0 / fraction)), 2)
    return (np.asarray(groups) // 4) % every == every - 1


class MeanProba:
    """Classifier averaging the posteriors of several scikit-learn classifiers (same classes).

    Parameters
    ----------
    members : list
        Unfitted estimators with ``fit``, ``predict_proba`` and ``classes_``.
    """

    def __init__(self, members: list) -> None:
        self.members = members

    def fit(self, X: np.ndarray, y: np.ndarray) -> MeanProba:
        """Fit every member on (X, y)."""
        for m in self.members:
            m.fit(X, y)
        self.classes_ = self.members[0].classes_
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Mean posterior, shape (n, n_classes)."""
        return np.mean([m.predict_proba(X) for m in self.members], axis=0)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Class of the largest mean posterior."""
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]


def make_model(family: str, seed: int, hidden: tuple[int, ...] = (64, 64), reg_param: float = QDA_REG):
    """An unfitted classifier (standardisation + scikit-learn model) of one family.

    Parameters
    ----------
    family : {"qda", "mlp", "qda+mlp"}
    seed : int
        MLP initialisation / shuffling seed (QDA is deterministic).
    hidden : tuple of int
        MLP hidden layer sizes.
    reg_param : float
        QDA covariance shrinkage (on the standardised features).
    """
    from sklearn.discriminant_analysis import QuadraticDiscriminantAnalysis
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if family == "qda+mlp":
        return MeanProba([make_model("qda", seed, hidden, reg_param), make_model("mlp", seed, hidden, reg_param)])
    if family == "qda":
        clf: Any = QuadraticDiscriminantAnalysis(reg_param=reg_param)
    elif family == "mlp":
        clf = MLPClassifier(hidden_layer_sizes=hidden, max_iter=300, early_stopping=True,
                            n_iter_no_change=20, random_state=seed, alpha=1e-4)
    else:
        raise ValueError(f"unknown model family {family!r}; allowed values are {FAMILIES}")
    return make_pipeline(StandardScaler(), clf)


class SupervisedClassifier(Agent):
    """Standardised features → the best of :data:`FAMILIES` on held-out training episodes.

    Parameters
    ----------
    name, observation_space : see :class:`~agents.base.Agent`
    keys : tuple of str
        Observation entries used (concatenated).
    families : tuple of str
        Candidate model families; with one, no validation split is made.
    hidden : tuple of int
        MLP hidden layer sizes.
    seed : int
        MLP seed (the fit is deterministic for a given seed and training set).
    """

    kind = "supervised"

    def __init__(self, name: str, observation_space: spaces.Space | dict,
                 keys: tuple[str, ...] = DEFAULT_KEYS, families: tuple[str, ...] = FAMILIES,
                 hidden: tuple[int, ...] = (64, 64), seed: int = 0) -> None:
        super().__init__(name, observation_space)
        self.keys, self.families = tuple(keys), tuple(families)
        self.hidden, self.seed = tuple(hidden), int(seed)
        self.needs = self.keys
        self.model = None
        self.family: str | None = None
        self.validation: dict[str, float] = {}

    def fit(self, obs: dict[str, np.ndarray], labels: np.ndarray, groups: np.ndarray | None = None
            ) -> SupervisedClassifier:
        """Choose the family on held-out episodes, then refit it on every block.

        Parameters
        ----------
        obs : dict of ndarray, each (n, ...)
        labels : ndarray of int, shape (n,)
        groups : ndarray of int, shape (n,), optional
            Episode index of each block (:func:`episode_ids`); needed with several
            families (blocks of one episode are strongly correlated, so the split is by
            episode). With fewer than 16 episodes the first family is used (a warning).
        """
        X, y = _features(obs, self.keys), np.asarray(labels, np.int64)
        self.validation = {}
        self.family = self.families[0]
        if len(self.families) > 1:
            if groups is None:
                raise ValueError("several model families need the episode index of each block (groups)")
            held = validation_mask(groups)
            if held.all() or not held.any() or np.unique(y[~held]).size < np.unique(y).size:
                warnings.warn(f"{self.name}: fewer than 16 training episodes, no validation split; "
                              f"using {self.family!r}", stacklevel=2)
            else:
                self.validation = self._validate(X, y, held)
                self.family = max(self.families, key=lambda f: self.validation[f])  # first wins a tie
        self.model = make_model(self.family, self.seed, self.hidden).fit(X, y)
        return self

    def _validate(self, X: np.ndarray, y: np.ndarray, held: np.ndarray) -> dict[str, float]:
        """Held-out block accuracy of every family fitted on the other episodes (each base
        model fitted once; a ``"+"`` family averages their posteriors)."""
        base = {f for fam in self.families for f in fam.split("+")}
        proba = {}
        for f in sorted(base):
            m = make_model(f, self.seed, self.hidden).fit(X[~held], y[~held])
            proba[f], classes = m.predict_proba(X[held]), m.classes_
        out = {}
        for fam in self.families:  # "a+b": the mean posterior, as MeanProba
            p = np.mean([proba[f] for f in fam.split("+")], axis=0)
            out[fam] = float(np.mean(classes[np.argmax(p, axis=1)] == y[held]))
        return out

    def _act(self, obs, state):
        return self.model.predict(_features(obs, self.keys)), state

    def _state_dict(self):
        return {"keys": self.keys, "families": self.families, "hidden": self.hidden, "seed": self.seed,
                "family": self.family, "validation": self.validation, "model": self.model}

    def _load_state(self, s):
        self.keys, self.hidden, self.seed, self.model = tuple(s["keys"]), tuple(s["hidden"]), s["seed"], s["model"]
        self.families = tuple(s.get("families", ("mlp",)))
        self.family, self.validation = s.get("family", "mlp"), dict(s.get("validation", {}))
        self.needs = self.keys


class SupervisedMLP(SupervisedClassifier):
    """The MLP family alone (kind ``supervised_mlp``; also reads files of earlier versions).

    Parameters
    ----------
    name, observation_space, keys, hidden, seed : see :class:`SupervisedClassifier`
    """

    kind = "supervised_mlp"

    def __init__(self, name: str, observation_space: spaces.Space | dict,
                 keys: tuple[str, ...] = DEFAULT_KEYS, hidden: tuple[int, ...] = (64, 64),
                 seed: int = 0) -> None:
        super().__init__(name, observation_space, keys=keys, families=("mlp",), hidden=hidden, seed=seed)
