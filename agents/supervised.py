"""Supervised block classifier on the generated features, with an episode filter.

Candidates (``FAMILIES``), each on standardised ``multi_model`` + ``transfer_factor``:

* ``"qda"``: one Gaussian per state (``QuadraticDiscriminantAnalysis``, covariance
  shrinkage ``reg_param``). Data-efficient: it saturates with far fewer training
  episodes than the MLP (``docs/benchmarks.md``).
* ``"mlp"``: ``MLPClassifier`` (Adam, early stopping on a random 10 % of the blocks),
  the mean posterior of ``N_MLP`` networks of consecutive seeds (one network's
  posteriors vary noticeably with the seed; the filter below profits from the average).
  Better where the classes are not Gaussian (rig B) and on low-severity faults.
* ``"qda+mlp"``: the mean of the two posteriors.

Episode filter
--------------
The block posteriors can be combined over an episode by the hidden-Markov forward filter
of :mod:`agents.episode_filter` (reference turns into a fault at most once, the fault
type never changes).

Fitting
-------
:meth:`SupervisedClassifier.fit` fits every candidate on the training episodes except a
held-out quarter (whole episodes, :func:`validation_mask`), scores each family, unfiltered
and with every filter setting of :data:`FILTER_GRID`, on the held-out blocks (block
accuracy), and refits the best family on all episodes; the filter is kept only where it
beats the unfiltered block decision. Every block of an episode is used, labelled with the
block's true state (transitional blocks included, so the model also learns the feature
build-up after onset).

Why three MLPs, the filter, and no history input: measured comparisons in
``docs/benchmarks.md``.
"""

from __future__ import annotations

import itertools
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.base import Agent
from agents.baselines import _features
from agents.episode_filter import filter_episodes, filter_step, initial_belief, transition_matrix
from agents.sk_models import MeanProba, decode_model, encode_model

__all__ = ["FAMILIES", "FILTER_GRID", "MeanProba", "SupervisedClassifier", "SupervisedMLP", "alarm_margin",
           "episode_ids", "filter_episodes", "filter_step", "initial_belief", "make_model", "transition_matrix",
           "validation_mask"]

FAMILIES = ("qda", "mlp", "qda+mlp")
QDA_REG = 0.03
#: Networks averaged in the ``"mlp"`` family of :class:`SupervisedClassifier`.
N_MLP = 3
DEFAULT_KEYS = ("multi_model", "transfer_factor")
#: Episode-filter settings ``(onset, reset, gamma)`` tried by :meth:`SupervisedClassifier.fit`.
FILTER_GRID: tuple[tuple[float, float, float], ...] = tuple(
    itertools.product((0.01, 0.03, 0.1, 0.3), (0.01, 0.05, 0.2), (0.5, 1.0, 1.5, 2.0, 3.0)))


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


