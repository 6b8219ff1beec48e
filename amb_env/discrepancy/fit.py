"""Name the missing effect: weighted complex least squares per catalog effect, BIC choice.

Each effect's fitted parameters are mapped to ``x`` in [0, 1] over their documented range
(log-scaled where the parameter is), and :func:`scipy.optimize.least_squares` minimises
the real-stacked z residuals. With known sigma, ``-2 log L = 2 sum |z|^2 + const`` (each
real component of z has variance 1/2), so ``BIC = 2 sum |z|^2 + n_par ln(n)`` with
``n = 2 K C`` real observations. An effect is named when it lowers the BIC by more than
:data:`DELTA_BIC_MIN` (= 10, "very strong" evidence on the Kass-Raftery scale).
Effects with a snapping rule (``sensor_noncollocation``: nodes) are fitted by enumeration.

Speed: models are evaluated only on the excited bins by
:func:`~amb_env.discrepancy.fastfrf.closed_loop_frf` (the loop closed per bin, ~0.1 s),
plus a fixed correction that makes the nominal exactly the reduced model's response.
Starts come from a coarse grid, and for ``housing_mode`` from the residual's shape
(peak frequency on the housing plane, x/y energy ratio for the direction), and, for an
effect the nominal already has, from the nominal's current values (:func:`widened`,
:func:`current_start`), so that a moved effect is found. After a forward step all named
effects are re-fitted together (:func:`joint_refit`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from amb_env.channels import IDX_TEST
from amb_env.discrepancy.fastfrf import closed_loop_frf
from amb_env.discrepancy.frf import Observation
from amb_env.model.build import build_model
from amb_env.model.effects import Effect, EffectParameter
from amb_env.model.rigs import RigParams

DELTA_BIC_MIN = 10.0


@dataclass
class Evaluator:
    """Model responses on the observation's bins, at the record's speed.

    Parameters
    ----------
    obs : Observation
        Measured responses.
    speed_rpm : float
        Shaft speed of the record [rpm].
    nominal : RigParams, optional
        Nominal parameter set: its reduced-model response (disk-cached) anchors the fast
        per-bin evaluation through an additive correction.
    flow_m3h, temperature_c : float, optional
        Operating inputs of the evaluations [m^3/h], [degC] (the rig's nominal flow and the
        reference temperature by default); the calibration sets them to its estimates.
    """

    obs: Observation
    speed_rpm: float
    nominal: RigParams | None = None
    n_evals: int = 0
    flow_m3h: float | None = None
    temperature_c: float | None = None
    _corr: np.ndarray | float = field(default=0.0, repr=False)

    def __post_init__(self) -> None:
        if self.nominal is not None:
            self.anchor(self.nominal, self.flow_m3h, self.temperature_c)

    def anchor(self, params: RigParams, flow_m3h: float | None = None, temperature_c: float | None = None) -> None:
        """Make the fast evaluation exact (the reduced model's response) at ``params``.

        The additive correction is most accurate near where it was computed: the
        calibration re-anchors it at its estimate (a constant, so the sensitivities do not
        change). An unstable ``params`` (no reduced model) keeps the previous correction.
        """
        try:
            m = build_model(params, speed_rpm=self.speed_rpm, flow_m3h=flow_m3h, temperature_c=temperature_c)
        except ValueError:
            return
        exact = m.frequency_response(self.obs.f_hz)[:, :, IDX_TEST]
        self._corr = exact - closed_loop_frf(params, self.speed_rpm, self.obs.f_hz, flow_m3h=flow_m3h,
                                             temperature_c=temperature_c)

    def h_test(self, params: RigParams, *, flow_m3h: float | None = None,
               temperature_c: float | None = None) -> np.ndarray:
        """Closed-loop responses u_test -> outputs on the bins, shape (K, 8, 4) (the
        operating inputs default to the evaluator's)."""
        self.n_evals += 1
        q = self.flow_m3h if flow_m3h is None else flow_m3h
        temp = self.temperature_c if temperature_c is None else temperature_c
        return closed_loop_frf(params, self.speed_rpm, self.obs.f_hz, flow_m3h=q, temperature_c=temp) + self._corr

    def z(self, params: RigParams) -> np.ndarray:
        """Complex z-scores (K, C) of ``params`` against the observation."""
        return (self.obs.value - self.obs.predict(self.h_test(params))) / self.obs.sigma

    def bic(self, z: np.ndarray, n_par: int) -> float:
        """BIC of a model with residual ``z`` and ``n_par`` fitted parameters."""
        return float(2 * np.sum(np.abs(z) ** 2) + n_par * math.log(2 * z.size))


@dataclass
class EffectFit:
    """Result of fitting one effect: values, 95 % CIs, BIC, residual."""

    effect: Effect
    values: dict[str, float]
    ci95: dict[str, list[float]]
    bic: float
    z: np.ndarray
    params: RigParams


def to_phys(p: EffectParameter, x: float) -> float:
    """Physical value of the normalised coordinate ``x`` in [0, 1] of parameter ``p``."""
    if p.log:
        return math.exp(math.log(p.lo) + x * (math.log(p.hi) - math.log(p.lo)))
    return p.lo + x * (p.hi - p.lo)


def to_unit(p: EffectParameter, v: float) -> float:
    """Normalised coordinate of the physical value ``v`` (inverse of :func:`to_phys`)."""
    if p.log:
        return (math.log(v) - math.log(p.lo)) / (math.log(p.hi) - math.log(p.lo))
    return (v - p.lo) / (p.hi - p.lo)


def _fixed(effect: Effect) -> dict[str, float]:
    return {p.name: 0.5 * (p.lo + p.hi) for p in effect.parameters if not p.fitted}


def _build(effect: Effect, base: RigParams, free: list[EffectParameter], x: np.ndarray,
           fixed: dict[str, float]) -> tuple[RigParams, dict[str, float]]:
    values = {**fixed, **{p.name: to_phys(p, float(v)) for p, v in zip(free, x, strict=True)}}
    return effect.apply_fn(base, values), values


def _plane_energy(obs: Observation, z: np.ndarray, plane: int) -> tuple[np.ndarray, ...]:
    outs = [c.split("<-")[0] for c in obs.channels]
    ex = np.zeros(z.shape[0])
    ey = np.zeros(z.shape[0])
    for c, o in enumerate(outs):
        if o.endswith(str(plane)):
            (ex if o[-2] == "x" else ey)[:] += np.abs(z[:, c]) ** 2
    return ex, ey


def widened(effect: Effect, base: RigParams) -> Effect:
    """``effect`` with parameter ranges stretched to contain its current value in ``base``.

    An effect the nominal already has (e.g. the as-built sensor offset 0.072 m, below the
    default draw range) can then be fitted at and around its current value.
    """
    cur = effect.current(base)
    if not cur:
        return effect
    pars = []
    for p in effect.parameters:
        v = cur.get(p.name)
        if v is not None and math.isfinite(v) and v > 0 and not p.lo <= v <= p.hi:
            p = replace(p, lo=min(p.lo, 0.8 * v), hi=max(p.hi, 1.25 * v))
        pars.append(p)
    return replace(effect, parameters=tuple(pars))


def current_start(effect: Effect, base: RigParams,
                  free: list[EffectParameter]) -> list[np.ndarray]:
    """Start at the effect's current values in ``base`` (none if the effect is off)."""
    cur = effect.current(base)
    if not cur or not free:
        return []
    mid = {p.name: 0.5 for p in free}
    return [np.array([np.clip(to_unit(p, cur[p.name]), 0, 1) if p.name in cur
                      else mid[p.name] for p in free])]


def housing_starts(obs: Observation, z: np.ndarray, base: RigParams,
                   free: list[EffectParameter],
                   current: dict[str, float] | None = None) -> list[np.ndarray]:
    """Starts of the housing fit from the residual: peak bins and x/y energy split.

    The frequency starts bracket each of the two peak bins (``f_k`` x 0.97, 1, 1.03: the
    mode lies between excited bins as often as on one, and on either side), each with two
    amplitudes: the default (damping 0.03, coupling 0.25; with ``current``, the nominal's
    own housing mode, its damping and coupling) and a **weak** one (the lowest coupling
    of the range, damping 0.05). A start stronger than the mode costs far more than a
    weaker one (a resonance that is too deep, or a few Hz off, misfits more than no mode
    at all), so without the weak start a shallow, damped mode off the bin grid (529 Hz,
    coupling 0.15, damping 0.048) scored worse than no effect on every start and was not
    refined. With ``current`` the direction also starts from the nominal's.
    """
    ex, ey = _plane_energy(obs, z, base.housing.plane)
    e = ex + ey
    fp = {p.name: p for p in free}
    order = [k for k in np.argsort(e)[::-1]
             if fp["f0_hz"].lo <= obs.f_hz[k] <= fp["f0_hz"].hi][:2]
    amps = [(current["damping"], current["coupling"]) if current else (0.03, 0.25)]
    if "coupling" in fp:
        damp_p = fp.get("damping")
        weak_damp = 0.05 if damp_p is None else min(max(0.05, damp_p.lo), damp_p.hi)
        amps.append((weak_damp, fp["coupling"].lo))
    starts = []
    for k in order:
        ang = math.degrees(math.atan2(math.sqrt(ey[k]), math.sqrt(ex[k])))
        dirs = {ang, 180.0 - ang} | ({current["direction_deg"]} if current else set())
        for damp, coup in amps:
            for d in dirs:
                for f0 in (obs.f_hz[k], obs.f_hz[k] * 0.97, obs.f_hz[k] * 1.03):
                    vals = {"f0_hz": f0, "damping": damp, "coupling": coup, "direction_deg": d}
                    starts.append(np.array([np.clip(to_unit(p, vals[p.name]), 0, 1) for p in free]))
    return starts


def grid_starts(free: list[EffectParameter]) -> list[np.ndarray]:
    """Coarse grid of starts: 7 points for one parameter, 3 x 3 for two."""
    if not free:
        return [np.zeros(0)]
    if len(free) == 1:
        return [np.array([g]) for g in np.linspace(0.0, 1.0, 7)]
    g = np.linspace(0.15, 0.85, 3)
    return [np.array([a, b, *([0.5] * (len(free) - 2))]) for a in g for b in g]


def _ci(res, free: list[EffectParameter], x: np.ndarray, scale: float) -> dict:
    J = res.jac
    cov = 0.5 * scale * np.linalg.pinv(J.T @ J)
    out = {}
    for i, p in enumerate(free):
        sd = math.sqrt(max(cov[i, i], 0.0))
        lo, hi = np.clip([x[i] - 1.96 * sd, x[i] + 1.96 * sd], -2.0, 3.0)  # finite
        out[p.name] = [float(to_phys(p, lo)), float(to_phys(p, hi))]
    return out


@dataclass
class Screen:
    """Coarse stage of one effect's fit: starts ranked by cost (or a finished fit)."""

    effect: Effect
    cost: float
    starts: list[np.ndarray]
    done: EffectFit | None = None


def _resid_fn(ev: Evaluator, effect: Effect, base: RigParams, free: list[EffectParameter]):
    fixed = _fixed(effect)

    def resid(x: np.ndarray) -> np.ndarray:
        z = ev.z(_build(effect, base, free, x, fixed)[0])
        return np.concatenate([z.real.ravel(), z.imag.ravel()])
    return resid


def screen_effect(ev: Evaluator, effect: Effect, base: RigParams,
                  z_res: np.ndarray | None = None) -> Screen:
    """Evaluate ``effect``'s starts (grid, or residual-shape starts for the housing).

    Parameters
    ----------
    ev : Evaluator
        Model evaluation against the observation.
    effect : Effect
        Catalog effect.
    base : RigParams
        Current model the effect is added to.
    z_res : ndarray, optional
        Current residual z (K, C), used for residual-shape starts.
    """
    effect = widened(effect, base)
    free = [p for p in effect.parameters if p.fitted]
    if effect.snap_fn is not None:
        fit = _fit_discrete(ev, effect, base, free, _fixed(effect))
        return Screen(effect, 0.5 * (fit.bic - len(free) * math.log(2 * fit.z.size)), [], fit)
    starts = (housing_starts(ev.obs, z_res, base, free, effect.current(base))
              if effect.name == "housing_mode" and z_res is not None else [])
    starts = current_start(effect, base, free) + (starts or grid_starts(free))
    resid = _resid_fn(ev, effect, base, free)
    costs = np.array([float(np.sum(resid(x) ** 2)) for x in starts])
    order = np.argsort(costs)
    return Screen(effect, float(costs[order[0]]), [starts[i] for i in order])


def refine_effect(ev: Evaluator, scr: Screen, base: RigParams, n_starts: int = 1) -> EffectFit:
    """Least-squares refinement of a screened effect from its best ``n_starts`` starts."""
    if scr.done is not None:
        return scr.done
    effect = scr.effect
    free = [p for p in effect.parameters if p.fitted]
    fixed = _fixed(effect)
    resid = _resid_fn(ev, effect, base, free)
    if len(free) == 1:
        return _refine_scalar(ev, scr, base, free, fixed)
    best = None
    for x0 in scr.starts[:n_starts] if free else []:
        res = least_squares(resid, x0, bounds=(0.0, 1.0), diff_step=1e-3, max_nfev=20,
                            x_scale=0.05, xtol=1e-6, ftol=1e-6)
        if best is None or res.cost < best.cost:
            best = res
    x = best.x if best is not None else scr.starts[0]
    params, values = _build(effect, base, free, x, fixed)
    z = ev.z(params)
    ci = _ci(best, free, x, max(1.0, float(np.mean(np.abs(z) ** 2)))) if free else {}
    return EffectFit(effect, values, ci, ev.bic(z, len(free)), z, params)


@dataclass
class _Res:
    x: np.ndarray
    jac: np.ndarray


def _refine_scalar(ev: Evaluator, scr: Screen, base: RigParams,
                   free: list[EffectParameter], fixed: dict[str, float]) -> EffectFit:
    """Bounded scalar search around the best grid point (robust to kinks, e.g. the
    delay's whole-sample switch), CI from a central-difference Jacobian."""
    from scipy.optimize import minimize_scalar

    resid = _resid_fn(ev, scr.effect, base, free)
    x0 = float(scr.starts[0][0])
    lo, hi = max(0.0, x0 - 1 / 6), min(1.0, x0 + 1 / 6)
    opt = minimize_scalar(lambda x: float(np.sum(resid(np.array([x])) ** 2)),
                          bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    x = np.array([opt.x])
    h = 1e-4
    jac = ((resid(x + h) - resid(x - h)) / (2 * h))[:, None]
    params, values = _build(scr.effect, base, free, x, fixed)
    z = ev.z(params)
    ci = _ci(_Res(x, jac), free, x, max(1.0, float(np.mean(np.abs(z) ** 2))))
    return EffectFit(scr.effect, values, ci, ev.bic(z, 1), z, params)


def fit_effect(ev: Evaluator, effect: Effect, base: RigParams,
               z_res: np.ndarray | None = None) -> EffectFit:
    """Screen and refine ``effect`` on top of ``base`` (weighted complex least squares)."""
    n = 2 if len([p for p in effect.parameters if p.fitted]) > 1 else 1
    return refine_effect(ev, screen_effect(ev, effect, base, z_res), base, n)


def _fit_discrete(ev: Evaluator, effect: Effect, base: RigParams,
                  free: list[EffectParameter], fixed: dict[str, float]) -> EffectFit:
    best = None
    for vals in _discrete_candidates(effect, base):
        params = effect.apply_fn(base, vals)
        z = ev.z(params)
        b = ev.bic(z, len(free))
        if best is None or b < best.bic:
            best = EffectFit(effect, vals, {k: [v, v] for k, v in vals.items()}, b, z, params)
    if best is None:  # _discrete_candidates always yields the 9-point grid
        raise ValueError(f"effect {effect.name!r}: no discrete candidate values to fit")
    return best


def _discrete_candidates(effect: Effect, base: RigParams) -> list[dict[str, float]]:
    if effect.snap_fn is None:
        raise ValueError(f"effect {effect.name!r}: snap_fn is None; only discrete effects (with a "
                         f"snap_fn) have candidate values")
    free = [p for p in effect.parameters if p.fitted]
    fixed = _fixed(effect)
    cands: dict[tuple, dict[str, float]] = {}
    cur = effect.current(base)
    if cur:
        cands[tuple(sorted(cur.items()))] = cur
    for x in np.linspace(0.0, 1.0, 9):
        vals = effect.snap_fn(base, {**fixed, **{p.name: to_phys(p, x) for p in free}})
        cands.setdefault(tuple(sorted(vals.items())), vals)
    return list(cands.values())


@dataclass
class _Joint:
    """Joint parameter vector of several effects on one base (for :func:`joint_refit`)."""

    ev: Evaluator
    base: RigParams
    effects: list[Effect]

    def __post_init__(self) -> None:
        self.cont = [(i, p) for i, e in enumerate(self.effects) if e.snap_fn is None
                     for p in e.parameters if p.fitted]

    def assemble(self, values: list[dict[str, float]]) -> RigParams:
        params = self.base
        for e, v in zip(self.effects, values, strict=True):
            params = e.apply_fn(params, v)
        return params

    def unpack(self, x: np.ndarray, values: list[dict[str, float]]) -> list[dict[str, float]]:
        new = [dict(v) for v in values]
        for (i, p), xi in zip(self.cont, x, strict=True):
            new[i][p.name] = to_phys(p, float(xi))
        return new

    def cost(self, values: list[dict[str, float]]) -> float:
        return float(np.sum(np.abs(self.ev.z(self.assemble(values))) ** 2))

    def refine(self, values: list[dict[str, float]], max_nfev: int):
        """Least squares over the continuous parameters from ``values``: (values, res)."""
        if not self.cont:
            return values, None
        x0 = np.array([np.clip(to_unit(p, values[i][p.name]), 0, 1) for i, p in self.cont])

        def resid(x: np.ndarray) -> np.ndarray:
            z = self.ev.z(self.assemble(self.unpack(x, values)))
            return np.concatenate([z.real.ravel(), z.imag.ravel()])
        res = least_squares(resid, x0, bounds=(0.0, 1.0), diff_step=1e-3, max_nfev=max_nfev,
                            x_scale=0.05, xtol=1e-6, ftol=1e-6)
        return self.unpack(res.x, values), res

    def ci(self, i: int, values: dict[str, float], cov: np.ndarray) -> dict[str, list[float]]:
        out = {}
        for j, (k, p) in enumerate(self.cont):
            if k == i:
                sd = math.sqrt(max(cov[j, j], 0.0))
                x = to_unit(p, values[p.name])
                lo, hi = np.clip([x - 1.96 * sd, x + 1.96 * sd], -2.0, 3.0)
                out[p.name] = [float(to_phys(p, lo)), float(to_phys(p, hi))]
        return out


def joint_refit(ev: Evaluator, base: RigParams, fits: list[EffectFit],
                max_nfev: int = 20) -> list[EffectFit]:
    """Re-fit all named effects together on top of ``base`` (after a forward step).

    Each effect was fitted with the earlier ones held fixed, so the first one absorbed
    part of the later ones' signature (e.g. an amplifier corner biased by an unmodelled
    sensor offset). Continuous parameters of all effects are refined jointly by weighted
    least squares from their current values; effects with a snapping rule (sensor nodes)
    are re-enumerated with the others held, then the continuous refit is repeated if a
    discrete value changed (coordinate descent, accepted only where the cost falls).

    Parameters
    ----------
    ev : Evaluator
        Model evaluation against the observation.
    base : RigParams
        Nominal parameter set the effects are added to (in order).
    fits : list of EffectFit
        The named effects, in selection order.
    max_nfev : int
        Function-evaluation budget of each least-squares refinement.

    Returns
    -------
    list of EffectFit
        Same effects with joint values and CIs; each carries the joint ``params``, ``z``
        and BIC (all free parameters counted).
    """
    J = _Joint(ev, base, [f.effect for f in fits])
    values = [dict(f.values) for f in fits]
    best_cost, res = J.cost(values), None

    def try_refine(vals: list[dict[str, float]]) -> None:
        nonlocal values, best_cost, res
        cand, r = J.refine(vals, max_nfev)
        if r is not None and 2 * r.cost < best_cost:
            values, best_cost, res = cand, 2 * float(r.cost), r

    try_refine(values)
    for i, e in enumerate(J.effects):
        if e.snap_fn is None:
            continue
        start = values
        for opt in _discrete_candidates(e, base):
            trial = [*values[:i], opt, *values[i + 1:]]
            c = J.cost(trial)
            if c < best_cost:
                values, best_cost = trial, c
        if values is not start:
            try_refine(values)
    params = J.assemble(values)
    z = ev.z(params)
    n_par = sum(len([p for p in e.parameters if p.fitted]) for e in J.effects)
    cov = (None if res is None else
           0.5 * max(1.0, float(np.mean(np.abs(z) ** 2))) * np.linalg.pinv(res.jac.T @ res.jac))
    out = []
    for i, (f, v) in enumerate(zip(fits, values, strict=True)):
        if f.effect.snap_fn is not None:
            ci = {k: [val, val] for k, val in v.items()}
        else:
            ci = {**f.ci95, **(J.ci(i, v, cov) if cov is not None else {})}
        out.append(EffectFit(f.effect, v, ci, ev.bic(z, n_par), z, params))
    return out
