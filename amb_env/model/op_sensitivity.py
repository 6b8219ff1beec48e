"""First-order operating-point models: one exact model per unit variant, flow and temperature to first order.

Flow and water temperature enter the mechanics only through six impeller coefficients
``theta`` (:func:`~amb_env.model.plant.impeller_coefficients`: the seal's ``K, k, C, c,
M`` and the fluid added mass), and the closed loop is smooth in them. For one plant
variant (a unit, a fault at a severity, a speed) :func:`linearize` builds the exact
reduced model at the base point ``op0`` and the derivative of its modal data with respect
to ``theta``; :meth:`OperatingSensitivity.at` then gives the model at any other flow and
temperature of that speed in microseconds instead of a 60-90 ms build:

.. math::

    \\lambda_i(\\theta) = \\lambda_i + \\sum_j \\Delta\\theta_j\\,\\partial_j\\lambda_i, \\quad
    B_m(\\theta) = B_m + \\sum_j \\Delta\\theta_j\\,\\partial_j B_m, \\quad \\dots

**The derivatives** are those of the eigen-decomposition of the full discrete loop
``A = V \\Lambda W`` (all ``N`` modes, kept and residualised): with ``P = W (dA/d\\theta) V``,

* eigenvalues ``d\\lambda_i = P_ii``;
* modal inputs ``d(W B) = W dB - E (W B)`` and outputs ``d(C V) = dC V + (C V) E``, with
  ``E_ik = P_ik / (\\lambda_k - \\lambda_i)`` (``i != k``, 0 on the diagonal), the
  first-order eigenvector change;
* the static residual of the truncated modes, ``D + Re sum_d c_d b_d / (1 - \\lambda_d)``,
  differentiated term by term.

Together they are the exact first derivative of the transfer function, ``C (zI - A)^-1
dA (zI - A)^-1 B + ...`` (checked in ``tests/test_op_sensitivity.py``). The loop
derivatives ``dA, dB, dC, dD`` are forward differences of :func:`closed_loop_direct` with a
step of :data:`REL_STEP` of each coefficient (the loop is affine in the stiffness and
damping coefficients before sampling, so the difference is accurate far below the
linearisation error).

**Error.** What is left is second order in the coefficient change. Over the fleet world's
range (0.5-1.3 x nominal flow, 10-60 degC) the test -> displacement response differs from
an exact build by far less than the operating point changes it (numbers in
``docs/tolerances.md``, test in ``tests/test_op_sensitivity.py``). The physical-state maps
``Vm``, ``Wm`` (used only when a run switches variants mid-episode) stay the base model's.

**Near-degenerate modes.** ``E_ik`` grows when two eigenvalues nearly coincide (the x/y
pairs of a bending mode); :attr:`OperatingSensitivity.coupling` reports the largest one.
It is a diagnostic, not a gate: within such a pair the eigenvectors mix, but the pair's
joint input-output contribution stays smooth, and the error over the operating box is
what the tests bound. A first-order eigenvalue on or outside the unit circle makes
:meth:`OperatingSensitivity.at` refuse, and callers build that model exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np

from amb_env._io import atomic_write, cache_dir, cache_key
from amb_env.model.closed_loop import closed_loop_direct
from amb_env.model.modal import DiscreteModalModel
from amb_env.model.plant import IMPELLER_COEFFICIENTS, impeller_coefficients, ritz_basis
from amb_env.model.rigs import OperatingPoint, RigParams

__all__ = ["ACCEPT_ABS", "ACCEPT_REL", "BOX_CORNERS", "OperatingSensitivity", "PiecewiseSensitivity", "REL_STEP",
           "corner_errors",
           "first_order_error", "linearize", "variant_sensitivity"]

#: Forward-difference step of each impeller coefficient, relative to its base value.
REL_STEP = 1e-4
#: A variant's first order is accepted when, at every corner of the operating box, its error
#: is at most ACCEPT_ABS of the peak response or ACCEPT_REL x the operating point's effect.
ACCEPT_ABS, ACCEPT_REL = 2e-3, 0.3
#: Frequencies of that check [Hz].
CHECK_F_HZ = np.geomspace(20.0, 1000.0, 40)
_N_THETA = len(IMPELLER_COEFFICIENTS)


@dataclass(frozen=True, eq=False)
class OperatingSensitivity:
    """The exact model of one variant at ``theta0`` and its first derivatives in ``theta``.

    Attributes
    ----------
    base : DiscreteModalModel
        Exact reduced model at the base operating point.
    theta0 : ndarray, shape (6,)
        Impeller coefficients at the base point (:data:`~amb_env.model.plant.IMPELLER_COEFFICIENTS`).
    dlam : ndarray, shape (6, n), complex
    dBm : ndarray, shape (6, n, n_in), complex
    dCm : ndarray, shape (6, n_out, n), complex
    dD : ndarray, shape (6, n_out, n_in), float
        Derivatives of the modal data per coefficient (per unit of the coefficient).
    coupling : float
        Largest first-order eigenvector coupling ``|E_ik|`` over a change of half of each
        coefficient's base value [-] (a diagnostic, see the module docstring).
    check_error : float
        Largest error of the first order at the corners of the operating box
        (:data:`BOX_CORNERS`), relative to the peak response (:func:`corner_errors`).
    exact_only : bool
        The check failed (error above :data:`ACCEPT_ABS` and above :data:`ACCEPT_REL` x the
        operating point's own effect): callers build this variant's models exactly.
    """

    base: DiscreteModalModel
    theta0: np.ndarray
    dlam: np.ndarray
    dBm: np.ndarray
    dCm: np.ndarray
    dD: np.ndarray
    coupling: float = 0.0
    check_error: float = 0.0
    exact_only: bool = False

    def at(self, theta: np.ndarray, meta: dict | None = None) -> DiscreteModalModel:
        """The first-order model at impeller coefficients ``theta`` (the base itself at ``theta0``).

        Raises
        ------
        ValueError
            If a first-order eigenvalue lies on or outside the unit circle.
        """
        d = np.asarray(theta, dtype=float) - self.theta0
        if not d.any():
            return self.base
        b = self.base
        lam = b.lam + d @ self.dlam
        real = b.lam.imag == 0
        lam = np.where(real, lam.real + 0j, lam)  # a real mode stays real (its derivative is real)
        if np.any(np.abs(lam) >= 1.0):
            raise ValueError(f"OperatingSensitivity.at: first-order eigenvalue |z| = {np.abs(lam).max():.6f} "
                             ">= 1 at theta = {theta!r}; build the model exactly")
        meta = dict(b.meta, **(meta or {}))

        def step(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
            return x + (d @ dx.reshape(dx.shape[0], -1)).reshape(x.shape)

        return DiscreteModalModel(lam=lam, Bm=step(b.Bm, self.dBm), Cm=step(b.Cm, self.dCm),
                                  D=step(np.asarray(b.D, float), self.dD), Vm=b.Vm, Wm=b.Wm, dt=b.dt,
                                  inputs=b.inputs, outputs=b.outputs, meta=meta)

    def arrays(self) -> dict[str, np.ndarray]:
        """The derivative arrays (for an ``.npz`` file; the base model is stored apart)."""
        return dict(theta0=self.theta0, dlam=self.dlam, dBm=self.dBm, dCm=self.dCm, dD=self.dD,
                    coupling=np.array(self.coupling), check_error=np.array(self.check_error),
                    exact_only=np.array(self.exact_only))

    @classmethod
    def from_arrays(cls, base: DiscreteModalModel, z: dict) -> OperatingSensitivity:
        """Inverse of :meth:`arrays`; checks the shapes against ``base``."""
        n, (n_out, n_in) = base.lam.size, np.shape(base.D)
        want = dict(theta0=(_N_THETA,), dlam=(_N_THETA, n), dBm=(_N_THETA, n, n_in), dCm=(_N_THETA, n_out, n),
                    dD=(_N_THETA, n_out, n_in))
        for k, shape in want.items():
            if np.shape(z[k]) != shape:
                raise ValueError(f"sensitivity array {k!r} has shape {np.shape(z[k])}, expected {shape}")
        return cls(base, np.asarray(z["theta0"], float), np.asarray(z["dlam"]), np.asarray(z["dBm"]),
                   np.asarray(z["dCm"]), np.asarray(z["dD"], float), float(z["coupling"]),
                   float(z["check_error"]), bool(z["exact_only"]))


def _match(lam_full: np.ndarray, lam_keep: np.ndarray) -> np.ndarray:
    """Index in ``lam_full`` of every kept eigenvalue (the same matrix, so they coincide to rounding)."""
    idx = np.array([int(np.argmin(np.abs(lam_full - z))) for z in lam_keep], dtype=np.int64)
    err = np.abs(lam_full[idx] - lam_keep)
    if np.any(err > 1e-7 * np.maximum(np.abs(1 - lam_keep), 1e-6)) or len(set(idx.tolist())) != idx.size:
        raise ValueError("linearize: the reduced model's modes are not modes of the full loop "
                         f"(largest mismatch {err.max():.3e}); was it built from these parameters?")
    return idx


def _dropped(lam: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Full-loop modes the reduced model residualises (neither kept nor a kept pair's partner)."""
    partners = [int(np.argmin(np.abs(lam - np.conj(lam[j])))) for j in keep if lam[j].imag != 0]
    return np.setdiff1d(np.arange(lam.size), np.concatenate([keep, np.array(partners, np.int64)]))


def linearize(params: RigParams, op0: OperatingPoint, base: DiscreteModalModel, basis: np.ndarray,
              h_scale: np.ndarray | None = None) -> OperatingSensitivity:
    """Derivatives of ``base`` (the reduced model of ``params`` at ``op0``) in the impeller coefficients.

    Parameters
    ----------
    params : RigParams
        The variant's parameters (a unit with its fault applied).
    op0 : OperatingPoint
        Base operating point; ``base`` is the exact model there.
    base : DiscreteModalModel
        The exact reduced model (from :func:`~amb_env.model.build.build_model`).
    basis : ndarray
        The Ritz basis the model was projected on (the unit's reference basis).
    h_scale : ndarray, shape (6,), optional
        Scale of each coefficient for the difference step (default: ``|theta0|``; pass the
        unfaulted unit's values so that a dry-run variant with no seal still gets a step).
    """
    theta0 = impeller_coefficients(params, op0)
    scale = np.abs(theta0) if h_scale is None else np.abs(np.asarray(h_scale, float))
    if np.any(scale <= 0):
        scale = np.where(scale > 0, scale, np.max(scale) if np.max(scale) > 0 else 1.0)
    loop0 = closed_loop_direct(params, op0, basis=basis, check=False, theta=theta0)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (loop0.A, loop0.B, loop0.C, loop0.D))
    lam, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    Bt, Ct = W @ B, C @ V
    keep = _match(lam, base.lam)
    drop = _dropped(lam, keep)
    fold = np.where(base.lam.imag != 0, 2.0, 1.0)
    gap = lam[None, :] - lam[:, None]  # gap[i, k] = lam_k - lam_i
    np.fill_diagonal(gap, 1.0)
    n, n_out, n_in = base.lam.size, C.shape[0], B.shape[1]
    out = dict(dlam=np.zeros((_N_THETA, n), complex), dBm=np.zeros((_N_THETA, n, n_in), complex),
               dCm=np.zeros((_N_THETA, n_out, n), complex), dD=np.zeros((_N_THETA, n_out, n_in)))
    Ps, dBs, dCs, dDs = [], [], [], []
    for j in range(_N_THETA):
        h = REL_STEP * scale[j]
        th = theta0.copy()
        th[j] += h
        lp = closed_loop_direct(params, op0, basis=basis, check=False, theta=th)
        dA, dB, dC, dDm = ((np.asarray(m, float) - m0) / h for m, m0 in zip((lp.A, lp.B, lp.C, lp.D), (A, B, C, D),
                                                                             strict=True))
        Ps.append(W @ dA @ V)
        dBs.append(dB)
        dCs.append(dC)
        dDs.append(dDm)
    coupling = 0.0
    for j in range(_N_THETA):
        P = Ps[j]
        E = P / gap
        np.fill_diagonal(E, 0.0)
        coupling = max(coupling, float(max(np.abs(E[keep]).max(), np.abs(E[:, keep]).max()) * 0.5 * scale[j]))
        dlam = np.diag(P)
        dBt = W @ dBs[j] - E @ Bt
        dCt = dCs[j] @ V + Ct @ E
        out["dlam"][j] = np.where(base.lam.imag == 0, dlam[keep].real, dlam[keep])
        out["dBm"][j] = dBt[keep]
        out["dCm"][j] = dCt[:, keep] * fold
        r = 1.0 / (1.0 - lam[drop])
        out["dD"][j] = dDs[j] + np.real((dCt[:, drop] * r) @ Bt[drop] + (Ct[:, drop] * r) @ dBt[drop]
                                        + (Ct[:, drop] * (dlam[drop] * r * r)) @ Bt[drop])
    return OperatingSensitivity(base, theta0, out["dlam"], out["dBm"], out["dCm"], out["dD"], coupling=coupling)


