"""Heads on top of a fitted detector: an ``unknown`` score and a severity estimate with a 90 % interval.

Both are fitted on *training* episodes only (training seeds, ``fault_menu`` faults; test-only
faults never enter, :mod:`agents.episodes`), split by whole episodes
(:func:`agents.supervised.validation_mask`): the head is fitted on three quarters and
calibrated on the held-out quarter, so the calibration sees blocks the fit did not.

Unknown score (:class:`UnknownHead`)
    Distance of a block's features (standardised by the training blocks' std) to the
    known states: the mean Euclidean distance to its ``k`` nearest stationary training
    blocks of the known states (reference and the menu faults at every training severity,
    speed, unit, flow and temperature). A nearest-neighbour distance, not a Gaussian per
    class, because a known state is a curved, multi-modal set in feature space (a fault
    at ten severities, five speeds, a fleet of units). The threshold is the
    ``1 - false_unknown_rate`` quantile of the scores of the held-out quarter's stationary
    known blocks: ``score > threshold`` flags ``unknown`` at that stated false-unknown rate.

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


class UnknownHead:
    """``unknown`` score: mean distance to the ``k`` nearest known training blocks (module docstring).

    Parameters
    ----------
    keys : tuple of str
        Observation entries (``"frf"``: from ``raw``).
    k : int
        Neighbours averaged.
    false_unknown_rate : float
        Stated rate of known stationary blocks flagged ``unknown`` (on the calibration quarter).
    """

    kind = "unknown_knn"

    def __init__(self, keys: tuple[str, ...], k: int = 5, false_unknown_rate: float = 0.02) -> None:
        self.keys, self.k, self.false_unknown_rate = tuple(keys), int(k), float(false_unknown_rate)
        self.centres = self.precisions = np.zeros(0)
        self.mean: np.ndarray | None = None
        self.scale: np.ndarray | None = None
        self.bank: np.ndarray | None = None
        self.threshold = float("nan")

    def _std(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Standardised inputs of ``obs``; a clear error before :meth:`fit`."""
        if self.bank is None:
            raise RuntimeError(f"{type(self).__name__}: not fitted; call fit() first")
        return (head_inputs(obs, self.keys) - self.mean) / self.scale

    def fit(self, obs_fit: dict[str, np.ndarray], obs_cal: dict[str, np.ndarray]) -> UnknownHead:
        """Fit on the known stationary blocks ``obs_fit``, threshold on ``obs_cal`` (held out)."""
        X = head_inputs(obs_fit, self.keys)
        self.mean, self.scale = X.mean(axis=0), np.maximum(X.std(axis=0), 1e-9)
        self.bank = (X - self.mean) / self.scale
        self.threshold = float(np.quantile(self.score(obs_cal), 1 - self.false_unknown_rate))
        return self

    def score(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Unknown score of every block (larger: farther from every known state), shape (n,)."""
        Z = self._std(obs)
        assert self.bank is not None  # checked by _std
        out = np.empty(len(Z))
        b2 = (self.bank**2).sum(axis=1)
        for i in range(0, len(Z), 512):  # (chunk, bank) distances without a (n, bank, d) array
            z = Z[i:i + 512]
            d2 = np.maximum((z**2).sum(axis=1)[:, None] + b2[None] - 2 * z @ self.bank.T, 0.0)
            k = min(self.k, d2.shape[1])
            out[i:i + 512] = np.sqrt(np.partition(d2, k - 1, axis=1)[:, :k]).mean(axis=1)
        return out

    def state(self) -> dict[str, Any]:
        return {"kind": self.kind, "keys": list(self.keys), "k": self.k, "rate": self.false_unknown_rate,
                "mean": self.mean, "scale": self.scale, "bank": self.bank, "threshold": self.threshold}

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> UnknownHead:
        h = cls(tuple(str(k) for k in s["keys"]), int(s["k"]), float(s["rate"]))
        h.mean, h.scale, h.bank = (np.asarray(s[k], float) for k in ("mean", "scale", "bank"))
        h.threshold = float(s["threshold"])
        return h


class GaussianUnknown(UnknownHead):
    """``unknown`` score: the smallest squared Mahalanobis distance to a known state's Gaussian.

    One Gaussian per known state (reference and each menu fault) on the full, standardised
    feature vector, its covariance shrunk by Ledoit-Wolf (:class:`sklearn.covariance.LedoitWolf`:
    32 dimensions against a few hundred blocks per state); threshold as :class:`UnknownHead`.
    """

    kind = "unknown_gaussian"

    def fit(self, obs_fit: dict[str, np.ndarray], obs_cal: dict[str, np.ndarray],
            state: np.ndarray | None = None) -> GaussianUnknown:
        """Fit on the known blocks ``obs_fit`` of states ``state``, threshold on ``obs_cal``."""
        from sklearn.covariance import LedoitWolf

        if state is None:
            raise ValueError("GaussianUnknown.fit: state (the known state of every fit block) is required")
        X = head_inputs(obs_fit, self.keys)
        self.mean, self.scale = X.mean(axis=0), np.maximum(X.std(axis=0), 1e-9)
        Z, st = (X - self.mean) / self.scale, np.asarray(state)
        groups = [Z[st == s] for s in np.unique(st) if (st == s).sum() > Z.shape[1] // 4 + 2]
        if not groups:
            raise ValueError(f"GaussianUnknown.fit: {len(Z)} blocks; need more than {Z.shape[1] // 4 + 2} per state")
        self.centres = np.stack([g.mean(axis=0) for g in groups])
        self.precisions = np.stack([LedoitWolf().fit(g).precision_ for g in groups])
        self.bank = self.centres
        self.threshold = float(np.quantile(self.score(obs_cal), 1 - self.false_unknown_rate))
        return self

    def score(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Smallest squared Mahalanobis distance over the known states, shape (n,)."""
        Z = self._std(obs)
        return np.min([np.einsum("ij,jk,ik->i", Z - m, P, Z - m) for m, P in zip(
            self.centres, self.precisions, strict=True)], axis=0)

    def state(self) -> dict[str, Any]:
        return {**super().state(), "centres": self.centres, "precisions": self.precisions}

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> GaussianUnknown:
        h = cls(tuple(str(k) for k in s["keys"]), int(s["k"]), float(s["rate"]))
        h.mean, h.scale, h.centres, h.precisions = (np.asarray(s[k], float) for k in (
            "mean", "scale", "centres", "precisions"))
        h.bank, h.threshold = h.centres, float(s["threshold"])
        return h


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
    """

    kind = "severity_ensemble"

    def __init__(self, keys: tuple[str, ...], n_members: int = 3, seed: int = 0, coverage: float = 0.9) -> None:
        self.keys, self.n_members, self.seed, self.coverage = tuple(keys), int(n_members), int(seed), float(coverage)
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
                random_state=self.seed + m)).fit(X[sel], severity[sel]) for m in range(self.n_members)])
        self.q = _calibrate(self, obs_cal, state_cal, severity_cal, self.coverage)
        return self

    def point(self, obs: dict[str, np.ndarray], fault: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ensemble mean and spread ``std + sigma0`` of blocks diagnosed ``fault`` (1-3)."""
        X = head_inputs(obs, self.keys)
        est, scale = np.full(len(X), np.nan), np.ones(len(X))
        for f in range(1, N_FAULTS + 1):
            sel = fault == f
            if sel.any():
                P = np.clip(np.stack([m.predict(X[sel]) for m in self.models[f - 1]]), 0.0, 1.0)
                est[sel], scale[sel] = P.mean(axis=0), P.std(axis=0) + self.sigma0
        return est, scale

    def state(self) -> dict[str, Any]:
        from agents.sk_models import encode_model

        return {"kind": self.kind, "keys": list(self.keys), "n_members": self.n_members, "seed": self.seed,
                "coverage": self.coverage, "sigma0": self.sigma0, "q": self.q,
                "models": [[encode_model(m) for m in ms] for ms in self.models]}

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> EnsembleSeverity:
        from agents.sk_models import decode_model

        h = cls(tuple(str(k) for k in s["keys"]), int(s["n_members"]), int(s["seed"]), float(s["coverage"]))
        h.sigma0, h.q = float(s["sigma0"]), np.asarray(s["q"], float)
        h.models = [[decode_model(m) for m in ms] for ms in s["models"]]
        return h


class OwnUnknown:
    """``unknown`` score of the detector itself (its ``unknown_distance``: the bank's smallest
    residual, the nearest class mean, the paper's confidence regions), with a threshold at a
    stated false-unknown rate on held-out known blocks (as :class:`UnknownHead`).

    Parameters
    ----------
    agent : Agent
        A fitted detector with ``unknown_distance(obs) -> (n,)``.
    keys : tuple of str
        The entries it reads (for the leave-one-out refit, which uses :class:`UnknownHead`).
    false_unknown_rate : float
    """

    kind = "unknown_own"

    def __init__(self, agent: Any, keys: tuple[str, ...], false_unknown_rate: float = 0.02) -> None:
        self.agent, self.keys, self.false_unknown_rate = agent, tuple(keys), float(false_unknown_rate)
        self.threshold = float("nan")

    def fit(self, obs_fit: dict[str, np.ndarray], obs_cal: dict[str, np.ndarray]) -> OwnUnknown:
        """Threshold on ``obs_cal`` (``obs_fit`` is unused: the detector is fitted already)."""
        self.threshold = float(np.quantile(self.score(obs_cal), 1 - self.false_unknown_rate))
        return self

    def score(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(self.agent.unknown_distance(obs), float)

    def state(self) -> dict[str, Any]:
        return {"kind": self.kind, "keys": list(self.keys), "rate": self.false_unknown_rate,
                "threshold": self.threshold}

    @classmethod
    def from_state(cls, s: dict[str, Any], agent: Any = None) -> OwnUnknown:
        h = cls(agent, tuple(str(k) for k in s["keys"]), float(s["rate"]))
        h.threshold = float(s["threshold"])
        return h


HEADS: dict[str, Any] = {c.kind: c for c in (UnknownHead, GaussianUnknown, OwnUnknown, BankSeverity, EnsembleSeverity)}


def head_from_state(s: dict[str, Any], agent: Any = None) -> Any:
    """A head from its :meth:`state` (after :func:`agents.agent_file.unpack`); ``agent``: the
    detector an :class:`OwnUnknown` head scores with."""
    kind = str(s.get("kind"))
    if kind not in HEADS:
        raise ValueError(f"head kind {kind!r}: unknown; known kinds {sorted(HEADS)}")
    return OwnUnknown.from_state(s, agent) if kind == OwnUnknown.kind else HEADS[kind].from_state(s)
