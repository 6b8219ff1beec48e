"""Classification by confidence regions (paper: "confidence intervals").

Each class is described by the mean ``μ`` and covariance ``Σ`` of its training
features. A feature vector ``x`` lies inside the class's confidence ellipsoid when its
squared Mahalanobis distance ``(x − μ)ᵀ Σ⁻¹ (x − μ)`` is at most ``χ²_d(level)``
(``d`` features); with ``per_feature=True`` each feature is instead checked against its
own interval ``|x_j − μ_j| ≤ z σ_j`` with the Bonferroni-corrected ``z`` so the box has
the same coverage. A sample inside no region is ``"unknown"``, inside several
``"ambiguous"`` (or, with ``resolve_ambiguous=True``, the class with the smallest
Mahalanobis distance among those containing it).

With ``prediction=True`` (default) the regions are *prediction* regions for a new
sample that account for the estimated mean and covariance of ``n`` training samples:
Hotelling's ``T² ≤ d(n−1)(n+1)/(n(n−d)) · F_{d,n−d}(level)`` for ellipsoids and Student's
``t_{n−1}·sqrt(1+1/n)`` for intervals; they tend to the ``χ²`` / normal limits as ``n``
grows. Without this, few training blocks give regions that are too small.

Covariances are regularised with a ridge ``ridge · tr(Σ)/d · I`` so that collinear or
constant features do not make ``Σ`` singular; a class whose covariance has zero trace
cannot be fitted.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2, norm
from scipy.stats import f as f_dist
from scipy.stats import t as t_dist

FloatArray = NDArray[np.float64]
UNKNOWN, AMBIGUOUS = -1, -2


@dataclass(frozen=True)
class ClassifierConfig:
    """Settings of :func:`fit_classifier`.

    Parameters
    ----------
    level : float
        Coverage of each confidence region, in (0, 1).
    ridge : float
        Relative ridge added to each covariance [-].
    per_feature : bool
        Per-feature intervals (box) instead of ellipsoids.
    resolve_ambiguous : bool
        Resolve overlaps by the smallest Mahalanobis distance.
    prediction : bool
        Use small-sample prediction regions (Hotelling / Student) instead of χ² / normal.
    min_samples_factor : int
        A class needs at least ``min_samples_factor · (d + 1)`` training samples.
    """

    level: float = 0.99
    ridge: float = 1e-6
    per_feature: bool = False
    resolve_ambiguous: bool = False
    prediction: bool = True
    min_samples_factor: int = 2

    def __post_init__(self) -> None:
        if not 0 < self.level < 1:
            raise ValueError(f"level must lie in (0, 1), got {self.level}")
        if self.ridge < 0 or self.min_samples_factor < 1:
            raise ValueError("ridge must be >= 0 and min_samples_factor >= 1")


@dataclass(frozen=True)
class ConfidenceClassifier:
    """Fitted per-class confidence regions (use :func:`fit_classifier`).

    Attributes
    ----------
    classes : tuple of str
    means : ndarray, shape (n_classes, d)
    inv_covs : ndarray, shape (n_classes, d, d)
    stds : ndarray, shape (n_classes, d)
    threshold : ndarray, shape (n_classes,)
        Bound on the squared Mahalanobis distance (ellipsoids) or on the per-feature
        ``|x − μ|/σ`` (intervals), per class.
    cfg : ClassifierConfig
    """

    classes: tuple[str, ...]
    means: FloatArray
    inv_covs: FloatArray
    stds: FloatArray
    threshold: FloatArray
    cfg: ClassifierConfig

    def mahalanobis2(self, x: ArrayLike) -> FloatArray:
        """Squared Mahalanobis distance to every class, shape (n, n_classes)."""
        x = np.atleast_2d(np.asarray(x, float))
        if x.shape[1] != self.means.shape[1]:
            raise ValueError(f"expected {self.means.shape[1]} features, got {x.shape[1]}")
        dx = x[:, None, :] - self.means[None]
        return np.einsum("nci,cij,ncj->nc", dx, self.inv_covs, dx)

    def inside(self, x: ArrayLike) -> NDArray[np.bool_]:
        """Membership of every sample in every class region, shape (n, n_classes)."""
        if self.cfg.per_feature:
            x = np.atleast_2d(np.asarray(x, float))
            z = np.abs(x[:, None, :] - self.means[None]) / self.stds[None]
            return np.all(z <= self.threshold[None, :, None], axis=-1)
        return self.mahalanobis2(x) <= self.threshold[None, :]

    def predict_index(self, x: ArrayLike) -> NDArray[np.int64]:
        """Class index per sample; ``-1`` unknown, ``-2`` ambiguous."""
        ins = self.inside(x)
        count = ins.sum(axis=1)
        d2 = np.where(ins, self.mahalanobis2(x), np.inf)
        idx = np.argmin(d2, axis=1)
        out = np.where(count == 0, UNKNOWN, idx)
        if not self.cfg.resolve_ambiguous:
            out = np.where(count > 1, AMBIGUOUS, out)
        return out.astype(np.int64)

    def predict(self, x: ArrayLike) -> list[str]:
        """Class name per sample, or ``"unknown"`` / ``"ambiguous"``."""
        names = {UNKNOWN: "unknown", AMBIGUOUS: "ambiguous"}
        return [
            names.get(int(i), self.classes[int(i)] if i >= 0 else "") for i in self.predict_index(x)
        ]


def fit_classifier(
    features_by_class: Mapping[str, ArrayLike], cfg: ClassifierConfig | None = None
) -> ConfidenceClassifier:
    """Fit confidence regions from training features.

    Parameters
    ----------
    features_by_class : mapping str → array_like, shape (n_samples, d)
        Training feature vectors per class (e.g. one per block).
    cfg : ClassifierConfig, optional

    Returns
    -------
    ConfidenceClassifier

    Raises
    ------
    ValueError
        No classes, inconsistent feature counts, too few samples, non-finite or
        constant (zero-variance) class data.
    """
    cfg = ClassifierConfig() if cfg is None else cfg
    if not features_by_class:
        raise ValueError("need at least one class")
    arrays = {k: np.asarray(v, float) for k, v in features_by_class.items()}
    data = {k: a.reshape(len(a), -1) for k, a in arrays.items()}
    dims = {v.shape[1] for v in data.values()}
    if len(dims) != 1:
        raise ValueError(f"all classes need the same number of features, got {dims}")
    d = dims.pop()
    means, invs, stds = [], [], []
    for name, x in data.items():
        if len(x) < cfg.min_samples_factor * (d + 1):
            raise ValueError(
                f"class {name!r}: {len(x)} samples, need "
                f">= {cfg.min_samples_factor * (d + 1)} for {d} features"
            )
        if not np.all(np.isfinite(x)):
            raise ValueError(f"class {name!r}: non-finite features")
        S = np.atleast_2d(np.cov(x, rowvar=False))
        tr = np.trace(S)
        if tr <= 0:
            raise ValueError(f"class {name!r}: all features constant, covariance is zero")
        S = S + cfg.ridge * tr / d * np.eye(d)
        means.append(x.mean(axis=0))
        invs.append(np.linalg.inv(S))
        stds.append(np.sqrt(np.diag(S)))
    thr = np.array([_threshold(cfg, d, len(x)) for x in data.values()])
    return ConfidenceClassifier(
        tuple(data), np.array(means), np.array(invs), np.array(stds), thr, cfg
    )


def _threshold(cfg: ClassifierConfig, d: int, n: int) -> float:
    if cfg.per_feature:
        q = 1 - (1 - cfg.level) / (2 * d)
        if cfg.prediction:
            return float(t_dist.ppf(q, n - 1) * np.sqrt(1 + 1 / n))
        return float(norm.ppf(q))
    if cfg.prediction:
        return float(d * (n - 1) * (n + 1) / (n * (n - d)) * f_dist.ppf(cfg.level, d, n - d))
    return float(chi2.ppf(cfg.level, d))
