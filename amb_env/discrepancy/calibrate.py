"""Calibration (model updating): MAP estimate of a unit's tolerance parameters.

Before any effect is named, the uncertain parameters of the tolerance table
(:func:`amb_env.model.tolerances.tolerance_table`) are estimated from the measured
closed-loop responses. Each continuous row ``i`` gets a normalised coordinate ``t_i``
with a standard-normal prior:

* ``normal`` rows: ``v = nominal (1 + sigma t)`` (the table's own distribution);
* ``lognormal`` rows: ``v = nominal exp(sigma t)``;
* ``uniform`` rows ``[lo, hi]`` (and an unknown flow or water temperature over its range):
  a Gaussian of the same mean and standard deviation, ``v = mid + (hi - lo) / sqrt(12) t``
  (i.e. ``a / sqrt(3)`` for a half-width ``a``), so the prior stays smooth at the edges;
  the operating inputs are in addition held inside their range (the model is defined
  only there: water 10-60 degC, flow 0.5-1.3 x nominal).

The MAP estimate minimises ``Phi(t) = 2 sum |z|^2 + |t|^2``: ``2 sum |z|^2`` is
``-2 log L`` of the complex z-scores (each real part of variance 1/2) and ``|t|^2`` the
prior's ``-2 log p``. :func:`scipy.optimize.least_squares` runs on the stacked residual
``[sqrt 2 Re z, sqrt 2 Im z, t]`` with forward-difference sensitivities through the fast
per-bin loop :func:`~amb_env.discrepancy.fastfrf.closed_loop_frf`.

**Identifiability first.** The Fisher information ``F = J^T J`` of the data residual at
the nominal point (``J`` in the normalised coordinates, so the prior precision is ``I``)
is eigen-decomposed; a direction is *determined* when its eigenvalue is at least
:data:`LAMBDA_MIN` (the data shrink the prior standard deviation along it by at least
half). Only the determined directions are fitted; the others stay at the prior mean.
The 95 % intervals are the error covariance of this subspace fit at the MAP
(:func:`subspace_covariance`, ``J`` again by finite differences: the Laplace approximation
``(J^T J + I)^-1`` along the fitted directions, the prior along the others, and what the
unfitted directions leak into the fitted ones), inflated by the gap when the calibrated
residual is larger than noise; before the last pass the fast evaluation is re-anchored on the reduced model at the
estimate (:meth:`~amb_env.discrepancy.fit.Evaluator.anchor`), which removes most of the
difference between the two computation paths. A parameter is ``identifiable`` when its
posterior standard deviation is at most :data:`IDENTIFIABLE_SD` of the prior's; the others
are reported as prior only.

The computation delay (whole samples, a discrete row) is profiled: the fit is run for each
of the table's values (the Fisher directions from the delay best at the nominal) and the
highest posterior kept; ``delay_margin`` is the ``Phi`` difference to the runner-up.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from amb_env.discrepancy.fit import Evaluator
from amb_env.discrepancy.solvers import chord_fit
from amb_env.model.rigs import RigParams
from amb_env.model.tolerances import Tolerance, apply_values, tolerance_table

LAMBDA_MIN = 3.0  # determined direction: Fisher eigenvalue >= 3 x the prior precision
IDENTIFIABLE_SD = 0.5  # identifiable: posterior sd <= 0.5 x prior sd
FD_STEP = 0.02  # forward-difference step in prior standard deviations
FLOW_RANGE_REL = (0.5, 1.3)  # unknown flow: prior over the pump's operating range [x nominal]
TEMPERATURE_RANGE_C = (10.0, 60.0)  # unknown water temperature: prior range [degC]
OP_FLOW, OP_TEMPERATURE = "op.flow_m3h", "op.temperature_c"


@dataclass(frozen=True)
class CalParameter:
    """One calibrated parameter: a tolerance row or an unknown operating input.

    Parameters
    ----------
    name : str
        Row name (``"bearing1.g0"``) or ``"op.flow_m3h"`` / ``"op.temperature_c"``.
    nominal : float
        Value at ``t = 0`` (the prior mean) [``unit``].
    sd : float
        Prior standard deviation [``unit``]; of ``ln v`` when ``log``.
    log : bool
        Log-normal coordinate.
    band : tuple of float
        The range a unit's value can take (the table's band at scale 1) [``unit``].
    unit : str
        SI unit.
    clip : bool
        Values held inside ``band`` (the operating inputs: the model is defined only there).
    """

    name: str
    nominal: float
    sd: float
    log: bool
    band: tuple[float, float]
    unit: str
    clip: bool = False

    def value(self, t: float) -> float:
        """Physical value at normalised coordinate ``t`` [``unit``]."""
        v = self.nominal * math.exp(self.sd * t) if self.log else self.nominal + self.sd * t
        return min(max(v, self.band[0]), self.band[1]) if self.clip else v

    def coord(self, v: float) -> float:
        """Normalised coordinate of the value ``v`` (inverse of :meth:`value`)."""
        return math.log(v / self.nominal) / self.sd if self.log else (v - self.nominal) / self.sd

    def prior_spread(self) -> float:
        """Prior standard deviation in ``unit`` (``nominal sigma`` for a log row)."""
        return self.nominal * self.sd if self.log else self.sd


def _row_parameter(t: Tolerance) -> CalParameter:
    if t.distribution == "uniform":
        lo, hi = t.spread
        return CalParameter(t.parameter, 0.5 * (lo + hi), (hi - lo) / math.sqrt(12.0), False, (lo, hi), t.unit)
    log = t.distribution == "lognormal"
    return CalParameter(t.parameter, t.nominal, t.spread if log else t.spread * t.nominal, log, t.bounds(), t.unit)


def _active(name: str, base: RigParams) -> bool:
    """Rows that act on the closed-loop response of ``base`` (not the disturbances; not
    the parts of an effect the nominal has switched off; not the loose-joint rows of a
    clamped hub, whose response they leave bitwise unchanged)."""
    if name.startswith("disturbance.") or name == "controller.delay_samples":
        return False
    if name.startswith("amplifier."):
        return base.amplifier.bandwidth_hz is not None
    if name.startswith("housing."):
        return bool(base.housing.enabled)
    if name.startswith("joint.loose_") or name == "joint.fit_clearance":
        return base.joint.looseness > 0  # a clamped hub: the loose-joint rows and the fit do not act
    return True


def parameters(base: RigParams, flow_m3h: float | None, temperature_c: float | None) -> list[CalParameter]:
    """The calibrated parameters of ``base``: active tolerance rows, then the unknown inputs.

    Parameters
    ----------
    base : RigParams
        Nominal model (a rig, possibly with effects removed).
    flow_m3h, temperature_c : float or None
        Known operating inputs [m^3/h], [degC]; ``None`` makes them parameters with a
        uniform prior over :data:`FLOW_RANGE_REL` x nominal and :data:`TEMPERATURE_RANGE_C`.
    """
    pars = [_row_parameter(t) for t in tolerance_table(base.name) if _active(t.parameter, base)]
    if flow_m3h is None:
        q = base.nominal.flow_m3h
        lo, hi = FLOW_RANGE_REL[0] * q, FLOW_RANGE_REL[1] * q
        pars.append(CalParameter(OP_FLOW, 0.5 * (lo + hi), (hi - lo) / math.sqrt(12.0), False, (lo, hi), "m^3/h",
                                 True))
    if temperature_c is None:
        lo, hi = TEMPERATURE_RANGE_C
        pars.append(CalParameter(OP_TEMPERATURE, 0.5 * (lo + hi), (hi - lo) / math.sqrt(12.0), False, (lo, hi),
                                 "degC", True))
    return pars


@dataclass
class Problem:
    """The MAP problem of one record: parameters, delay, known inputs, evaluation.

    ``model(t)`` is the parameter set and operating inputs at the normalised vector ``t``;
    ``extra`` (e.g. a catalog effect) is applied on top of it.
    """

    ev: Evaluator
    base: RigParams
    pars: list[CalParameter]
    flow_m3h: float | None
    temperature_c: float | None
    delay_samples: int = 1

    def model(self, t: np.ndarray) -> tuple[RigParams, float | None, float | None]:
        """``(params, flow [m^3/h], temperature [degC])`` at ``t``."""
        values = {p.name: p.value(float(x)) for p, x in zip(self.pars, t, strict=True)}
        flow = values.pop(OP_FLOW, self.flow_m3h)
        temp = values.pop(OP_TEMPERATURE, self.temperature_c)
        values["controller.delay_samples"] = float(self.delay_samples)
        params, _ = apply_values(self.base, values)
        return params, flow, temp

    def z(self, t: np.ndarray, extra: Callable[[RigParams], RigParams] | None = None) -> np.ndarray:
        """Complex z-scores (K, C) at ``t`` (with ``extra`` applied to the parameters)."""
        params, flow, temp = self.model(t)
        if extra is not None:
            params = extra(params)
        h = self.ev.h_test(params, flow_m3h=flow, temperature_c=temp)
        return (self.ev.obs.value - self.ev.obs.predict(h)) / self.ev.obs.sigma

    def data_jacobian(self, t: np.ndarray, z0: np.ndarray | None = None,
                      directions: np.ndarray | None = None) -> np.ndarray:
        """Forward-difference Jacobian of ``[sqrt 2 Re z, sqrt 2 Im z]`` in ``t`` (or along
        the columns of ``directions``)."""
        r0 = _stack(self.z(t) if z0 is None else z0)
        dirs = np.eye(t.size) if directions is None else directions
        cols = [(_stack(self.z(t + FD_STEP * dirs[:, i])) - r0) / FD_STEP for i in range(dirs.shape[1])]
        return np.stack(cols, axis=1)


def _stack(z: np.ndarray) -> np.ndarray:
    return math.sqrt(2.0) * np.concatenate([z.real.ravel(), z.imag.ravel()])


def objective(z: np.ndarray, t: np.ndarray) -> float:
    """``Phi = 2 sum |z|^2 + |t|^2`` (``-2 log`` posterior up to a constant)."""
    return float(2.0 * np.sum(np.abs(z) ** 2) + np.sum(np.asarray(t) ** 2))


@dataclass
class Calibration:
    """Result of :func:`calibrate`.

    Attributes
    ----------
    problem : Problem
        The MAP problem (parameters, delay, evaluation).
    t : ndarray
        MAP normalised coordinates.
    cov : ndarray
        Laplace posterior covariance of ``t`` (inflated by the gap when it exceeds 1).
    z : ndarray
        Calibrated residual z-scores (K, C).
    fisher_eig : ndarray
        Eigenvalues of the Fisher information at the nominal point (descending).
    directions : ndarray
        Its eigenvectors (columns, same order); the first ``n_determined`` are fitted.
    delay_margin : float
        ``Phi`` of the second-best delay's fit minus the chosen one's.
    by_delay : dict
        The MAP ``t`` of the fit at each whole-sample delay of the table (the naming
        starts an effect that trades against a sample of delay from the other fit).
    jac, jac0 : ndarray
        Data Jacobian in ``t`` at the estimate and at the prior mean ``t = 0``.
    """

    problem: Problem
    t: np.ndarray
    cov: np.ndarray
    z: np.ndarray
    fisher_eig: np.ndarray
    directions: np.ndarray
    n_determined: int
    delay_margin: float
    n_evals: int = 0
    basis: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    jac: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    by_delay: dict[int, np.ndarray] = field(default_factory=dict)
    jac0: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def params(self) -> RigParams:
        """Calibrated parameter set."""
        return self.problem.model(self.t)[0]

    @property
    def phi(self) -> float:
        """MAP objective ``2 sum |z|^2 + |t|^2``."""
        return objective(self.z, self.t)

    def identifiable(self) -> np.ndarray:
        """Per parameter: posterior sd <= :data:`IDENTIFIABLE_SD` x prior sd."""
        return np.sqrt(np.clip(np.diag(self.cov), 0, None)) <= IDENTIFIABLE_SD


def delay_options(prob: Problem) -> dict[int, float]:
    """``{delay [samples]: prior probability}`` of the table's discrete delay row."""
    row = next((t for t in tolerance_table(prob.base.name) if t.parameter == "controller.delay_samples"), None)
    options = row.spread if row is not None else ((float(prob.base.controller.delay_samples), 1.0),)
    return {int(round(v)): float(p) for v, p in options if p > 0}


