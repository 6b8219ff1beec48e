"""The first-order model of one plant variant about one operating point.

Flow and water temperature enter the mechanics only through six impeller coefficients
``theta`` (:func:`~amb_env.model.plant.impeller_coefficients`: the seal's ``K, k, C, c,
M`` and the fluid added mass), and the closed loop is smooth in them. :func:`linearize`
builds, from the exact reduced model at the anchor ``op0``, the derivative of its modal
data with respect to ``theta``; :meth:`OperatingSensitivity.at` then gives the model at
any other flow and temperature of that speed in microseconds instead of a 60-90 ms build:

.. math::

    \\lambda_i(\\theta) = \\lambda_i + \\sum_j \\Delta\\theta_j\\,\\partial_j\\lambda_i, \\quad
    B_m(\\theta) = B_m + \\sum_j \\Delta\\theta_j\\,\\partial_j B_m, \\quad \\dots

**The derivatives** are those of the eigen-decomposition of the full discrete loop
``A = V \\Lambda W`` (all ``N`` modes, kept and residualised): with ``P = W (dA/d\\theta) V``,

* eigenvalues ``d\\lambda_i = P_ii``;
* modal inputs ``d(W B) = W dB - E (W B)`` and outputs ``d(C V) = dC V + (C V) E``, with
  ``E_ik = P_ik / (\\lambda_k - \\lambda_i)`` (``i != k``, 0 on the diagonal), the
  first-order eigenvector change;
* physical-state maps ``dV = V E`` and ``dW = -E W`` (used when a run switches variants);
* the static residual of the truncated modes, ``D + Re sum_d c_d b_d / (1 - \\lambda_d)``,
  differentiated term by term.

Together they are the exact first derivative of the transfer function, ``C (zI - A)^-1
dA (zI - A)^-1 B + ...`` (checked in ``tests/test_op_sensitivity.py``). The loop
derivatives ``dA, dB, dC, dD`` are forward differences of :func:`closed_loop_direct` with a
step of :data:`REL_STEP` of each coefficient (the loop is affine in the stiffness and
damping coefficients before sampling, so the difference is accurate far below the
linearisation error).

**Near-degenerate modes** (:mod:`amb_env.model.op_clusters`). Where two eigenvalues nearly
coincide, ``E_ik`` is large and eigenvector perturbation fails; such modes form a cluster
whose small block ``diag(lambda_C) + sum_j d_j P_j[C, C]`` is diagonalised anew at each
operating point (degenerate perturbation theory), with first-order couplings to every
other mode. A first-order eigenvalue on or outside the unit circle makes
:meth:`OperatingSensitivity.at` refuse, and callers build that model exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from amb_env.model.closed_loop import closed_loop_direct
from amb_env.model.modal import DiscreteModalModel
from amb_env.model.op_clusters import ModeCluster, cluster_basis, find_clusters
from amb_env.model.op_kernel import assemble
from amb_env.model.plant import IMPELLER_COEFFICIENTS, impeller_coefficients
from amb_env.model.rigs import OperatingPoint, RigParams

__all__ = ["OperatingSensitivity", "REL_STEP", "linearize"]

#: Forward-difference step of each impeller coefficient, relative to its base value.
REL_STEP = 1e-4
N_THETA = len(IMPELLER_COEFFICIENTS)
_FIELDS = ("theta0", "dlam", "dBm", "dCm", "dD", "dVm", "dWm")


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
    dVm : ndarray, shape (6, n_phys, n), complex
    dWm : ndarray, shape (6, n, n_phys), complex
        Derivatives of the modal data per coefficient (per unit of the coefficient); zero
        for the kept modes of a cluster.
    clusters : tuple of ModeCluster
        Near-degenerate groups, evaluated by :meth:`ModeCluster.at`.
    cluster_pos : tuple of ndarray
        Positions in ``base``'s kept modes of each cluster's kept representatives.
    check_error : float
        Largest error of the first order at the corners of its operating box, relative to
        each channel block's peak response (:func:`amb_env.model.op_sensitivity.corner_errors`);
        for a box that failed, the error at its first failing corner.
    exact_only : bool
        The check failed: callers build this variant's models exactly.
    """

    base: DiscreteModalModel
    theta0: np.ndarray
    dlam: np.ndarray
    dBm: np.ndarray
    dCm: np.ndarray
    dD: np.ndarray
    dVm: np.ndarray
    dWm: np.ndarray
    clusters: tuple[ModeCluster, ...] = ()
    cluster_pos: tuple[np.ndarray, ...] = ()
    check_error: float = 0.0
    exact_only: bool = False
    _fused: np.ndarray = field(init=False, repr=False)  # (6, K): dlam, dBm, dCm, dVm, dWm side by side
    _fused_slices: tuple[slice, ...] = field(init=False, repr=False)
    _rest: np.ndarray = field(init=False, repr=False)
    _offsets: np.ndarray = field(init=False, repr=False)  # start of dlam, dBm, dCm, dVm, dWm in _fused
    _rest_fused: np.ndarray = field(init=False, repr=False)  # (6, K_rest): _fused's columns of the rest modes
    _rest_base: tuple = field(init=False, repr=False)  # the base's lam, Bm, Cm, Vm, Wm of the rest modes
    _rest_offsets: np.ndarray = field(init=False, repr=False)  # _offsets of that compact layout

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
        D = np.asarray(b.D, float) + (d @ self.dD.reshape(N_THETA, -1)).reshape(np.shape(b.D))
        if len(self.clusters) <= 1:  # one compiled call (amb_env.model.op_kernel), the arithmetic of _modes
            n_in, n_out, n_phys = b.Bm.shape[1], b.Cm.shape[0], b.Vm.shape[0]
            lam_c, left, right = self.clusters[0].modes(d) if self.clusters else \
                (np.zeros(0, complex), np.zeros((0, n_in + n_phys), complex), np.zeros((n_out + n_phys, 0), complex))
            lam_r, Bm_r, Cm_r, Vm_r, Wm_r = self._rest_base
            lam, Bm, Cm, Vm, Wm = assemble(lam_r, Bm_r, Cm_r, Vm_r, Wm_r, d @ self._rest_fused, self._rest_offsets,
                                           np.arange(lam_r.size), lam_c, left, right, n_in, n_out)
        else:
            lam, Bm, Cm, Vm, Wm = self._modes(d, d @ self._fused)  # every complex derivative in one product
        if np.any(np.abs(lam) >= 1.0):
            raise ValueError(f"OperatingSensitivity.at: first-order eigenvalue |z| = {np.abs(lam).max():.6f} "
                             f">= 1 at theta = {theta!r}; build the model exactly")
        return DiscreteModalModel(lam=lam, Bm=Bm, Cm=Cm, D=D, Vm=Vm, Wm=Wm, dt=b.dt, inputs=b.inputs,
                                  outputs=b.outputs, meta=dict(b.meta, **(meta or {})))

    def __post_init__(self) -> None:
        # one (6, K) array holds the complex derivatives, the fields are views of it: ``at`` makes
        # a single product instead of five, with no second copy in memory
        parts = (self.dlam, self.dBm, self.dCm, self.dVm, self.dWm)
        sizes = np.cumsum([0] + [p[0].size for p in parts])
        fused = np.concatenate([np.asarray(p, complex).reshape(N_THETA, -1) for p in parts], axis=1)
        slices = tuple(slice(int(a), int(e)) for a, e in zip(sizes[:-1], sizes[1:], strict=True))
        for name, p, sl in zip(("dlam", "dBm", "dCm", "dVm", "dWm"), parts, slices, strict=True):
            object.__setattr__(self, name, fused[:, sl].reshape(p.shape))
        object.__setattr__(self, "_fused", fused)
        object.__setattr__(self, "_fused_slices", slices)
        rest = np.setdiff1d(np.arange(self.base.lam.size), np.concatenate(self.cluster_pos)) if self.cluster_pos \
            else np.arange(self.base.lam.size)
        object.__setattr__(self, "_rest", rest)  # the kept modes outside every cluster
        object.__setattr__(self, "_offsets", np.array([sl.start for sl in slices], dtype=np.int64))
        # the compiled path reads only the rest modes' derivatives (a cluster's are zero and it holds most
        # modes): their columns of _fused, laid out as _fused is for a model of the rest modes alone
        b, r = self.base, rest
        base_r = (b.lam[r], b.Bm[r], b.Cm[:, r], b.Vm[:, r], b.Wm[r])
        object.__setattr__(self, "_rest_base", tuple(np.ascontiguousarray(x) for x in base_r))
        pos = [np.arange(x.size).reshape(x.shape) for x in (b.lam, b.Bm, b.Cm, b.Vm, b.Wm)]  # flat positions
        cols = [pos[0][r], pos[1][r], pos[2][:, r], pos[3][:, r], pos[4][r]]  # of the rest modes' entries
        starts = np.cumsum([0] + [c.size for c in cols])
        object.__setattr__(self, "_rest_offsets", starts[:5].astype(np.int64))
        object.__setattr__(self, "_rest_fused", np.ascontiguousarray(
            fused[:, np.concatenate([sl.start + c.ravel() for sl, c in zip(slices, cols, strict=True)])]))

    def _modes(self, d: np.ndarray, step: np.ndarray):
        """``lam, Bm, Cm, Vm, Wm`` at coefficient change ``d`` (``step = d @ _fused``), in numpy."""
        b = self.base
        lam, Bm, Cm, Vm, Wm = (x + step[sl].reshape(x.shape)
                               for x, sl in zip((b.lam, b.Bm, b.Cm, b.Vm, b.Wm), self._fused_slices, strict=True))
        lam = np.where(b.lam.imag == 0, lam.real + 0j, lam)  # a real mode stays real (its derivative is real)
        return self._with_clusters(d, lam, Bm, Cm, Vm, Wm) if self.clusters else (lam, Bm, Cm, Vm, Wm)

    def _with_clusters(self, d, lam, Bm, Cm, Vm, Wm):
        """Replace each cluster's kept modes by its re-diagonalised block (their count may change)."""
        rest = self._rest
        parts = [(lam[rest], Bm[rest], Cm[:, rest], Vm[:, rest], Wm[rest])]
        parts += [c.at(d) for c in self.clusters]
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                np.concatenate([p[2] for p in parts], axis=1), np.concatenate([p[3] for p in parts], axis=1),
                np.concatenate([p[4] for p in parts]))

    def arrays(self) -> dict[str, np.ndarray]:
        """The derivative arrays (for an ``.npz`` file; the base model is stored apart)."""
        out = {k: getattr(self, k) for k in _FIELDS}
        out.update(check_error=np.array(self.check_error), exact_only=np.array(self.exact_only),
                   n_clusters=np.array(len(self.clusters)))
        for i, (c, pos) in enumerate(zip(self.clusters, self.cluster_pos, strict=True)):
            out.update(c.arrays(f"c{i}_"), **{f"c{i}_pos": pos})
        return out

    @classmethod
    def from_arrays(cls, base: DiscreteModalModel, z: dict) -> OperatingSensitivity:
        """Inverse of :meth:`arrays`; checks the shapes against ``base``."""
        n, (n_out, n_in), n_phys = base.lam.size, np.shape(base.D), base.Vm.shape[0]
        want = dict(theta0=(N_THETA,), dlam=(N_THETA, n), dBm=(N_THETA, n, n_in), dCm=(N_THETA, n_out, n),
                    dD=(N_THETA, n_out, n_in), dVm=(N_THETA, n_phys, n), dWm=(N_THETA, n, n_phys))
        for k, shape in want.items():
            if k not in z or np.shape(z[k]) != shape:
                got = np.shape(z[k]) if k in z else None
                raise ValueError(f"sensitivity array {k!r} has shape {got}, expected {shape}")
        nc = int(z["n_clusters"])
        a = [np.asarray(z[k]) for k in _FIELDS]
        return cls(base, a[0], a[1], a[2], a[3], a[4], a[5], a[6],
                   clusters=tuple(ModeCluster.from_arrays(z, f"c{i}_") for i in range(nc)),
                   cluster_pos=tuple(np.asarray(z[f"c{i}_pos"], np.int64) for i in range(nc)),
                   check_error=float(z["check_error"]), exact_only=bool(z["exact_only"]))


