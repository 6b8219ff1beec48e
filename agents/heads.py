"""Severity heads on top of a fitted detector: an estimate with a 90 % interval (the unknown
scores are in :mod:`agents.unknown_heads`).

Both ways are fitted on *training* episodes only (training seeds, ``fault_menu`` faults; test-only
faults never enter, :mod:`agents.episodes`), split by whole episodes
(:func:`agents.supervised.validation_mask`): the head is fitted on three quarters and
calibrated on the held-out quarter, so the calibration sees blocks the fit did not.

Severity, the paper's way (:class:`BankSeverity`)
    A bank over the severity grid: per fault, the mean feature vector of the stationary
    training blocks at each grid severity (0 = the reference blocks), joined into a
    polyline; a block diagnosed with that fault gets the severity of the nearest point of
    the polyline, interpolated linearly between the two grid models around it, in the
    metric of that fault's within-level scatter (whitened, ridge-regularised).

Severity, the supervised way (:class:`EnsembleSeverity`)
    Per fault, an ensemble of ``N`` MLP regressors (different seeds and early-stopping
    splits) on the standardised features; the estimate is the ensemble mean. Intervals
    of both ways are *split-conformal* on the held-out quarter: the 90 % interval is
    ``estimate +- q``, ``q`` the conformal quantile of the calibration errors
    ``|s_hat - s|`` (for the ensemble normalised by its spread ``sigma + sigma_0``, so that the
    interval is wider where the members disagree: a calibrated ensemble). Conformal
    rather than a quantile head because it gives the stated coverage on exchangeable data
    for any point estimator, with one quantile per fault and nothing else to tune.

Severities are on the fault's 0-1 scale, intervals clipped to [0, 1].
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.baselines import _features

N_FAULTS = 3
#: Fine severity grid the bank's polyline is evaluated on [-].
FINE_GRID = np.round(np.linspace(0.0, 1.0, 201), 6)
RIDGE = 0.05
#: Regression targets of :class:`EnsembleSeverity`.
TARGETS = ("linear", "logit")
#: Clip of the severity before the logit [-] (the training severities are 0.2-1.0: 1.0 maps to logit(0.98)).
LOGIT_EPS = 0.02


def conformal_quantile(errors: np.ndarray, coverage: float) -> float:
    """Split-conformal quantile: the ``ceil((n + 1) coverage)``-th smallest error; with too few
    errors for that, 1.0 (on the 0-1 severity scale: an interval covering every severity)."""
    e = np.sort(np.asarray(errors, float))
    k = int(np.ceil((e.size + 1) * coverage))
    return float(e[k - 1]) if 0 < k <= e.size else 1.0


def head_inputs(obs: dict[str, np.ndarray], keys: tuple[str, ...]) -> np.ndarray:
    """Feature matrix (n, d) of ``keys`` (``"frf"``: :func:`frf_features` of ``obs["raw"]``)."""
    parts = [frf_features(obs["raw"]) if k == "frf" else _features(obs, (k,)) for k in keys]
    return np.concatenate(parts, axis=1).astype(float)


def frf_features(raw: np.ndarray, rel_threshold: float = 0.2) -> np.ndarray:
    """Per-axis frequency response ``X_a(f) / U_a(f)`` at the test signal's strong bins, from ``raw``.

    Parameters
    ----------
    raw : ndarray, shape (n, 12, m)
        The ``raw`` observation: rows 0-3 the test signal / amplitude, 4-7 the displacements
        / 10 um (rows 8-11, the currents, are not used: a rig need not record them).
    rel_threshold : float
        A bin is used on axis ``a`` where ``|U_a|`` is at least this fraction of its largest bin.

    Returns
    -------
    ndarray, shape (n, 2 * bins)
        ``log |H|`` and the phase [rad] of every axis's bins (the bins of the first block's test
        signal: the test signal is the same periodic one in every block).
    """
    raw = np.asarray(raw, float)
    U, X = np.fft.rfft(raw[:, 0:4], axis=-1), np.fft.rfft(raw[:, 4:8], axis=-1)
    mag = np.abs(U[0])
    sel = mag >= rel_threshold * mag.max(axis=1, keepdims=True)
    H = np.concatenate([X[:, a, sel[a]] / U[:, a, sel[a]] for a in range(4)], axis=1)
    return np.concatenate([np.log(np.abs(H) + 1e-12), np.angle(H)], axis=1)


def _whitener(R: np.ndarray, ridge: float = RIDGE) -> np.ndarray:
    """Lower-triangular ``L`` with ``L L^T = (C + ridge tr(C)/d I)^-1`` for the scatter ``C`` of rows ``R``."""
    d = R.shape[1]
    C = np.cov(R.T).reshape(d, d) if len(R) > 1 else np.eye(d)
    C = C + ridge * max(np.trace(C) / d, 1e-12) * np.eye(d)
    return np.linalg.cholesky(np.linalg.inv(C))


class _Interval:
    """:meth:`interval` of the severity heads (:func:`severity_interval`)."""

    def interval(self, obs: dict[str, np.ndarray], fault: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(estimate, low, high)`` [-] of blocks diagnosed ``fault`` (NaN unless a fault 1-3)."""
        return severity_interval(self, obs, fault)