def _load_sensitivity(path, base: DiscreteModalModel) -> OperatingSensitivity | None:
    try:
        with np.load(path) as z:
            return OperatingSensitivity.from_arrays(base, {k: z[k] for k in z.files})
    except (OSError, ValueError, KeyError):
        path.unlink(missing_ok=True)
        return None


#: The fleet world's operating box: flow / nominal flow [-] and water temperature [degC].
FLOW_BOX_REL, TEMPERATURE_BOX_C = (0.5, 1.3), (10.0, 60.0)
#: Refinements of a failing box: split in flow, flow, then temperature, then flow again.
SPLITS = ("flow", "flow", "temperature", "flow")

Box = tuple[float, float, float, float]  # flow_lo, flow_hi [-], temperature_lo, temperature_hi [degC]


@dataclass(frozen=True, eq=False)
class PiecewiseSensitivity:
    """A variant's first-order models over the operating box, refined where one is not enough.

    ``pieces``: ``(box, sensitivity)`` pairs covering the box; each sensitivity is anchored at
    its box's centre and passed its check at the box's corners, or is ``exact_only`` (the
    refinement ran out: that part of the box is built exactly).
    """

    pieces: tuple[tuple[Box, OperatingSensitivity], ...]

    def piece(self, flow_rel: float, temperature_c: float) -> OperatingSensitivity:
        """The piece whose box holds the operating point (the nearest box outside the range)."""
        def dist(b: Box) -> float:
            return (max(b[0] - flow_rel, 0.0, flow_rel - b[1]) / 0.1
                    + max(b[2] - temperature_c, 0.0, temperature_c - b[3]) / 10.0)
        return min(self.pieces, key=lambda p: dist(p[0]))[1]

    @property
    def exact_share(self) -> float:
        """Fraction of the box's area built exactly [-]."""
        area = [(b[1] - b[0]) * (b[3] - b[2]) for b, _ in self.pieces]
        return sum(a for a, (_, s) in zip(area, self.pieces, strict=True) if s.exact_only) / sum(area)