def _match(lam_full: np.ndarray, lam_keep: np.ndarray) -> np.ndarray:
    """Index in ``lam_full`` of every kept eigenvalue (the same matrix, so they coincide to rounding)."""
    idx = np.array([int(np.argmin(np.abs(lam_full - z))) for z in lam_keep], dtype=np.int64)
    err = np.abs(lam_full[idx] - lam_keep)
    # a near-defective pair's eigenvalues are determined only to about sqrt(eps) of |A|: two
    # decompositions of the same loop (another BLAS thread count) may differ by 1e-7
    if np.any(err > 1e-5 * np.maximum(np.abs(1 - lam_keep), 1e-2)) or len(set(idx.tolist())) != idx.size:
        raise ValueError("linearize: the reduced model's modes are not modes of the full loop "
                         f"(largest mismatch {err.max():.3e}); was it built from these parameters?")
    return idx


def _partners(lam: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Conjugate partner of each complex mode in ``idx``."""
    return np.array([int(np.argmin(np.abs(lam - np.conj(lam[j])))) for j in idx if lam[j].imag != 0], np.int64)


def _align(lam: np.ndarray, V: np.ndarray, keep: np.ndarray, base: DiscreteModalModel) -> np.ndarray:
    """``V`` with each kept eigenvector (and its conjugate partner) scaled to ``base``'s own.

    An eigenvector is defined up to a complex factor, and two decompositions of the loop
    (this one and the one ``base`` was reduced with: another process, another BLAS thread
    count) may pick factors that differ, e.g. by a sign. The derivatives must be in
    ``base``'s normalisation, or ``Bm + d dBm`` mixes two of them.
    """
    V = V.copy()
    fold = np.where(base.lam.imag != 0, 2.0, 1.0)
    for i, k in enumerate(keep.tolist()):
        v = V[:, k]
        s = np.vdot(v, base.Vm[:, i] / fold[i]) / np.vdot(v, v)
        V[:, k] = v * s
        if lam[k].imag != 0:
            q = int(np.argmin(np.abs(lam - np.conj(lam[k]))))
            V[:, q] = np.conj(V[:, k])
    return V


def _loop_derivatives(params: RigParams, op0: OperatingPoint, basis: np.ndarray, theta0: np.ndarray,
                      scale: np.ndarray):
    """The loop at ``theta0`` and forward differences of its matrices per coefficient."""
    loop0 = closed_loop_direct(params, op0, basis=basis, check=False, theta=theta0)
    mats0 = tuple(np.asarray(m, dtype=float) for m in (loop0.A, loop0.B, loop0.C, loop0.D))
    diffs = []
    for j in range(N_THETA):
        h = REL_STEP * scale[j]
        th = theta0.copy()
        th[j] += h
        lp = closed_loop_direct(params, op0, basis=basis, check=False, theta=th)
        diffs.append(tuple((np.asarray(m, float) - m0) / h for m, m0 in zip((lp.A, lp.B, lp.C, lp.D), mats0,
                                                                               strict=True)))
    return mats0, diffs


def linearize(params: RigParams, op0: OperatingPoint, base: DiscreteModalModel, basis: np.ndarray,
              h_scale: np.ndarray | None = None, dtheta: np.ndarray | None = None) -> OperatingSensitivity:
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
    dtheta : ndarray, shape (6,), optional
        Largest change of each coefficient the model will be used for (default: half of the
        step scale); sets which modes form clusters (:func:`~amb_env.model.op_clusters.find_clusters`).
    """
    theta0 = impeller_coefficients(params, op0)
    scale = np.abs(theta0) if h_scale is None else np.abs(np.asarray(h_scale, float))
    if np.any(scale <= 0):
        scale = np.where(scale > 0, scale, np.max(scale) if np.max(scale) > 0 else 1.0)
    (A, B, C, D), diffs = _loop_derivatives(params, op0, basis, theta0, scale)
    lam, V = np.linalg.eig(A)
    keep = _match(lam, base.lam)
    V = _align(lam, V, keep, base)
    kept_all = np.union1d(keep, _partners(lam, keep))
    drop = np.setdiff1d(np.arange(lam.size), kept_all)
    W = np.linalg.inv(V)
    found = find_clusters(lam, [W @ dA @ V for dA, _, _, _ in diffs],
                          0.5 * scale if dtheta is None else np.asarray(dtheta, float), V)
    # a cluster across the kept/truncated border stays first order (the corner check judges it)
    groups = [g for g in found if np.isin(g, kept_all).all() or not np.isin(g, kept_all).any()]
    for g in groups:  # the block basis: eigenvectors, and an orthonormal basis per cluster
        V[:, g] = cluster_basis(V[:, g])
    W = np.linalg.inv(V)
    T = W @ A @ V  # block diagonal: lam on the scalar modes, a dense block per cluster
    Bt, Ct = W @ B, C @ V
    Ps = [W @ dA @ V for dA, _, _, _ in diffs]
    kept_groups = [g for g in groups if np.isin(g, kept_all).all()]
    fold = np.where(base.lam.imag != 0, 2.0, 1.0)
    n, n_out, n_in, n_phys = base.lam.size, C.shape[0], B.shape[1], A.shape[0]
    out = dict(dlam=np.zeros((N_THETA, n), complex), dBm=np.zeros((N_THETA, n, n_in), complex),
               dCm=np.zeros((N_THETA, n_out, n), complex), dD=np.zeros((N_THETA, n_out, n_in)),
               dVm=np.zeros((N_THETA, n_phys, n), complex), dWm=np.zeros((N_THETA, n, n_phys), complex))
    R = np.linalg.inv(np.eye(drop.size) - T[np.ix_(drop, drop)])  # static gain of the truncated block
    dBts, dCts = [], []
    for j, (P, E, (_, dB, dC, dDm)) in enumerate(zip(Ps, _rotations(lam, T, Ps, groups, drop), diffs, strict=True)):
        dBt, dCt = W @ dB - E @ Bt, dC @ V + Ct @ E
        dBts.append(dBt)
        dCts.append(dCt)
        out["dlam"][j] = np.where(base.lam.imag == 0, np.diag(P)[keep].real, np.diag(P)[keep])
        out["dBm"][j], out["dCm"][j] = dBt[keep], dCt[:, keep] * fold
        out["dVm"][j], out["dWm"][j] = (V @ E)[:, keep] * fold, -(E @ W)[keep]
        # residual Re C_d (I - T_dd)^-1 B_d of the truncated modes, differentiated as one block
        Cr = Ct[:, drop] @ R
        out["dD"][j] = dDm + np.real(dCt[:, drop] @ R @ Bt[drop] + Cr @ dBt[drop]
                                     + Cr @ P[np.ix_(drop, drop)] @ R @ Bt[drop])
    mcs, pos = [], []
    # all kept clusters evaluated as one block-diagonal block: one small eigenproblem per model
    for g in [np.concatenate(kept_groups)] if kept_groups else []:
        # only each cluster's own block: the couplings between two clusters are in E already
        own = np.zeros((g.size, g.size), bool)
        at = np.cumsum([0] + [h.size for h in kept_groups])
        for a, b in zip(at[:-1], at[1:], strict=True):
            own[a:b, a:b] = True
        mcs.append(ModeCluster(A=T[np.ix_(g, g)].real * own, P=np.array([P[np.ix_(g, g)] * own for P in Ps]).real,
                               Bt=Bt[g].real, dBt=np.array([x[g] for x in dBts]).real, Ct=Ct[:, g].real,
                               dCt=np.array([x[:, g] for x in dCts]).real, V=V[:, g].real, W=W[g].real))
        pos.append(np.flatnonzero(np.isin(keep, g)))
        for k in ("dlam", "dBm", "dWm"):  # kept-mode axis first
            out[k][:, pos[-1]] = 0.0
        for k in ("dCm", "dVm"):  # kept-mode axis last
            out[k][:, :, pos[-1]] = 0.0
    return OperatingSensitivity(base, theta0, out["dlam"], out["dBm"], out["dCm"], out["dD"], out["dVm"],
                                out["dWm"], clusters=tuple(mcs), cluster_pos=tuple(pos))


def _rotations(lam: np.ndarray, T: np.ndarray, Ps: list[np.ndarray], groups: list[np.ndarray],
               drop: np.ndarray) -> list[np.ndarray]:
    """First-order change ``E`` of the block basis (``V -> V (I + E)``) for each perturbation ``P``.

    Between blocks ``a != b`` it solves ``T_a E_ab - E_ab T_b = -P_ab``: for two scalar modes
    ``E_ab = P_ab / (lam_b - lam_a)``, with a cluster's dense block a small linear or
    Sylvester equation (batched over the modes and the coefficients). Zero inside a block
    and between two truncated modes (the truncated set is differentiated as one block).
    """
    n, nj = lam.size, len(Ps)
    gap = lam[None, :] - lam[:, None]  # gap[a, b] = lam_b - lam_a
    np.fill_diagonal(gap, 1.0)
    Es = [P / gap for P in Ps]
    P3 = np.stack(Ps, axis=-1)  # (n, n, nj)
    is_drop = np.isin(np.arange(n), drop)
    in_group = np.zeros(n, bool)
    for g in groups:
        in_group[g] = True
    for g in groups:
        scal = np.flatnonzero(~in_group & ~(is_drop & is_drop[g[0]]))
        M = lam[scal, None, None] * np.eye(g.size) - T[np.ix_(g, g)][None]  # (K, m, m)
        right = np.linalg.solve(M, np.moveaxis(P3[np.ix_(g, scal)], 1, 0))  # E[g, k] = M_k^-1 P[g, k]
        left = -np.linalg.solve(np.swapaxes(M, 1, 2), P3[np.ix_(scal, g)])  # E[k, g] = -P[k, g] M_k^-1
        for h in groups:
            if h is g or (is_drop[g[0]] and is_drop[h[0]]):
                continue
            # T_g X - X T_h = -P_gh  <=>  (I (x) T_g - T_h^T (x) I) vec(X) = -vec(P_gh), column-major vec
            K = np.kron(np.eye(h.size), T[np.ix_(g, g)]) - np.kron(T[np.ix_(h, h)].T, np.eye(g.size))
            rhs = -P3[np.ix_(g, h)].reshape(g.size * h.size, nj, order="F")
            X = np.linalg.solve(K, rhs).reshape(g.size, h.size, nj, order="F")
            for j in range(nj):
                Es[j][np.ix_(g, h)] = X[:, :, j]
        for j in range(nj):
            Es[j][np.ix_(g, scal)] = right[:, :, j].T
            Es[j][np.ix_(scal, g)] = left[:, :, j]
    for E in Es:
        np.fill_diagonal(E, 0.0)
        E[np.ix_(drop, drop)] = 0.0
        for g in groups:
            E[np.ix_(g, g)] = 0.0
    return Es