def make_model(family: str, seed: int, hidden: tuple[int, ...] = (64, 64), reg_param: float = QDA_REG,
               n_mlp: int = 1):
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
    n_mlp : int
        With more than one, ``"mlp"`` is the mean posterior (:class:`MeanProba`) of
        ``n_mlp`` networks of seeds ``seed, seed + 1, ...`` (different initialisations and
        early-stopping splits: a single network's posteriors vary noticeably with the seed).
    """
    from sklearn.discriminant_analysis import QuadraticDiscriminantAnalysis
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if family == "qda+mlp":
        return MeanProba([make_model("qda", seed, hidden, reg_param),
                          make_model("mlp", seed, hidden, reg_param, n_mlp)])
    if family == "mlp" and n_mlp > 1:
        return MeanProba([make_model("mlp", seed + i, hidden, reg_param) for i in range(int(n_mlp))])
    if family == "qda":
        clf: Any = QuadraticDiscriminantAnalysis(reg_param=reg_param)
    elif family == "mlp":
        clf = MLPClassifier(hidden_layer_sizes=hidden, max_iter=300, early_stopping=True,
                            n_iter_no_change=20, random_state=seed, alpha=1e-4)
    else:
        raise ValueError(f"unknown model family {family!r}; allowed values are {FAMILIES}")
    return make_pipeline(StandardScaler(), clf)


def alarm_margin(posterior: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """Log posterior ratio of the likeliest fault to the reference state, per block.

    Parameters
    ----------
    posterior : ndarray, shape (n, k)
        Class posteriors in the order of ``classes``.
    classes : ndarray of int, shape (k,)
        Contains the reference state 0 and at least one fault.

    Returns
    -------
    ndarray, shape (n,)
        ``log max_f p_f - log p_0``; the argmax decision is a fault where it is > 0.
    """
    lp = np.log(np.clip(posterior, 1e-300, None))
    ref = np.asarray(classes) == 0
    return lp[:, ~ref].max(axis=1) - lp[:, ref][:, 0]


class SupervisedClassifier(Agent):
    """Standardised features → the best of :data:`FAMILIES` on held-out training episodes,
    optionally filtered over the episode (see the module docstring).

    Parameters
    ----------
    name, observation_space : see :class:`~agents.base.Agent`
    keys : tuple of str
        Observation entries used (concatenated).
    families : tuple of str
        Candidate model families.
    hidden : tuple of int
        MLP hidden layer sizes.
    seed : int
        MLP seed (the fit is deterministic for a given seed and training set).
    n_mlp : int
        Networks averaged in the ``"mlp"`` family (:func:`make_model`).
    filters : tuple of (onset, reset, gamma)
        Candidate episode-filter settings (:func:`transition_matrix`, :func:`filter_step`);
        empty: block-by-block decisions only. With one family and no filters, no
        validation split is made.

    Attributes
    ----------
    family : str
        The chosen family.
    validation : dict of str to float
        Held-out block accuracy of each family without the filter.
    filter_validation : dict of str to float
        Held-out block accuracy of each family with its best filter setting.
    filter : dict or None
        The chosen filter (``onset``, ``reset``, ``gamma``), None for block decisions.
    class_prior : ndarray, shape (k,)
        Class frequencies of the training blocks (the filter's likelihood scale).

    Notes
    -----
    With a filter, :meth:`predict` is stateful: the returned state is the belief after
    the block, to be passed back with the next block of the same episodes, and
    ``episode_start`` resets it (as SB3's recurrent policies).
    """

    kind = "supervised"

    def __init__(self, name: str, observation_space: spaces.Space | dict,
                 keys: tuple[str, ...] = DEFAULT_KEYS, families: tuple[str, ...] = FAMILIES,
                 hidden: tuple[int, ...] = (64, 64), seed: int = 0, n_mlp: int = N_MLP,
                 filters: tuple[tuple[float, float, float], ...] = FILTER_GRID) -> None:
        super().__init__(name, observation_space)
        self.keys, self.families = tuple(keys), tuple(families)
        self.hidden, self.seed, self.n_mlp = tuple(hidden), int(seed), int(n_mlp)
        self.filters = tuple(tuple(float(v) for v in f) for f in filters)
        self.needs = self.keys
        self.model: Any | None = None  # scikit-learn estimator (untyped) once fitted or loaded
        self.family: str | None = None
        self.validation: dict[str, float] = {}
        self.filter_validation: dict[str, float] = {}
        self.filter: dict[str, float] | None = None
        self.class_prior: np.ndarray | None = None

    def fit(self, obs: dict[str, np.ndarray], labels: np.ndarray, groups: np.ndarray | None = None
            ) -> SupervisedClassifier:
        """Choose the family and the filter on held-out episodes, then refit on every block.

        Parameters
        ----------
        obs : dict of ndarray, each (n, ...)
        labels : ndarray of int, shape (n,)
        groups : ndarray of int, shape (n,), optional
            Episode index of each block (:func:`episode_ids`), an episode's blocks
            contiguous and in time order; needed with several families or any filter
            (blocks of one episode are strongly correlated, so the split is by episode,
            and the filter runs along episodes). With fewer than 16 episodes the first
            family is used without a filter (a warning).
        """
        X, y = _features(obs, self.keys), np.asarray(labels, np.int64)
        self.validation, self.filter_validation, self.filter = {}, {}, None
        self.family = self.families[0]
        if len(self.families) > 1 or self.filters:
            if groups is None:
                raise ValueError("several model families or a filter need the episode index of each block (groups)")
            groups = np.asarray(groups)
            held = validation_mask(groups)
            if held.all() or not held.any() or np.unique(y[~held]).size < np.unique(y).size:
                warnings.warn(f"{self.name}: fewer than 16 training episodes, no validation split; "
                              f"using {self.family!r} without a filter", stacklevel=2)
            else:
                self._validate(X, y, groups, held)
        self.model = make_model(self.family, self.seed, self.hidden, n_mlp=self.n_mlp).fit(X, y)
        self.class_prior = self._prior(y)
        return self

    def _prior(self, y: np.ndarray) -> np.ndarray:
        """Class frequencies of labels ``y`` in the order of ``model.classes_``."""
        return np.array([np.mean(y == c) for c in self._fitted().classes_])

    def _fitted(self) -> Any:
        """The fitted model; a clear error before :meth:`fit` or loading."""
        if self.model is None:
            raise RuntimeError(f"{self.name}: no fitted model; call fit() or load a saved agent first")
        return self.model

    def _validate(self, X: np.ndarray, y: np.ndarray, groups: np.ndarray, held: np.ndarray) -> None:
        """Held-out block accuracy of every family, unfiltered and with every filter setting
        (each base model fitted once on the other episodes; a ``"+"`` family averages their
        posteriors); sets ``validation``, ``filter_validation``, ``family`` and ``filter``."""
        base = {f for fam in self.families for f in fam.split("+")}
        proba = {}
        for f in sorted(base):
            m = make_model(f, self.seed, self.hidden, n_mlp=self.n_mlp).fit(X[~held], y[~held])
            proba[f], classes = m.predict_proba(X[held]), m.classes_
        prior = np.array([np.mean(y[~held] == c) for c in classes])
        can_filter = bool(self.filters) and np.count_nonzero(classes == 0) == 1 and classes.size > 1
        best: tuple[float, str | None, tuple[float, ...] | None] = (-1.0, None, None)
        for fam in self.families:  # "a+b": the mean posterior, as MeanProba
            p = np.mean([proba[f] for f in fam.split("+")], axis=0)
            acc = float(np.mean(classes[np.argmax(p, axis=1)] == y[held]))
            self.validation[fam] = acc
            if acc > best[0]:  # the first wins a tie; the unfiltered decision before any filter
                best = (acc, fam, None)
            for setting in self.filters if can_filter else ():
                post = filter_episodes(p, groups[held], classes, prior, *setting)
                acc_f = float(np.mean(classes[np.argmax(post, axis=1)] == y[held]))
                self.filter_validation[fam] = max(self.filter_validation.get(fam, -1.0), acc_f)
                if acc_f > best[0]:
                    best = (acc_f, fam, setting)
        _, self.family, best_setting = best
        self.filter = (None if best_setting is None
                       else dict(zip(("onset", "reset", "gamma"), best_setting, strict=True)))

    def _act(self, obs, state):
        if self.filter is None:
            return self._fitted().predict(_features(obs, self.keys)), state
        classes, belief, state = self.posterior(obs, state)
        return classes[np.argmax(belief, axis=1)], state

    def posterior(self, obs: Any, state: Any) -> tuple[np.ndarray, np.ndarray, Any]:
        """Class posteriors of a batch of blocks: the model's, or with the episode filter the
        belief after the block.

        Parameters
        ----------
        obs : dict of ndarray, each (n, ...)
        state : ndarray or None
            The belief returned for the previous block of the same episodes (filter only).

        Returns
        -------
        (ndarray, ndarray, object)
            The classes (k,), the posteriors (n, k) in their order, and the new state.
        """
        X = _features(obs, self.keys)
        model = self._fitted()
        classes = model.classes_
        if self.filter is None:
            return classes, model.predict_proba(X), state
        if self.class_prior is None:
            raise ValueError(f"{self.name}: filter {self.filter} set but class_prior is None; refit the agent")
        proba = model.predict_proba(X)
        if state is None:
            state = np.tile(initial_belief(classes), (len(X), 1))
        elif np.shape(state) != proba.shape:
            raise ValueError(f"{self.name}: state of shape {np.shape(state)} for a batch of {len(X)} "
                             f"observations; pass the state returned for the same batch of episodes")
        A = transition_matrix(classes, self.filter["onset"], self.filter["reset"])
        belief = filter_step(np.asarray(state, float), proba, self.class_prior, A, self.filter["gamma"])
        return classes, belief, belief

    def _clear_state(self, state, starts):
        if self.filter is None or state is None or not np.any(starts):
            return state
        state = np.array(state, float)
        state[np.asarray(starts, bool)] = initial_belief(self._fitted().classes_)
        return state

    def _state_dict(self):
        return {"keys": self.keys, "families": self.families, "hidden": self.hidden, "seed": self.seed,
                "n_mlp": self.n_mlp, "family": self.family, "validation": self.validation,
                "model": None if self.model is None else encode_model(self.model),
                "filters": self.filters, "filter_validation": self.filter_validation, "filter": self.filter,
                "class_prior": self.class_prior}

    def _load_state(self, s):
        self._set_state(s, None if s["model"] is None else decode_model(s["model"]))

    def _load_legacy_state(self, s):
        """State of a format-1 pickle file: ``model`` is the unpickled scikit-learn object."""
        self._set_state(s, s["model"])

    def _set_state(self, s, model):
        self.keys, self.hidden, self.seed, self.model = tuple(s["keys"]), tuple(s["hidden"]), s["seed"], model
        self.families = tuple(s.get("families", ("mlp",)))
        self.family, self.validation = s.get("family", "mlp"), dict(s.get("validation", {}))
        # files of earlier versions: one network, block-by-block decisions, no filter
        self.n_mlp = int(s.get("n_mlp", 1))
        self.filters = tuple(tuple(f) for f in s.get("filters", ()))
        self.filter_validation = dict(s.get("filter_validation", {}))
        self.filter = s.get("filter")
        self.class_prior = s.get("class_prior")
        self.needs = self.keys


class SupervisedMLP(SupervisedClassifier):
    """One MLP alone, block by block (kind ``supervised_mlp``, as in earlier versions; also
    reads their files).

    Parameters
    ----------
    name, observation_space, keys, hidden, seed : see :class:`SupervisedClassifier`
    """

    kind = "supervised_mlp"

    def __init__(self, name: str, observation_space: spaces.Space | dict,
                 keys: tuple[str, ...] = DEFAULT_KEYS, hidden: tuple[int, ...] = (64, 64),
                 seed: int = 0) -> None:
        super().__init__(name, observation_space, keys=keys, families=("mlp",), hidden=hidden, seed=seed,
                         n_mlp=1, filters=())