def variant_sensitivity(unit_params: RigParams, state: str, severity: float, speed_rpm: float,
                        use_disk_cache: bool = True) -> PiecewiseSensitivity:
    """The first-order operating-point models of one variant of a unit at one speed.

    One model anchored at the centre of the operating box (:data:`FLOW_BOX_REL` x
    :data:`TEMPERATURE_BOX_C`), checked at the box's corners; a box that fails is split
    (:data:`SPLITS`) and each half gets its own anchored, checked model, down to the last
    split, after which a failing box is ``exact_only``. Cached in memory
    (:func:`functools.lru_cache` of 4096 variants) and each piece on disk (``opsens_*.npz``
    beside the models, keyed like them and on the box).
    """
    return _variant_sensitivity(unit_params, state, float(severity), float(speed_rpm), bool(use_disk_cache))


@lru_cache(maxsize=4096)
def _variant_sensitivity(unit_params: RigParams, state: str, severity: float, speed_rpm: float,
                         use_disk: bool) -> PiecewiseSensitivity:
    def refine(box: Box, depth: int) -> list[tuple[Box, OperatingSensitivity]]:
        sens = _piece(unit_params, state, severity, speed_rpm, box, use_disk)
        if not sens.exact_only or depth == len(SPLITS):
            return [(box, sens)]
        q0, q1, t0, t1 = box
        if SPLITS[depth] == "flow":
            qm = round(0.5 * (q0 + q1), 6)
            halves: tuple[Box, Box] = ((q0, qm, t0, t1), (qm, q1, t0, t1))
        else:
            tm = round(0.5 * (t0 + t1), 6)
            halves = ((q0, q1, t0, tm), (q0, q1, tm, t1))
        return refine(halves[0], depth + 1) + refine(halves[1], depth + 1)

    return PiecewiseSensitivity(tuple(refine((*FLOW_BOX_REL, *TEMPERATURE_BOX_C), 0)))


