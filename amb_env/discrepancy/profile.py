"""Candidate effects screened with the calibration profiled out (variable projection).

An effect that the tolerances can partly mimic (a sensor offset, an eddy-current lag, the
second effect of a pair) cannot be judged on the calibrated model with the calibration
held: the calibration has already absorbed the part of its signature that the tolerance
directions can make, so the effect added on top over-corrects, and the share it explains
looks small. Each candidate is therefore fitted with the calibration directions (and the
effects named so far) **re-fitted at every trial value** of its parameters, linearised:
with the stacked residual ``v(x) = [sqrt 2 Re z, sqrt 2 Im z, t]`` of the candidate at its
parameters ``x`` (data rows, then the prior rows of the normalised coordinates ``t``) and
the Jacobian ``M = [J B, J_e; B, 0]`` of the current model in the determined calibration
directions ``B`` (``J`` the calibration's data Jacobian at its estimate) and in the named
effects' coordinates (``J_e``, forward differences), the profiled objective is

    Phi_p(x) = | (I - Q Q^T) v(x) |^2,     Q = orth(M),

the minimum over the calibration and the named effects of the linearised MAP objective
``2 sum |z|^2 + |t|^2``: one model evaluation per trial ``x``, no extra Jacobian. The
candidates are ranked by ``BIC_p = Phi_p + n_eff ln(n)``; the best are then re-fitted
jointly without linearisation (:func:`amb_env.discrepancy.naming.joint_fit`), which decides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from amb_env.discrepancy.calibrate import Calibration, _stack
from amb_env.discrepancy.fit import (
    _discrete_candidates,
    _fixed,
    current_start,
    grid_starts,
    housing_starts,
    to_phys,
    to_unit,
    widened,
)
from amb_env.model.effects import Effect
from amb_env.model.rigs import RigParams

FD_NAMED = 2e-3  # forward-difference step of a named effect's [0, 1] coordinate
N_LOCAL = 2  # starts refined by least squares (effects of two or more parameters)


@dataclass
class Candidate:
    """A screened effect: values at its profiled optimum, profiled objective and BIC."""

    effect: Effect
    values: dict[str, float]
    phi: float
    bic: float


class Profile:
    """The current model's linearised calibration (and named effects) to project out.

    Parameters
    ----------
    cal : Calibration
        Calibration (problem, determined directions ``basis``, data Jacobian ``jac``).
    t : ndarray
        Current normalised calibration coordinates.
    named : list of (Effect, dict)
        Effects named so far with their values; their continuous coordinates are profiled too.
    jac : ndarray, optional
        Data Jacobian in ``t`` near ``t`` (default the calibration's at its estimate).
    """

    def __init__(self, cal: Calibration, t: np.ndarray, named: list[tuple[Effect, dict[str, float]]],
                 jac: np.ndarray | None = None) -> None:
        self.cal, self.t, self.named = cal, t, named
        self.jac = cal.jac if jac is None else jac
        B = cal.basis
        cols = [np.vstack([self.jac @ B, B])]
        r0 = self.stacked_data([])
        self.slots = [(k, p) for k, (e, _) in enumerate(named) if e.snap_fn is None for p in e.parameters if p.fitted]
        for k, p in self.slots:
            x = float(np.clip(to_unit(p, named[k][1][p.name]), 0.0, 1.0))
            h = FD_NAMED if x + FD_NAMED <= 1.0 else -FD_NAMED
            moved = [(e, dict(v)) for e, v in named]
            moved[k][1][p.name] = to_phys(p, x + h)
            col = (self._data(moved, []) - r0) / h
            cols.append(np.concatenate([col, np.zeros(t.size)])[:, None])
        self.n = int(r0.size)
        self.m = np.hstack(cols)
        self.q = np.linalg.qr(self.m)[0]

    def _data(self, named: list[tuple[Effect, dict[str, float]]], extra: list[tuple[Effect, dict[str, float]]]
              ) -> np.ndarray:
        def apply(p: RigParams) -> RigParams:
            for e, v in [*named, *extra]:
                p = e.apply_fn(p, v)
            return p
        return _stack(self.cal.problem.z(self.t, apply))

    def stacked_data(self, extra: list[tuple[Effect, dict[str, float]]]) -> np.ndarray:
        """Data rows of the current model with ``extra`` effects added."""
        return self._data(self.named, extra)

    def residual(self, effect: Effect, values: dict[str, float]) -> np.ndarray:
        """Projected residual ``(I - Q Q^T) v`` of the current model plus ``effect``."""
        try:
            v = np.concatenate([self.stacked_data([(effect, values)]), self.t])
        except ValueError:  # a value a component refuses, or an unstable loop
            return np.full(self.n + self.t.size, 1e6)
        return v - self.q @ (self.q.T @ v)

    def shift(self, effect: Effect, values: dict[str, float]) -> tuple[np.ndarray, list[dict[str, float]]]:
        """The linearised optimum of the profiled parameters with ``effect`` at ``values``:
        ``t`` and the named effects' values (a start for the joint fit, one evaluation)."""
        v = np.concatenate([self.stacked_data([(effect, values)]), self.t])
        a = np.linalg.lstsq(self.m, -v, rcond=None)[0]
        d = self.cal.basis.shape[1]
        named = [dict(vals) for _, vals in self.named]
        for (k, p), da in zip(self.slots, a[d:], strict=True):
            named[k][p.name] = to_phys(p, float(np.clip(to_unit(p, named[k][p.name]) + da, 0.0, 1.0)))
        return self.t + self.cal.basis @ a[:d], named

    def phi(self, effect: Effect, values: dict[str, float]) -> float:
        """Profiled objective of the current model plus ``effect`` at ``values``."""
        r = self.residual(effect, values)
        return float(r @ r)


def _values(effect: Effect, free: list, x: np.ndarray) -> dict[str, float]:
    return {**_fixed(effect), **{p.name: to_phys(p, float(v)) for p, v in zip(free, x, strict=True)}}


@dataclass
class Coarse:
    """The coarse stage of a candidate: its starts ranked by the profiled objective."""

    prof: Profile
    effect: Effect
    free: list
    starts: list[np.ndarray]
    phi: float
    bic: float
    done: Candidate | None = None


def coarse(prof: Profile, effect: Effect, params: RigParams, z_res: np.ndarray) -> Coarse:
    """Evaluate ``effect``'s starts on the profiled objective (one evaluation each).

    ``params`` is the current model (calibrated unit and named effects), whose values
    widen the effect's range and give its start; ``z_res`` its residual (housing starts).
    A discrete effect (sensor nodes) is enumerated, so it is finished here.
    """
    effect = widened(effect, params)
    free = [p for p in effect.parameters if p.fitted]
    n_log = math.log(prof.n)
    if effect.snap_fn is not None:  # enumerated, without the present value (no change)
        options = [v for v in _discrete_candidates(effect, params) if v != effect.current(params)]
        phi, vals = min(((prof.phi(effect, v), v) for v in options), key=lambda c: c[0])
        cand = Candidate(effect, vals, phi, phi + len(free) * n_log)
        return Coarse(prof, effect, free, [], phi, cand.bic, cand)
    obs = prof.cal.problem.ev.obs
    starts = (housing_starts(obs, z_res, params, free, effect.current(params))
              if effect.name == "housing_mode" else [])
    starts = current_start(effect, params, free) + (starts or grid_starts(free))
    costs = [prof.phi(effect, _values(effect, free, x)) for x in starts]
    order = np.argsort(costs)
    phi = float(costs[order[0]])
    return Coarse(prof, effect, free, [starts[i] for i in order], phi, phi + len(free) * n_log)


def refine(c: Coarse) -> Candidate:
    """Bounded local search of a coarse candidate on its profiled objective: a bounded
    scalar search around the best start for one parameter (robust to kinks, e.g. a
    whole-sample switch), least squares from the best :data:`N_LOCAL` starts for more."""
    if c.done is not None:
        return c.done
    prof, effect, free = c.prof, c.effect, c.free
    x, phi = c.starts[0], c.phi
    if len(free) == 1:
        x0 = float(x[0])
        opt = minimize_scalar(lambda v: prof.phi(effect, _values(effect, free, np.array([v]))),
                              bounds=(max(0.0, x0 - 1 / 6), min(1.0, x0 + 1 / 6)), method="bounded",
                              options={"xatol": 2e-3})
        if float(opt.fun) < phi:
            x, phi = np.array([opt.x]), float(opt.fun)
    else:
        for start in c.starts[:N_LOCAL]:
            res = least_squares(lambda xx: prof.residual(effect, _values(effect, free, xx)), start,
                                bounds=(0.0, 1.0), diff_step=1e-3, max_nfev=10, x_scale=0.05, xtol=1e-4, ftol=1e-4)
            if 2.0 * res.cost < phi:
                x, phi = res.x, 2.0 * float(res.cost)
    return Candidate(effect, _values(effect, free, x), phi, phi + len(free) * math.log(prof.n))


__all__ = ["Candidate", "Coarse", "Profile", "coarse", "refine"]
