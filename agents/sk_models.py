"""Posterior averaging of scikit-learn classifiers, and pickle-free persistence of the models.

:class:`MeanProba` averages the posteriors of several classifiers (the MLP ensembles of
:mod:`agents.supervised`). :func:`encode_model` turns a fitted model of
:func:`agents.supervised.make_model` (a ``StandardScaler`` + ``QuadraticDiscriminantAnalysis``
or ``MLPClassifier`` pipeline, or a :class:`MeanProba` of them) into arrays and JSON values
(:func:`agents.agent_file.pack`-able): each estimator's constructor parameters
(``get_params(deep=False)``) and the fitted attributes its predictions use (:data:`FITTED`).
:func:`decode_model` rebuilds the objects by constructing them with those parameters and
setting those attributes, so ``predict_proba`` runs the same computation on the same arrays
(bit for bit the same result). Only the estimator types of :data:`FITTED` are accepted, in
either direction, and only the attributes listed there are set.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Fitted attributes saved per estimator type (those absent on a fitted estimator are skipped).
FITTED: dict[str, tuple[str, ...]] = {
    "StandardScaler": ("mean_", "scale_", "var_", "n_features_in_", "n_samples_seen_"),
    "QuadraticDiscriminantAnalysis": ("classes_", "priors_", "means_", "rotations_", "scalings_", "covariance_",
                                      "n_features_in_"),
    "MLPClassifier": ("classes_", "coefs_", "intercepts_", "n_layers_", "n_outputs_", "out_activation_",
                      "n_features_in_", "n_iter_", "t_", "loss_", "best_loss_", "loss_curve_", "validation_scores_",
                      "best_validation_score_", "_label_binarizer"),
    "LabelBinarizer": ("classes_", "y_type_", "sparse_input_"),
    "MLPRegressor": ("coefs_", "intercepts_", "n_layers_", "n_outputs_", "out_activation_", "n_features_in_",
                     "n_iter_", "t_", "loss_", "best_loss_", "loss_curve_", "validation_scores_",
                     "best_validation_score_"),
}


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


def _estimator_types() -> dict[str, type[Any]]:
    from sklearn.discriminant_analysis import QuadraticDiscriminantAnalysis
    from sklearn.neural_network import MLPClassifier, MLPRegressor
    from sklearn.preprocessing import LabelBinarizer, StandardScaler

    return {c.__name__: c for c in (StandardScaler, QuadraticDiscriminantAnalysis, MLPClassifier, LabelBinarizer,
                                    MLPRegressor)}


def encode_model(model: Any) -> dict[str, Any]:
    """Arrays-and-JSON form of a fitted model (see the module docstring).

    Raises
    ------
    TypeError
        For an estimator type outside :data:`FITTED` (it could not be saved without pickle).
    """
    from sklearn.pipeline import Pipeline

    if isinstance(model, MeanProba):
        return {"type": "MeanProba", "members": [encode_model(m) for m in model.members],
                "classes_": np.asarray(model.classes_)}
    if isinstance(model, Pipeline):
        return {"type": "Pipeline", "steps": [[name, encode_model(step)] for name, step in model.steps]}
    name = type(model).__name__
    if name not in FITTED or _estimator_types()[name] is not type(model):
        raise TypeError(f"a {type(model).__module__}.{name} cannot be saved without pickle; supported models: "
                        f"Pipeline, MeanProba and {sorted(FITTED)}")
    fitted = {a: _encode_attr(getattr(model, a)) for a in FITTED[name] if hasattr(model, a)}
    return {"type": name, "params": model.get_params(deep=False), "fitted": fitted}


def _encode_attr(value: Any) -> Any:
    if type(value).__name__ in FITTED:
        return {"estimator": encode_model(value)}
    return value


def decode_model(data: dict[str, Any]) -> Any:
    """Rebuild a model from :func:`encode_model`'s form (after :func:`agents.agent_file.unpack`).

    Raises
    ------
    ValueError
        For an estimator type outside :data:`FITTED` or a malformed entry.
    """
    from sklearn.pipeline import Pipeline

    if not isinstance(data, dict) or "type" not in data:
        raise ValueError(f"model entry {type(data).__name__} has no 'type'")
    kind = data["type"]
    if kind == "MeanProba":
        model = MeanProba([decode_model(m) for m in data["members"]])
        model.classes_ = np.asarray(data["classes_"])
        return model
    if kind == "Pipeline":
        return Pipeline([(str(name), decode_model(step)) for name, step in data["steps"]])
    types = _estimator_types()
    if kind not in types:
        raise ValueError(f"model type {kind!r} is not one of the supported {sorted(types)} (Pipeline, MeanProba)")
    params = {k: tuple(v) if isinstance(v, list) else v for k, v in dict(data["params"]).items()}
    est = types[kind](**params)
    unknown = sorted(set(data["fitted"]) - set(FITTED[kind]))
    if unknown:
        raise ValueError(f"{kind}: fitted attributes {unknown} are not among the saved ones {FITTED[kind]}")
    for attr, value in data["fitted"].items():
        is_est = isinstance(value, dict) and set(value) == {"estimator"}
        setattr(est, attr, decode_model(value["estimator"]) if is_est else value)
    return est