def _piece(unit_params: RigParams, state: str, severity: float, speed_rpm: float, box: Box,
           use_disk: bool) -> OperatingSensitivity:
    """One anchored, checked first-order model of ``box`` (disk cached)."""
    from amb_env.constants import CACHE_VERSIONS
    from amb_env.model.build import build_model
    from amb_env.model.faults import apply_fault

    q_n = unit_params.nominal.flow_m3h
    op0 = OperatingPoint(speed_rpm, round(0.5 * (box[0] + box[1]) * q_n, 9), 0.5 * (box[2] + box[3]))
    base = build_model(unit_params, state, severity, speed_rpm=speed_rpm, flow_m3h=op0.flow_m3h,
                       temperature_c=op0.temperature_c, use_disk_cache=use_disk)
    params = apply_fault(unit_params, state, severity) if state != "reference" else unit_params
    # the model schema is part of the key: a model-building change invalidates these too
    key = cache_key("opsens", params, op0, box, base.lam.size, CACHE_VERSIONS["model"])
    path = cache_dir() / f"opsens_{key}.npz"
    if use_disk and path.exists():
        got = _load_sensitivity(path, base)
        if got is not None:
            return got
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1, user_api="blas"):  # small matrices: see amb_env.model.build._build_direct
        sens = linearize(params, op0, base, ritz_basis(unit_params),
                         h_scale=impeller_coefficients(unit_params, op0))
        corners = tuple((q, t) for q in box[:2] for t in box[2:])
        rows = corner_errors(sens, params, ritz_basis(unit_params), CHECK_F_HZ, corners)
        ok = all(r["error"] <= max(ACCEPT_ABS, ACCEPT_REL * r["effect"]) for r in rows)
        sens = replace(sens, check_error=max((r["error"] for r in rows), default=0.0), exact_only=not ok)
    if use_disk:
        try:
            arrays: dict[str, Any] = sens.arrays()
            atomic_write(path, lambda fh: np.savez(fh, **arrays))
        except OSError:
            pass  # a read-only cache only costs speed
    return sens


