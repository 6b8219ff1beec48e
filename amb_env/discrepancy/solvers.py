"""Least-squares iteration shared by the calibration and the joint effect fits."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

MAX_STEP = 8.0  # longest Gauss-Newton step [prior standard deviations; effect coordinates: their range]


def chord_fit(resid: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, jac: np.ndarray,
              lo: np.ndarray | None = None, hi: np.ndarray | None = None,
              n_iter: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton with a fixed Jacobian (chord method), for nearly linear problems.

    The deviations of a unit are a few prior standard deviations, over which the responses
    are close to linear, so the Jacobian of the start is reused. A step that does not lower
    ``|r|^2`` (or gives parameters a component refuses) is retried with Levenberg-Marquardt
    damping, raised tenfold per failure (three times at most, then the iteration stops); a
    step is at most :data:`MAX_STEP` long.

    Parameters
    ----------
    resid : callable
        Stacked residual ``r(x)`` (data and prior rows).
    x0 : ndarray
        Start.
    jac : ndarray
        ``dr/dx`` at (or near) ``x0``.
    lo, hi : ndarray, optional
        Bounds of ``x`` (steps are clipped into them).
    n_iter : int
        Most iterations (one residual evaluation each, plus halvings).

    Returns
    -------
    x, r : ndarray
        Solution and its residual.
    """
    x, r = x0.copy(), resid(x0)
    cost = float(r @ r)
    n = jac.shape[1]
    mu, mu0 = 0.0, 1e-3 * float(np.sum(jac**2)) / max(n, 1)
    for _ in range(n_iter):
        for _try in range(4):  # Levenberg-Marquardt: a failed step raises the damping
            aug = np.concatenate([jac, math.sqrt(mu) * np.eye(n)]) if mu > 0 else jac
            step = -np.linalg.lstsq(aug, np.concatenate([r, np.zeros(n)]) if mu > 0 else r, rcond=None)[0]
            norm = float(np.linalg.norm(step))
            if norm > MAX_STEP:  # the linearisation holds over a few prior sd at most
                step *= MAX_STEP / norm
            xn = x + step if lo is None or hi is None else np.clip(x + step, lo, hi)
            try:
                rn = resid(xn)
            except ValueError:  # a value a component refuses (a negative gap) or an unstable loop
                rn = np.full_like(r, np.inf)
            cn = float(rn @ rn)
            if cn < cost:
                mu = mu / 10.0 if mu > mu0 else 0.0
                break
            mu = max(10.0 * mu, mu0)
        else:
            return x, r
        converged = cost - cn < 1e-3 * max(1.0, cn)
        x, r, cost = xn, rn, cn
        if converged:
            break
    return x, r