def delay_prior(prob: Problem) -> float:
    """``-2 ln p`` of the problem's current delay (0 for a delay outside the table)."""
    p = delay_options(prob).get(prob.delay_samples)
    return -2.0 * math.log(p) if p else 0.0


def _choose_delay(prob: Problem, t0: np.ndarray) -> tuple[int, float]:
    """Delay (whole samples) of highest posterior at ``t0``, and its margin in ``Phi``."""
    scores = []
    for v in delay_options(prob):
        prob.delay_samples = v
        scores.append((objective(prob.z(t0), t0) + delay_prior(prob), v))
    scores.sort()
    prob.delay_samples = scores[0][1]
    return scores[0][1], (scores[1][0] - scores[0][0]) if len(scores) > 1 else math.inf


def map_fit(prob: Problem, basis: np.ndarray, t0: np.ndarray, jac_a: np.ndarray,
            n_iter: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """MAP fit of ``t = t0 + basis a`` by :func:`chord_fit`; ``jac_a`` is the data
    Jacobian in ``a`` (at ``t0``). Returns ``(t, z)``."""
    def resid(a: np.ndarray) -> np.ndarray:
        t = t0 + basis @ a
        return np.concatenate([_stack(prob.z(t)), t])

    jac = np.concatenate([jac_a, basis], axis=0)
    a, _ = chord_fit(resid, np.zeros(basis.shape[1]), jac, n_iter=n_iter)
    t = t0 + basis @ a
    return t, prob.z(t)


def gauss_newton(prob: Problem, basis: np.ndarray, t: np.ndarray, jac_t: np.ndarray, n_iter: int = 6,
                 max_passes: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """:func:`map_fit` passes, each with a new Jacobian along ``basis`` (the first from
    ``jac_t``), until a pass lowers ``Phi`` by less than 0.1 %: the chord method alone stalls
    when a unit is several prior standard deviations away (the responses bend)."""
    z = prob.z(t)
    phi = objective(z, t)
    jac_a = jac_t @ basis
    for _ in range(max_passes):
        t_new, z_new = map_fit(prob, basis, t, jac_a, n_iter)
        phi_new = objective(z_new, t_new)
        if phi_new >= phi:
            break
        done = phi - phi_new < 1e-3 * phi_new
        t, z, phi = t_new, z_new, phi_new
        if done:
            break
        jac_a = prob.data_jacobian(t, z, basis)
    return t, z


def subspace_covariance(jac_t: np.ndarray, basis: np.ndarray, jac_e: np.ndarray | None = None,
                        inflation: float = 1.0) -> np.ndarray:
    """Error covariance of ``[t, e]`` for a MAP fit along ``basis`` only (and effect coordinates).

    Only the determined directions ``t = B a`` (and an effect's coordinates ``e``, flat
    prior) are fitted; the other directions ``U`` (the orthonormal complement of ``B``) stay
    at the prior mean. Their deviations ``b`` are then *not* learned from the data: their
    error has the prior covariance ``I``, not the posterior's ``(UᵀJᵀJU + I)⁻¹``, and the
    part of ``J U b`` the fitted columns can make leaks into ``a``. For the linearised model
    ``y = K θ + L b + n`` (``θ = [a, e]``, ``K = [J B, J_e]``, ``L = J U``, unit noise, prior
    precision ``P = diag(1_a, 0_e)``) the estimator ``θ̂ = A⁻¹ Kᵀ y``, ``A = KᵀK + P``, has
    ``cov(θ̂ - θ) = A⁻¹ + A⁻¹ G Gᵀ A⁻¹`` and ``cov(θ̂ - θ, b) = A⁻¹ G`` with ``G = Kᵀ L``; the error
    ``t̂ - t = B (â - a) - U b``. With every direction fitted (``U`` empty) this is the
    Laplace covariance ``(JᵀJ + I)⁻¹``; reporting that for a subspace fit shrank the
    intervals of parameters that load on undetermined directions by up to ``1/sqrt(1 + λ)``
    (``λ < LAMBDA_MIN``), i.e. up to half (issue 18: 0.88 coverage).

    Parameters
    ----------
    jac_t : ndarray, shape (n, p)
        Data Jacobian in all normalised coordinates ``t``.
    basis : ndarray, shape (p, d)
        Orthonormal fitted directions ``B``.
    jac_e : ndarray, shape (n, m), optional
        Data Jacobian in the effects' coordinates (fitted, flat prior).
    inflation : float
        Factor on the whole covariance (the gap when the residual exceeds noise).

    Returns
    -------
    ndarray, shape (p + m, p + m)
        Covariance of the errors of ``t`` then ``e``.
    """
    p, d = basis.shape
    je = np.zeros((jac_t.shape[0], 0)) if jac_e is None else jac_e
    m = je.shape[1]
    u = np.linalg.svd(basis, full_matrices=True)[0][:, d:] if d else np.eye(p)
    k = np.concatenate([jac_t @ basis, je], axis=1)
    a_inv = np.linalg.pinv(k.T @ k + np.diag(np.concatenate([np.ones(d), np.zeros(m)])))
    x = a_inv @ (k.T @ (jac_t @ u))  # cov(theta error, b)
    sig = np.block([[a_inv + x @ x.T, x], [x.T, np.eye(u.shape[1])]])
    w = np.block([[basis, np.zeros((p, m)), -u], [np.zeros((m, d)), np.eye(m), np.zeros((m, u.shape[1]))]])
    return inflation * (w @ sig @ w.T)


def calibrate(ev: Evaluator, base: RigParams, flow_m3h: float | None = None,
              temperature_c: float | None = None, n_iter: int = 6) -> Calibration:
    """MAP calibration of ``base``'s tolerance parameters against ``ev``'s observation.

    Parameters
    ----------
    ev : Evaluator
        Measured responses and their model evaluation (speed from the record).
    base : RigParams
        Nominal model of the unit (its rig, possibly with effects removed).
    flow_m3h, temperature_c : float, optional
        Known operating inputs; unknown ones become parameters (see :func:`parameters`).
    n_iter : int
        Most chord iterations of the fit in the determined directions (:func:`map_fit`).

    Returns
    -------
    Calibration
    """
    n0 = ev.n_evals
    pars = parameters(base, flow_m3h, temperature_c)
    prob = Problem(ev, base, pars, flow_m3h, temperature_c, int(base.controller.delay_samples))
    t0 = np.zeros(len(pars))
    _, margin = _choose_delay(prob, t0)
    J0 = prob.data_jacobian(t0)
    lam, V = np.linalg.eigh(J0.T @ J0)
    lam, V = lam[::-1], V[:, ::-1]
    n_det = int(np.sum(lam >= LAMBDA_MIN))
    basis = V[:, :n_det]
    fits = []  # the delay is profiled: a fit per whole-sample delay of the table, the best posterior kept
    for d in sorted(delay_options(prob), key=lambda d: d != prob.delay_samples):
        prob.delay_samples = d
        t, z = gauss_newton(prob, basis, t0, J0, n_iter)
        fits.append((objective(z, t) + delay_prior(prob), d, t, z))
    fits.sort(key=lambda f: f[0])
    by_delay = {d: tt for _, d, tt, _ in fits}
    _, prob.delay_samples, t, z = fits[0]
    margin = fits[1][0] - fits[0][0] if len(fits) > 1 else margin
    J1 = prob.data_jacobian(t, z)
    ev.anchor(*prob.model(t))  # the fast path exact at the estimate (the Jacobian is unchanged)
    t, z = map_fit(prob, basis, t, J1 @ basis, 3)  # polish with the Jacobian at the estimate
    cov = subspace_covariance(J1, basis, inflation=max(1.0, float(np.mean(np.abs(z) ** 2))))
    return Calibration(prob, t, cov, z, lam, V, n_det, margin, ev.n_evals - n0, basis, J1, by_delay, J0)


__all__ = ["IDENTIFIABLE_SD", "LAMBDA_MIN", "OP_FLOW", "OP_TEMPERATURE", "CalParameter", "Calibration", "Problem",
           "calibrate", "chord_fit", "delay_options", "delay_prior", "gauss_newton", "map_fit", "objective",
           "parameters", "subspace_covariance"]