class BankSeverity(_Interval):
    """The paper's way: a bank of feature means over the severity grid, interpolated (module docstring).

    Parameters
    ----------
    keys : tuple of str
        Observation entries.
    coverage : float
        Target coverage of the conformal interval.
    """

    kind = "severity_bank"

    def __init__(self, keys: tuple[str, ...], coverage: float = 0.9) -> None:
        self.keys, self.coverage = tuple(keys), float(coverage)
        self.curves: list[np.ndarray] = []  # per fault (FINE_GRID, d) polyline on the fine grid
        self.whiten: list[np.ndarray] = []  # per fault (d, d)
        self.q = np.ones(N_FAULTS)  # conformal half-width per fault

    def _fit_fault(self, X: np.ndarray, sev: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        levels = np.unique(np.round(sev, 6))
        means = np.stack([ref.mean(axis=0), *[X[np.isclose(sev, g)].mean(axis=0) for g in levels]])
        grid = np.r_[0.0, levels]
        curve = np.stack([np.interp(FINE_GRID, grid, means[:, j]) for j in range(X.shape[1])], axis=1)
        resid = X - np.stack([np.interp(sev, grid, means[:, j]) for j in range(X.shape[1])], axis=1)
        return curve, _whitener(resid)

    def fit(self, obs: dict[str, np.ndarray], state: np.ndarray, severity: np.ndarray,
            obs_cal: dict[str, np.ndarray], state_cal: np.ndarray, severity_cal: np.ndarray) -> BankSeverity:
        """Fit on stationary training blocks (``state`` 0-3, ``severity``), calibrate on held-out ones."""
        X = head_inputs(obs, self.keys)
        ref = X[state == 0]
        self.curves, self.whiten = [], []
        for f in range(1, N_FAULTS + 1):
            sel = state == f
            if not sel.any():
                raise ValueError(f"BankSeverity: no stationary training blocks of fault {f}; use more episodes")
            c, w = self._fit_fault(X[sel], severity[sel], ref)
            self.curves.append(c)
            self.whiten.append(w)
        self.q = _calibrate(self, obs_cal, state_cal, severity_cal, self.coverage)
        return self

    def point(self, obs: dict[str, np.ndarray], fault: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Estimate and its conformal scale (ones) for blocks diagnosed ``fault`` (1-3)."""
        X = head_inputs(obs, self.keys)
        out = np.full(len(X), np.nan)
        for f in range(1, N_FAULTS + 1):
            sel = fault == f
            if sel.any():
                D = (X[sel][:, None, :] - self.curves[f - 1][None]) @ self.whiten[f - 1]
                out[sel] = FINE_GRID[np.argmin((D**2).sum(axis=-1), axis=1)]
        return out, np.ones(len(X))

    def state(self) -> dict[str, Any]:
        return {"kind": self.kind, "keys": list(self.keys), "coverage": self.coverage,
                "curves": np.stack(self.curves), "whiten": np.stack(self.whiten), "q": self.q}

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> BankSeverity:
        h = cls(tuple(str(k) for k in s["keys"]), float(s["coverage"]))
        h.curves, h.whiten = list(np.asarray(s["curves"], float)), list(np.asarray(s["whiten"], float))
        h.q = np.asarray(s["q"], float)
        return h


def _calibrate(head: Any, obs: dict[str, np.ndarray], state: np.ndarray, severity: np.ndarray,
               coverage: float) -> np.ndarray:
    """Per-fault conformal half-widths (in units of the head's scale) on held-out fault blocks."""
    est, scale = head.point(obs, state)
    q = np.ones(N_FAULTS)
    for f in range(1, N_FAULTS + 1):
        sel = state == f
        q[f - 1] = conformal_quantile(np.abs(est[sel] - severity[sel]) / scale[sel], coverage)
    return q


def severity_interval(head: Any, obs: dict[str, np.ndarray], fault: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(estimate, low, high)`` of blocks diagnosed ``fault`` (NaN where ``fault`` is 0 or not 1-3)."""
    fault = np.asarray(fault, np.int64)
    est, scale = head.point(obs, fault)
    ok = (fault >= 1) & (fault <= N_FAULTS)
    half = np.where(ok, head.q[np.clip(fault - 1, 0, N_FAULTS - 1)] * scale, np.nan)
    est = np.where(ok, est, np.nan)
    return est, np.clip(est - half, 0.0, 1.0), np.clip(est + half, 0.0, 1.0)


class EnsembleSeverity(_Interval):
    """The supervised way: per fault an ensemble of MLP regressors, conformal intervals normalised
    by the ensemble spread (module docstring).

    Parameters
    ----------
    keys : tuple of str
    n_members : int
        Regressors per fault (seeds ``seed .. seed + n_members - 1``).
    seed : int
    coverage : float
    target : {"linear", "logit"}
        What the regressors fit: the severity itself, or ``logit(s)`` (``s`` clipped to
        [:data:`LOGIT_EPS`, 1 - :data:`LOGIT_EPS`]; the estimate is the members' mean after the
        inverse map), which stretches the scale's ends where a linear fit shrinks towards the middle.
    """

    kind = "severity_ensemble"

    def __init__(self, keys: tuple[str, ...], n_members: int = 3, seed: int = 0, coverage: float = 0.9,
                 target: str = "linear") -> None:
        if target not in TARGETS:
            raise ValueError(f"EnsembleSeverity: target = {target!r}; allowed values are {TARGETS}")
        self.keys, self.n_members, self.seed, self.coverage = tuple(keys), int(n_members), int(seed), float(coverage)
        self.target = target
        self.models: list[list[Any]] = []
        self.q = np.ones(N_FAULTS)
        self.sigma0 = 0.02  # floor of the spread [-]: a unanimous ensemble is not an exact one

    def fit(self, obs: dict[str, np.ndarray], state: np.ndarray, severity: np.ndarray,
            obs_cal: dict[str, np.ndarray], state_cal: np.ndarray, severity_cal: np.ndarray) -> EnsembleSeverity:
        """Fit on fault blocks of training episodes, calibrate on held-out ones."""
        from sklearn.neural_network import MLPRegressor
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        X = head_inputs(obs, self.keys)
        self.models = []
        for f in range(1, N_FAULTS + 1):
            sel = state == f
            if sel.sum() < 10:
                raise ValueError(f"EnsembleSeverity: {int(sel.sum())} training blocks of fault {f}; need >= 10")
            self.models.append([make_pipeline(StandardScaler(), MLPRegressor(
                hidden_layer_sizes=(64, 64), max_iter=400, early_stopping=True, n_iter_no_change=20, alpha=1e-3,
                random_state=self.seed + m)).fit(X[sel], self._forward(severity[sel])) for m in range(self.n_members)])
        self.q = _calibrate(self, obs_cal, state_cal, severity_cal, self.coverage)
        return self

    def point(self, obs: dict[str, np.ndarray], fault: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ensemble mean and spread ``std + sigma0`` of blocks diagnosed ``fault`` (1-3)."""
        X = head_inputs(obs, self.keys)
        est, scale = np.full(len(X), np.nan), np.ones(len(X))
        for f in range(1, N_FAULTS + 1):
            sel = fault == f
            if sel.any():
                P = np.clip(self._inverse(np.stack([m.predict(X[sel]) for m in self.models[f - 1]])), 0.0, 1.0)
                est[sel], scale[sel] = P.mean(axis=0), P.std(axis=0) + self.sigma0
        return est, scale

    def _forward(self, s: np.ndarray) -> np.ndarray:
        if self.target == "linear":
            return s
        p = np.clip(s, LOGIT_EPS, 1.0 - LOGIT_EPS)
        return np.log(p / (1.0 - p))

    def _inverse(self, y: np.ndarray) -> np.ndarray:
        return y if self.target == "linear" else 1.0 / (1.0 + np.exp(-y))

    def state(self) -> dict[str, Any]:
        from agents.sk_models import encode_model

        return {"kind": self.kind, "keys": list(self.keys), "n_members": self.n_members, "seed": self.seed,
                "coverage": self.coverage, "sigma0": self.sigma0, "q": self.q, "target": self.target,
                "models": [[encode_model(m) for m in ms] for ms in self.models]}

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> EnsembleSeverity:
        from agents.sk_models import decode_model

        h = cls(tuple(str(k) for k in s["keys"]), int(s["n_members"]), int(s["seed"]), float(s["coverage"]),
                str(s.get("target", "linear")))  # files before the target option: linear
        h.sigma0, h.q = float(s["sigma0"]), np.asarray(s["q"], float)
        h.models = [[decode_model(m) for m in ms] for ms in s["models"]]
        return h
