"""Naming on top of calibration: an effect is named only if the data need it.

After :func:`~amb_env.discrepancy.calibrate.calibrate`, forward selection over the
catalog. At each step every candidate effect is screened with the calibration (and the
effects named so far) **profiled out** (:mod:`.profile`: the linearised calibration is
re-fitted at every trial value of the effect's parameters, so an effect that the
tolerances can partly mimic is judged on what they cannot make); before the first name,
at every whole-sample delay of the table and from two linearisation points
(:func:`_delay_candidates`). The best :data:`N_REFINE` screens are refined, the best
:data:`N_JOINT` re-fitted **jointly** and without linearisation with the calibration
directions and the earlier effects (:func:`joint_fit`, Gauss-Newton with the prior rows of
the calibration), and the whole-sample delay is re-chosen with them. The best candidate is
named only if both hold:

* **evidence**: ``BIC = Phi + n_eff ln(n)`` (``Phi = 2 sum |z|^2 + |t|^2``, the MAP objective
  of the calibration; ``n_eff`` the effects' fitted parameters; ``n = 2 K C`` real
  observations) falls by more than :data:`~amb_env.discrepancy.fit.DELTA_BIC_MIN` (10,
  "very strong" on the Kass-Raftery scale) against the current model;
* **share**: it removes at least :data:`SHARE_MIN` of the excess gap left before the step,
  ``(gap_prev - gap_new) / (gap_prev - 1) >= 0.5`` (the gap is the normalised chi^2, 1 for
  noise). A catalog effect that only nibbles at an out-of-catalog discrepancy (a few %)
  is not named, however many observations make its BIC gain large.

Selection stops when the residual is consistent with noise
(:func:`~amb_env.discrepancy.locate.consistent`), no candidate qualifies, or after
``max_effects``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from amb_env.discrepancy import locate
from amb_env.discrepancy.calibrate import (
    FD_STEP,
    Calibration,
    _stack,
    chord_fit,
    delay_options,
    delay_prior,
    objective,
    subspace_covariance,
)
from amb_env.discrepancy.fit import DELTA_BIC_MIN, Evaluator, to_phys, to_unit
from amb_env.discrepancy.locate import consistent
from amb_env.discrepancy.profile import Coarse, Profile, coarse, refine
from amb_env.model.effects import Effect
from amb_env.model.rigs import RigParams

_LOG = logging.getLogger(__name__)
SHARE_MIN = 0.5  # a named effect removes at least half of the excess gap left before its step
N_REFINE = 5  # coarse screens (effect, delay, linearisation point) refined per step
N_JOINT = N_REFINE  # distinct effects among the refined screens, all re-fitted jointly per step
FD_EFFECT = 2e-3  # forward-difference step of an effect's normalised coordinate


@dataclass
class Named:
    """One named effect: (widened) catalog effect, values, 95 % intervals, BIC gain, share."""

    effect: Effect
    values: dict[str, float]
    ci95: dict[str, list[float]]
    delta_bic: float = 0.0
    share: float = 0.0


@dataclass
class State:
    """The current model: calibration coordinates, named effects, residual, BIC."""

    t: np.ndarray
    named: list[Named]
    z: np.ndarray
    bic: float
    cov_t: np.ndarray | None = None
    delay_samples: int = 1

    @property
    def gap(self) -> float:
        return locate.gap(self.z)


def _free(e: Effect) -> list:
    return [p for p in e.parameters if p.fitted] if e.snap_fn is None else []


def _apply(named: list[Named], values: list[dict[str, float]]):
    def extra(p: RigParams) -> RigParams:
        for n, v in zip(named, values, strict=True):
            p = n.effect.apply_fn(p, v)
        return p
    return extra


def _jacobian(resid, x: np.ndarray, d: int, hi: np.ndarray, t_cols: np.ndarray | None = None) -> np.ndarray:
    """Forward-difference Jacobian of ``resid`` at ``x``: calibration directions (step
    :data:`~amb_env.discrepancy.calibrate.FD_STEP`; or ``t_cols`` if given), then effect
    coordinates (:data:`FD_EFFECT`, backwards at the upper bound)."""
    r0 = resid(x)
    cols = [] if t_cols is None else list(t_cols.T)
    for j in range(0 if t_cols is None else d, x.size):
        h = FD_STEP if j < d else (FD_EFFECT if x[j] + FD_EFFECT <= hi[j] else -FD_EFFECT)
        xx = x.copy()
        xx[j] += h
        try:
            cols.append((resid(xx) - r0) / h)
        except ValueError:  # a value a component refuses (a seal clearance <= 0): the other side
            xx[j] -= 2 * h
            cols.append((r0 - resid(xx)) / h)
    return np.stack(cols, axis=1)


def joint_fit(cal: Calibration, t0: np.ndarray, named: list[Named], n_iter: int = 4, n_outer: int = 4,
              jac_t: np.ndarray | None = None) -> State:
    """Joint MAP fit of the calibration directions and the named effects' parameters.

    Parameters
    ----------
    cal : Calibration
        The calibration (problem, determined directions, Jacobian at its estimate).
    t0 : ndarray
        Start of the normalised calibration coordinates.
    named : list of Named
        Effects (in order) with their start values; continuous parameters are refined in
        their [0, 1] coordinates, discrete ones (snapped, e.g. sensor nodes) held.
    n_iter : int
        Chord iterations per pass (:func:`~amb_env.discrepancy.calibrate.chord_fit`).
    n_outer : int
        Most passes, each with a new forward-difference Jacobian (Gauss-Newton); they stop
        when a pass lowers the cost by less than 0.1 %.
    jac_t : ndarray, optional
        Data Jacobian in ``t`` for the first pass's calibration columns (default the
        calibration's at its estimate; a screen linearised elsewhere passes its own).

    Returns
    -------
    State
        With the effects' values and 95 % intervals, the residual, the BIC and the
        posterior covariance of ``t`` (the effects marginalised).
    """
    prob, B = cal.problem, cal.basis
    slots = [(k, p) for k, n in enumerate(named) for p in _free(n.effect)]
    base_vals = [dict(n.values) for n in named]

    def unpack(x: np.ndarray) -> tuple[np.ndarray, list[dict[str, float]]]:
        vals = [dict(v) for v in base_vals]
        for (k, p), xi in zip(slots, x[B.shape[1]:], strict=True):
            vals[k][p.name] = to_phys(p, float(xi))
        return t0 + B @ x[:B.shape[1]], vals

    def resid(x: np.ndarray) -> np.ndarray:
        t, vals = unpack(x)
        return np.concatenate([_stack(prob.z(t, _apply(named, vals))), t])

    xe0 = np.array([np.clip(to_unit(p, base_vals[k][p.name]), 0.0, 1.0) for k, p in slots])
    x = np.concatenate([np.zeros(B.shape[1]), xe0])
    lo = np.concatenate([np.full(B.shape[1], -np.inf), np.zeros(len(slots))])
    hi = np.concatenate([np.full(B.shape[1], np.inf), np.ones(len(slots))])
    try:
        resid(x)
    except ValueError:  # a start a component refuses (a linearised start far out): this trial loses
        return State(t0, [Named(n.effect, dict(n.values), {}, n.delta_bic, n.share) for n in named], prob.z(cal.t),
                     math.inf, None)
    chord = np.concatenate([(cal.jac if jac_t is None else jac_t) @ B, B], axis=0)  # the first pass's t columns
    cost = math.inf
    for outer in range(n_outer):  # Gauss-Newton: the Jacobian at the start of each pass
        jac = _jacobian(resid, x, B.shape[1], hi, chord if outer == 0 else None)
        x, r = chord_fit(resid, x, jac, lo, hi, n_iter)
        new_cost = float(r @ r)
        if outer > 0 and cost - new_cost < 1e-3 * new_cost:
            break
        cost = new_cost
    n_data = cal.jac.shape[0]
    j_e = jac[:n_data, B.shape[1]:]  # d (data rows) / d e
    t, vals = unpack(x)
    z = prob.z(t, _apply(named, vals))
    n_par = len(slots) + sum(len([p for p in n.effect.parameters if p.fitted]) for n in named
                             if n.effect.snap_fn is not None)
    bic = objective(z, t) + n_par * math.log(2 * z.size)
    # error covariance of all t and the effects' coordinates (t fitted along B only)
    cov = subspace_covariance(cal.jac, B, j_e, max(1.0, float(np.mean(np.abs(z) ** 2))))
    out = []
    for k, n in enumerate(named):
        ci = {name: [v, v] for name, v in vals[k].items()} if n.effect.snap_fn is not None else {}
        for j, (kk, p) in enumerate(slots):
            if kk == k:
                sd = math.sqrt(max(cov[t0.size + j, t0.size + j], 0.0))
                xj = float(x[B.shape[1] + j])
                lo_, hi_ = np.clip([xj - 1.96 * sd, xj + 1.96 * sd], -2.0, 3.0)
                ci[p.name] = [float(to_phys(p, lo_)), float(to_phys(p, hi_))]
        out.append(Named(n.effect, vals[k], ci, n.delta_bic, n.share))
    return State(t, out, z, bic, cov[:t0.size, :t0.size])


def _coarse(cal: Calibration, st: State, names: list[str], effects: dict[str, Effect],
            jac: np.ndarray | None = None) -> list[Coarse]:
    """Coarse stage of every effect in ``names`` on the current model (:mod:`.profile`:
    each fitted with the calibration and the named effects re-fitted, linearised with
    ``jac`` at ``st.t``)."""
    params = _apply(st.named, [n.values for n in st.named])(cal.problem.model(st.t)[0])
    prof = Profile(cal, st.t, [(n.effect, n.values) for n in st.named], jac)
    return [coarse(prof, effects[n], params, st.z) for n in names]


def name_effects(ev: Evaluator, cal: Calibration, effects: dict[str, Effect], max_effects: int = 2) -> State:
    """Forward selection of catalog effects on top of ``cal`` (see the module docstring).

    Parameters
    ----------
    ev : Evaluator
        The record's observation and evaluation.
    cal : Calibration
        The calibration of the unit.
    effects : dict
        Candidate effects by name.
    max_effects : int
        Most effects named.

    Returns
    -------
    State
        The final model: ``named`` holds only the effects that passed both criteria.
    """
    prob = cal.problem
    st = State(cal.t, [], cal.z, cal.phi + delay_prior(prob), cal.cov, prob.delay_samples)
    while len(st.named) < max_effects and not consistent(st.z):
        names = [n for n in effects if n not in {x.effect.name for x in st.named}]
        if not names:
            break
        cands = _delay_candidates(cal, st, names, effects)
        # each candidate's joint fit (from two starts), then its whole-sample delay re-chosen with it
        trials = [(_redelay(cal, tr), d, start) for c, d, t0, named, jac in cands
                  for tr, start in _two_starts(cal, named, c, d, t0, jac)]
        best, d0, t0 = min(trials, key=lambda s: s[0].bic)
        st = _null(cal, st, d0, t0)
        prob.delay_samples = best.delay_samples
        gain = st.bic - best.bic
        share = (st.gap - best.gap) / (st.gap - 1.0) if st.gap > 1.0 else math.inf
        _LOG.debug("step %d: best %s (delay %d) gain %.1f share %.3f gap %.3f -> %.3f; others %s", len(st.named),
                   best.named[-1].effect.name, best.delay_samples, gain, share, st.gap, best.gap,
                   [(t.named[-1].effect.name, round(st.bic - t.bic, 1)) for t, _, _ in trials])
        if gain <= DELTA_BIC_MIN or share < SHARE_MIN:
            break
        best.named[-1].delta_bic, best.named[-1].share = float(gain), float(min(share, 1e6))
        st = best
    prob.delay_samples = st.delay_samples
    if st.named:
        st.cov_t = laplace(cal, st)
    return st


def _null(cal: Calibration, st: State, delay: int, t0: np.ndarray) -> State:
    """The current model re-fitted from the best candidate's start (``delay``, ``t0``), kept
    if it fits better: a candidate is credited only with what it adds, not with a better
    optimum of the calibration and the named effects that its start happened to reach
    (without this, a sensor offset at its present value, i.e. no change, was once named)."""
    prob = cal.problem
    cur = prob.delay_samples
    prob.delay_samples = delay
    try:
        alt = _with_prior(prob, joint_fit(cal, t0, st.named))
    finally:
        prob.delay_samples = cur
    alt = _redelay(cal, alt)
    return alt if alt.bic < st.bic else st


def laplace(cal: Calibration, st: State) -> np.ndarray:
    """Laplace covariance of all ``t`` at the final model (effects' coordinates marginalised).

    The joint fits reuse the calibration's Jacobian for ``t``, taken without the effects;
    an effect changes the sensitivities (an eddy lag the bearing force path), so the
    intervals are taken from a forward-difference Jacobian at the final estimate, as the
    error covariance of the subspace fit (:func:`~.calibrate.subspace_covariance`: the
    calibration fitted along its determined directions, the effects' coordinates free),
    inflated by the gap when it exceeds 1.
    """
    prob = cal.problem
    slots = [(k, p) for k, n in enumerate(st.named) for p in _free(n.effect)]
    vals = [dict(n.values) for n in st.named]
    r0 = _stack(st.z)
    cols = []
    for i in range(st.t.size):
        t = st.t.copy()
        t[i] += FD_STEP
        cols.append((_stack(prob.z(t, _apply(st.named, vals))) - r0) / FD_STEP)
    for k, p in slots:
        x = to_unit(p, vals[k][p.name])
        h = FD_EFFECT if x + FD_EFFECT <= 1.0 else -FD_EFFECT
        moved = [dict(v) for v in vals]
        moved[k][p.name] = to_phys(p, x + h)
        cols.append((_stack(prob.z(st.t, _apply(st.named, moved))) - r0) / h)
    J = np.stack(cols, axis=1)
    infl = max(1.0, float(np.mean(np.abs(st.z) ** 2)))
    return subspace_covariance(J[:, :st.t.size], cal.basis, J[:, st.t.size:], infl)[:st.t.size, :st.t.size]


def _delay_candidates(cal: Calibration, st: State, names: list[str],
                      effects: dict[str, Effect]) -> list[tuple[Named, int, np.ndarray, list[Named], np.ndarray]]:
    """The best :data:`N_JOINT` candidates over all screens, with the delay they were
    screened at and the joint fit's start: ``t`` and the named effects at the linearised
    optimum of their screen (:meth:`~.profile.Profile.shift`).

    Every effect is screened at every whole-sample delay of the table, since a lag (an
    eddy-current corner, an amplifier corner, an extra delay) trades against one sample,
    which the calibration chose without it; and from two linearisation points per delay:
    the current estimate (the calibration's own fit at a delay other than the current one)
    and the prior mean ``t = 0`` (with the Jacobian there), since a calibration that has
    absorbed part of a large effect (a moved sensor: shaft stiffness and density tens of
    prior sd off) is a poor point to linearise at, while the truth lies within a few prior
    sd of the mean. The named effects are held at their values in each screen and profiled
    with the calibration. The :data:`N_REFINE` best coarse screens are refined
    (:func:`~.profile.refine`)."""
    prob = cal.problem
    cur = prob.delay_samples
    screens: list[tuple[Coarse, int, Profile]] = []
    for d in sorted(delay_options(prob), key=lambda d: d != cur):
        prob.delay_samples = d
        t_here = st.t if st.named and d == cur else cal.by_delay.get(d, st.t)
        starts = [(t_here, None), (np.zeros_like(st.t), cal.jac0)]
        try:
            for t0, jac in starts:
                here = st if t0 is st.t else replace(st, t=t0, z=prob.z(t0))
                screens += [(c, d, c.prof) for c in _coarse(cal, here, names, effects, jac)]
        finally:
            prob.delay_samples = cur
    screens.sort(key=lambda s: s[0].bic)
    fine = []
    for c, d, prof in screens[:N_REFINE]:
        prob.delay_samples = d
        try:
            fine.append((refine(c), d, prof))
        finally:
            prob.delay_samples = cur
    fine.sort(key=lambda f: f[0].bic)
    best: dict[str, tuple] = {}
    for f in fine:  # the best screen of each effect: the joint fits try distinct effects
        best.setdefault(f[0].effect.name, f)
    out = []
    for c, d, prof in list(best.values())[:N_JOINT]:  # start at the profiled optimum (linearised)
        prob.delay_samples = d
        try:
            t0, vals = prof.shift(c.effect, c.values)
        finally:
            prob.delay_samples = cur
        named = [Named(n.effect, v, n.ci95, n.delta_bic, n.share) for n, v in zip(st.named, vals, strict=True)]
        out.append((Named(c.effect, c.values, {}), d, t0, named, prof.jac))
    return out


def _trial(cal: Calibration, named: list[Named], cand: Named, delay: int, t0: np.ndarray,
           jac_t: np.ndarray | None = None) -> State:
    """Joint fit of ``cand`` with the ``named`` effects and the calibration at ``delay`` from ``t0``."""
    prob = cal.problem
    cur = prob.delay_samples
    prob.delay_samples = delay
    try:
        return _with_prior(prob, joint_fit(cal, t0, [*named, cand], jac_t=jac_t))
    finally:
        prob.delay_samples = cur


def _two_starts(cal: Calibration, named: list[Named], cand: Named, delay: int, t0: np.ndarray,
                jac_t: np.ndarray) -> list[tuple[State, np.ndarray]]:
    """The joint fit of ``cand`` from the screen's linearised optimum ``t0`` and from the
    prior mean ``t = 0`` (the effects at the same values), each with its start.

    A large effect the calibration has absorbed (an extra delay of 1.34 samples on a
    2-sample unit: the calibration ran 65 prior sd out, the linearised start 110) sends the
    Gauss-Newton joint fit from ``t0`` into a poor optimum (gap 2.3, or 503 of 598 left)
    while the fit from the prior mean, near which the truth lies, reaches the noise (gap
    0.74); on a unit the calibration fits well both starts agree and the lower BIC is kept.
    """
    zero = np.zeros_like(t0)
    out = [(_trial(cal, named, cand, delay, t0, jac_t), t0)]
    if float(np.max(np.abs(t0), initial=0.0)) > 0.0:
        out.append((_trial(cal, named, cand, delay, zero, cal.jac0), zero))
    return out


def _with_prior(prob, st: State) -> State:
    st.bic += delay_prior(prob)
    st.delay_samples = prob.delay_samples
    return st


def _redelay(cal: Calibration, best: State) -> State:
    """Re-choose the whole-sample delay jointly with the effects: an effect's lag (an
    amplifier corner, an extra delay) trades against one sample of computation delay,
    which the calibration alone chose without it."""
    prob = cal.problem
    cur, chosen = prob.delay_samples, best.delay_samples
    try:
        for d in delay_options(prob):
            if d == chosen:
                continue
            prob.delay_samples = d
            alt = _with_prior(prob, joint_fit(cal, best.t, best.named))
            if alt.bic < best.bic:
                best = alt
    finally:
        prob.delay_samples = cur
    return best
