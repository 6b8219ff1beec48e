"""Unknown scores on top of a fitted detector: how far a block is from every known state.

Split from :mod:`agents.heads` (the severity heads): the scores here say whether a diagnosis
can be trusted, the heads there say how far a fault has gone. Each score's threshold is the
``1 - false_unknown_rate`` quantile of the scores of held-out known training blocks, so
``score > threshold`` flags ``unknown`` at that stated false-unknown rate.

:class:`UnknownHead`
    Mean Euclidean distance of a block's standardised features to its ``k`` nearest
    stationary training blocks of the known states (reference and the menu faults at every
    training severity, speed, unit, flow and temperature). A nearest-neighbour distance,
    not a Gaussian per class, because a known state is a curved, multi-modal set in
    feature space (a fault at ten severities, five speeds, a fleet of units).
:class:`GaussianUnknown`
    The smallest squared Mahalanobis distance to one Gaussian per known state.
:class:`OwnUnknown`
    The detector's own distance (``unknown_distance``).

:data:`HEADS` and :func:`head_from_state` restore every head kind, severity heads included.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.heads import BankSeverity, EnsembleSeverity, head_inputs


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


class ManifoldUnknown(UnknownHead):
    """``unknown`` score: the smallest squared Mahalanobis distance to a known state's severity curve.

    A menu fault is not a blob but a one-parameter family: its features move along a curve
    as the severity grows, and they shift with the shaft speed (which a monitor measures:
    the bank's harmonic fit uses it). Per known state ``c`` the mean is a polynomial in
    severity ``s`` and speed ``v = (n - 2500 rpm) / 500 rpm``, fitted by least squares on the
    standardised features of its training blocks,

    * reference: ``mu_0(v) = b_0 + b_1 v + b_2 v^2``;
    * fault: ``mu_c(s, v) = b_0 + b_1 s + b_2 s^2 + b_3 v + b_4 v^2 + b_5 s v``,

    and the residual scatter (unit tolerances or what the commissioning baseline leaves of
    them, flow, temperature, noise) is each state's own covariance ``C_c``, shrunk by
    Ledoit-Wolf (``pooled=True``: one covariance over the states, ridge ``RIDGE tr(C) / d``;
    measured worse on rig A, the dry-run residuals are far wider than the others). The score
    of a block at speed ``v`` is ``min_c min_s (x - mu_c(s, v))^T C_c^-1 (x - mu_c(s, v))`` over the states and over
    :data:`SEVERITY_SEARCH` for the faults: distance to the nearest known state *at its
    best-fitting severity*, so a severe known fault is not an outlier of a Gaussian that
    mixes all its severities. Threshold as :class:`UnknownHead`.

    Observations carry the speed as ``obs["speed_rpm"]`` [rpm] next to ``keys``.
    """

    kind = "unknown_manifold"

    def __init__(self, keys: tuple[str, ...], k: int = 5, false_unknown_rate: float = 0.02,
                 pooled: bool = False) -> None:
        super().__init__(keys, k, false_unknown_rate)
        self.pooled = bool(pooled)
    #: Severities searched for the fault curves [-] (the fault grid's range, 0.05 steps).
    SEVERITY_SEARCH = np.round(np.arange(0.1, 1.0001, 0.05), 6)
    RIDGE = 1e-3

    @staticmethod
    def _basis(s: np.ndarray | float, v: np.ndarray, fault: bool) -> np.ndarray:
        v = np.asarray(v, float)
        if not fault:
            return np.stack([np.ones_like(v), v, v**2], axis=-1)
        s = np.broadcast_to(np.asarray(s, float), v.shape)
        return np.stack([np.ones_like(v), s, s**2, v, v**2, s * v], axis=-1)

    @staticmethod
    def _speed(obs: dict[str, np.ndarray]) -> np.ndarray:
        if "speed_rpm" not in obs:
            raise ValueError("ManifoldUnknown: obs has no 'speed_rpm' entry (the measured shaft speed [rpm] of "
                             "every block); add it next to the feature keys")
        return (np.asarray(obs["speed_rpm"], float).reshape(-1) - 2500.0) / 500.0

    def fit(self, obs_fit: dict[str, np.ndarray], obs_cal: dict[str, np.ndarray] | None,
            state: np.ndarray | None = None, severity: np.ndarray | None = None) -> ManifoldUnknown:
        """Fit on known blocks ``obs_fit`` of ``state`` (0 reference, 1-3 faults) at ``severity``,
        threshold on ``obs_cal`` (``None``: no threshold, NaN; the caller sets one)."""
        if state is None or severity is None:
            raise ValueError("ManifoldUnknown.fit: state and severity of every fit block are required")
        X = head_inputs(obs_fit, self.keys)
        v, st, sev = self._speed(obs_fit), np.asarray(state), np.asarray(severity, float)
        self.mean, self.scale = X.mean(axis=0), np.maximum(X.std(axis=0), 1e-9)
        Z = (X - self.mean) / self.scale
        self.states = np.unique(st)
        coefs, resid = [], []
        for c in self.states:
            m = st == c
            B = self._basis(sev[m], v[m], c != 0)
            if m.sum() < B.shape[1] + 2:
                raise ValueError(f"ManifoldUnknown.fit: {int(m.sum())} blocks of state {int(c)}; need at least "
                                 f"{B.shape[1] + 2}")
            coef = np.linalg.lstsq(B, Z[m], rcond=None)[0]
            coefs.append(np.pad(coef, ((0, 6 - len(coef)), (0, 0))))
            resid.append(Z[m] - B @ coef)
        if self.pooled:
            R = np.concatenate(resid)
            C = np.cov(R.T) + self.RIDGE * np.trace(np.cov(R.T)) / R.shape[1] * np.eye(R.shape[1])
            P = np.repeat(np.linalg.inv(C)[None], len(self.states), axis=0)
        else:
            from sklearn.covariance import LedoitWolf

            P = np.stack([LedoitWolf(assume_centered=True).fit(r).precision_ for r in resid])
        self.coefs, self.precision = np.stack(coefs), P
        self.bank = self.coefs
        if obs_cal is not None:
            self.threshold = float(np.quantile(self.score(obs_cal), 1 - self.false_unknown_rate))
        return self

    def distances(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Per state ``(d2 (n_states, n), best severity (n_states, n))`` (reference: severity 0)."""
        Z, v = self._std(obs), self._speed(obs)
        d2 = np.empty((len(self.states), len(Z)))
        best = np.zeros_like(d2)
        for j, c in enumerate(self.states):
            grid = self.SEVERITY_SEARCH if c != 0 else np.zeros(1)
            D = np.stack([Z - self._basis(s, v, c != 0) @ self.coefs[j][: 6 if c != 0 else 3] for s in grid])
            q = np.einsum("gni,ij,gnj->gn", D, self.precision[j], D)
            k = np.argmin(q, axis=0)
            d2[j], best[j] = q[k, np.arange(len(Z))], grid[k]
        return d2, best

    def score(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Smallest squared Mahalanobis distance over the known states and severities, shape (n,)."""
        return self.distances(obs)[0].min(axis=0)

    def state(self) -> dict[str, Any]:
        return {**super().state(), "states": self.states, "coefs": self.coefs, "precision": self.precision,
                "pooled": self.pooled}

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> ManifoldUnknown:
        h = cls(tuple(str(k) for k in s["keys"]), int(s["k"]), float(s["rate"]), bool(s["pooled"]))
        h.mean, h.scale, h.coefs, h.precision = (np.asarray(s[k], float) for k in (
            "mean", "scale", "coefs", "precision"))
        h.states = np.asarray(s["states"], np.int64)
        h.bank, h.threshold = h.coefs, float(s["threshold"])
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


HEADS: dict[str, Any] = {c.kind: c for c in (UnknownHead, GaussianUnknown, ManifoldUnknown, OwnUnknown,
                                                 BankSeverity, EnsembleSeverity)}


def head_from_state(s: dict[str, Any], agent: Any = None) -> Any:
    """A head from its :meth:`state` (after :func:`agents.agent_file.unpack`); ``agent``: the
    detector an :class:`OwnUnknown` head scores with."""
    kind = str(s.get("kind"))
    if kind not in HEADS:
        raise ValueError(f"head kind {kind!r}: unknown; known kinds {sorted(HEADS)}")
    return OwnUnknown.from_state(s, agent) if kind == OwnUnknown.kind else HEADS[kind].from_state(s)