#: Corners of the fleet world's operating box (flow / nominal flow [-], temperature [degC]).
BOX_CORNERS: tuple[tuple[float, float], ...] = ((0.5, 10.0), (0.5, 60.0), (1.3, 10.0), (1.3, 60.0))


def _loop_frf(params: RigParams, op: OperatingPoint, basis: np.ndarray, f_hz: np.ndarray) -> np.ndarray:
    """Test -> displacement response of the unreduced loop, shape (n_f, 4, 4)."""
    lp = closed_loop_direct(params, op, basis=basis, check=False)
    A, B, C, D = (np.asarray(m) for m in (lp.A, lp.B, lp.C, lp.D))
    eye = np.eye(A.shape[0])
    return np.array([(C @ np.linalg.solve(np.exp(2j * np.pi * f * lp.dt) * eye - A, B) + D)[:4, :4]
                     for f in f_hz])


def corner_errors(sens: OperatingSensitivity, params: RigParams, basis: np.ndarray, f_hz: np.ndarray,
                  corners: tuple[tuple[float, float], ...] = BOX_CORNERS) -> list[dict]:
    """First-order model ``sens`` of ``params`` against the unreduced loop at each of ``corners``.

    Returns, per corner, ``error`` = max over ``f_hz`` and the test -> displacement block of
    ``|H_first_order - H_loop|`` and ``effect`` = ``|H_loop(op) - H_loop(op0)|`` (``op0``: the
    model's anchor), both divided by the peak ``|H_loop(op)|`` [-] (``error`` includes the base
    model's reduction error).
    """
    meta = sens.base.meta
    speed, qn = float(meta.get("speed_rpm", params.nominal.speed_rpm)), params.nominal.flow_m3h
    op0 = OperatingPoint(speed, float(meta.get("flow_m3h", qn)), float(meta.get("temperature_c", 20.0)))
    ref = _loop_frf(params, op0, basis, f_hz)
    out = []
    for q, t in corners:
        op = OperatingPoint(speed, q * qn, t)
        theta = impeller_coefficients(params, op)
        if not np.any(theta != sens.theta0):
            out.append(dict(flow_rel=q, temperature_c=t, error=0.0, effect=0.0))
            continue
        exact = _loop_frf(params, op, basis, f_hz)
        try:
            lin = sens.at(theta).frequency_response(f_hz)[:, :4, :4]
            err = float(np.abs(lin - exact).max())
        except ValueError:  # a first-order pole on the unit circle
            err = float("inf")
        peak = float(np.abs(exact).max())
        out.append(dict(flow_rel=q, temperature_c=t, error=err / peak, effect=float(np.abs(exact - ref).max()) / peak))
    return out


def first_order_error(unit_params: RigParams, state: str, severity: float, speed_rpm: float,
                      f_hz: np.ndarray, corners: tuple[tuple[float, float], ...] = BOX_CORNERS) -> list[dict]:
    """:func:`corner_errors` of the variant's first-order models (:func:`variant_sensitivity`)
    at each operating point of ``corners``, each from the piece that holds it (``exact``: the
    piece is built exactly, its error is the reduction error only and is not evaluated)."""
    from amb_env.model.faults import apply_fault

    params = apply_fault(unit_params, state, severity) if state != "reference" else unit_params
    pw = variant_sensitivity(unit_params, state, severity, speed_rpm)
    out = []
    for q, t in corners:
        sens = pw.piece(q, t)
        if sens.exact_only:
            out.append(dict(flow_rel=q, temperature_c=t, error=0.0, effect=0.0, exact=True))
        else:
            out += [dict(r, exact=False) for r in corner_errors(sens, params, ritz_basis(unit_params), f_hz, ((q, t),))]
    return out
