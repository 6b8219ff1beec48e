"""Near-degenerate mode clusters in first-order operating-point models.

First-order eigenvector perturbation rotates mode ``i`` towards mode ``k`` by
``E_ik = P_ik / (lambda_k - lambda_i)`` per unit coefficient change (``P = W dA V``). When
two eigenvalues nearly coincide, ``|E_ik| * |d theta|`` is no longer small and the
first-order model is wrong by far more than the change it predicts. The closed AMB loop
has such clusters by construction:

* the x and y axes of one bearing carry identical controller and amplifier states, so
  their slow integrator-like modes near ``z = 1`` and the computation-delay states near
  ``z = 0`` come in (near-)double eigenvalues, often as a complex pair with an imaginary
  part of 1e-6 that the seal's cross-coupling splits further;
* the eigenvectors of such a pair are nearly parallel (the loop's eigenvector matrix has
  a condition number of about 1e8), so ``P_ik`` itself carries the rounding of the
  finite-difference loop derivative amplified by that condition number.

Degenerate perturbation theory treats such a group as one block. The cluster's
invariant subspace is real (a cluster holds both members of each conjugate pair); in a
real orthonormal basis ``Q_C`` of it (:func:`cluster_basis`) the loop is a small dense
block ``A_C``, and the first-order dynamics there are ``M = A_C + sum_j d_j P_j[C, C]``,
diagonalised anew at every operating point (a piece's clusters are kept as one
block-diagonal matrix of about 24 modes, each diagonal block of 2-6 modes diagonalised on
its own, :mod:`amb_env.model.op_kernel`), while the
couplings between the cluster and every other mode stay first order (a Sylvester
equation instead of a division by the eigenvalue gap). LAPACK's real
solver returns real eigenvalues with an imaginary part of exactly zero and pairs as exact
conjugates: a near-defective pair may become two real modes or the other way round, and
the model then has one kept mode more or less than its base.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dgeev as _dgeev

from amb_env.model.op_kernel import DGEEV, cluster_modes

#: Two modes form a cluster when ``max_j |P_j,ik| |d theta_j| / |lambda_k - lambda_i|``
#: exceeds this over the piece's operating box: first order would rotate one eigenvector
#: onto the other by more than a tenth.
CLUSTER_COUPLING = 0.1
#: Two modes whose eigenvectors have a cosine above CLUSTER_COSINE and whose eigenvalues
#: (or one and the other's conjugate) lie within CLUSTER_GAP in the z-plane are near-defective:
#: one cluster.
CLUSTER_COSINE, CLUSTER_GAP = 0.9, 0.02


def find_clusters(lam: np.ndarray, Ps: list[np.ndarray], dtheta: np.ndarray, V: np.ndarray | None = None,
                  tau: float = CLUSTER_COUPLING) -> list[np.ndarray]:
    """Groups of full-loop modes whose first-order coupling exceeds ``tau``, or whose
    eigenvectors are nearly parallel (:data:`CLUSTER_COSINE`).

    Parameters
    ----------
    lam : ndarray, shape (N,), complex
        Eigenvalues of the full discrete loop.
    Ps : list of ndarray, shape (N, N), complex
        ``W dA_j V`` per impeller coefficient.
    dtheta : ndarray, shape (len(Ps),)
        Largest change of each coefficient over the operating box [its unit].
    V : ndarray, shape (n_phys, N), optional
        Right eigenvectors; two modes whose directions have a cosine above
        :data:`CLUSTER_COSINE` and nearly equal eigenvalues (:data:`CLUSTER_GAP`) are joined
        whatever their coupling (their separate contributions ``c b / (z - lambda)`` cancel,
        and any first-order error in one of them
        is amplified by that cancellation).
    tau : float
        Coupling above which two modes are joined.

    Returns
    -------
    list of ndarray
        Sorted full-loop indices of each cluster of two or more modes, each closed under
        complex conjugation.
    """
    n = lam.size
    parent = np.arange(n)

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = int(parent[a])
        return a

    def join(a: int, b: int) -> None:
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)

    gap = np.abs(lam[None, :] - lam[:, None])
    np.fill_diagonal(gap, np.inf)
    gap = np.maximum(gap, 1e-300)
    for P, d in zip(Ps, np.abs(dtheta), strict=True):
        for a, b in np.argwhere(np.abs(P) * d / gap > tau):
            join(int(a), int(b))
    if V is not None:  # near-defective: nearly equal eigenvalues (or one near the other's conjugate)
        U = V / np.linalg.norm(V, axis=0)
        cos = np.abs(U.conj().T @ U)
        near = np.minimum(np.abs(lam[None, :] - lam[:, None]), np.abs(lam[None, :] - np.conj(lam)[:, None]))
        np.fill_diagonal(cos, 0.0)
        for a, b in np.argwhere((cos > CLUSTER_COSINE) & (near < CLUSTER_GAP)):
            join(int(a), int(b))
    partner = np.array([int(np.argmin(np.abs(lam - np.conj(z)))) for z in lam])
    groups = [np.flatnonzero([root(i) == r for i in range(n)]) for r in sorted({root(i) for i in range(n)})]
    for g in groups:  # close every real cluster under conjugation
        if g.size > 1:
            for i in g:
                join(int(i), int(partner[i]))
    roots = [root(i) for i in range(n)]
    out = [np.flatnonzero(np.array(roots) == r) for r in sorted(set(roots))]
    return [g for g in out if g.size > 1]


def diagonal_blocks(pattern: np.ndarray) -> list[np.ndarray]:
    """The diagonal blocks of a square matrix with nonzero ``pattern``: the connected components
    of its graph, each as sorted indices, in the order of their first index."""
    from scipy.sparse.csgraph import connected_components

    _, label = connected_components(pattern | pattern.T, directed=False)
    return [np.flatnonzero(label == c) for c in range(int(label.max()) + 1)]


def cluster_basis(V_c: np.ndarray) -> np.ndarray:
    """A real orthonormal basis of the invariant subspace spanned by a cluster's eigenvectors.

    The eigenvectors of a near-defective group are nearly parallel (condition numbers of
    1e7 and more), so products in their coordinates cancel huge terms; an orthonormal basis
    of the same (real, since the group is closed under conjugation) subspace has none.
    """
    u, _, _ = np.linalg.svd(np.hstack([V_c.real, V_c.imag]), full_matrices=False)
    return u[:, : V_c.shape[1]]


@dataclass(frozen=True, eq=False)
class ModeCluster:
    """First-order data of one near-degenerate cluster, in a real orthonormal basis.

    Attributes
    ----------
    A : ndarray, shape (m, m), float
        The loop restricted to the cluster's invariant subspace (``W_C A Q_C``).
    P : ndarray, shape (n_theta, m, m), float
        ``W_C dA_j Q_C`` per coefficient.
    Bt, dBt : ndarray, shapes (m, n_in), (n_theta, m, n_in), float
        Inputs in the cluster's coordinates and their first-order change (couplings to
        the other modes).
    Ct, dCt : ndarray, shapes (n_out, m), (n_theta, n_out, m), float
        Outputs and their change.
    V, W : ndarray, shapes (n_phys, m), (m, n_phys), float
        The basis ``Q_C`` and the matching rows of the inverse.
    """

    A: np.ndarray
    P: np.ndarray
    Bt: np.ndarray
    dBt: np.ndarray
    Ct: np.ndarray
    dCt: np.ndarray
    V: np.ndarray
    W: np.ndarray

    _base: np.ndarray = field(init=False, repr=False)  # [A | Bt | Ct] flattened, real
    _deriv: np.ndarray = field(init=False, repr=False)  # (n_theta, K): their derivatives
    _bidx: np.ndarray = field(init=False, repr=False)  # the diagonal blocks' indices, block after block
    _bptr: np.ndarray = field(init=False, repr=False)  # block b is _bidx[_bptr[b]:_bptr[b + 1]]

    def __post_init__(self) -> None:
        # One layout for the three blocks an operating point changes, so that ``at`` makes one product:
        # the loop block A (m, m), the inputs Bt (m, n_in) and the outputs Ct (n_out, m). The basis V and
        # its inverse W do not change: they are not in the product (at n_phys ~ 100 they would be five
        # sixths of its data, all zero derivatives, read from memory at every model).
        n_theta = self.P.shape[0]
        parts, dparts = (self.A, self.Bt, self.Ct), (self.P, self.dBt, self.dCt)
        object.__setattr__(self, "_base", np.concatenate([x.ravel() for x in parts]))
        object.__setattr__(self, "_deriv", np.concatenate([x.reshape(n_theta, -1) for x in dparts], axis=1))
        blocks = diagonal_blocks((np.abs(self.A) + np.abs(self.P).sum(axis=0)) > 0)
        object.__setattr__(self, "_bidx", np.concatenate(blocks).astype(np.int64))
        object.__setattr__(self, "_bptr", np.cumsum([0] + [g.size for g in blocks]).astype(np.int64))

    def _blocks_at(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``M = A + sum_j d_j P_j``, ``[Bt | W]`` and ``[Ct ; V]`` at coefficient change ``d``."""
        m = self.A.shape[0]
        x = self._base + d @ self._deriv  # every first-order block in one product
        nb = m * (m + self.Bt.shape[1])
        return (x[: m * m].reshape(m, m), np.concatenate((x[m * m : nb].reshape(m, -1), self.W), axis=1),
                np.concatenate((x[nb:].reshape(-1, m), self.V), axis=0))

    def modes(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kept modes at coefficient change ``d``: ``lam`` (k,), rows ``[Bm | Wm]`` and
        columns ``[Cm ; Vm]``, from :func:`amb_env.model.op_kernel.cluster_modes` (compiled;
        :meth:`at` is the same in numpy)."""
        M, BW, CV = self._blocks_at(d)
        lam, left, right, info = cluster_modes(DGEEV, M, BW, CV, self._bidx, self._bptr,
                                               self.Bt.shape[1], self.Ct.shape[0])
        if info != 0:
            raise np.linalg.LinAlgError(f"ModeCluster.modes: dgeev did not converge (info = {info})")
        return lam, left, right

    def at(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The cluster's kept modes at coefficient change ``d``, in numpy (the reference of :meth:`modes`).

        Returns ``lam, Bm, Cm, Vm, Wm`` of the kept representatives (one per conjugate
        pair, ``Im > 0``, with output and right-eigenvector columns doubled, and each real
        mode with real data), in the folded storage of
        :class:`~amb_env.model.modal.DiscreteModalModel`, block after block.
        """
        n_in, n_out = self.Bt.shape[1], self.Ct.shape[0]
        M, BW, CV = self._blocks_at(d)
        lam, left, right = [], [], []
        for b in range(self._bptr.size - 1):
            idx = self._bidx[self._bptr[b] : self._bptr[b + 1]]
            # LAPACK's real form (dgeev): a pair's eigenvectors are R[:, j] +- 1j R[:, j + 1], the
            # member with Im > 0 first. With T = R S (S: blocks [[1, 1], [1j, -1j]]), the rows of
            # T^-1 are those of S^-1 R^-1: a pair's kept row is (Rinv[j] - 1j Rinv[j + 1]) / 2,
            # a real mode's Rinv[j]
            wr, wi, _, R, info = _dgeev(M[np.ix_(idx, idx)], compute_vl=0)
            if info != 0:
                raise np.linalg.LinAlgError(f"ModeCluster.at: dgeev did not converge (info = {info})")
            keep = np.flatnonzero(wi >= 0)
            pair = wi[keep] > 0
            nxt = np.minimum(keep + 1, wr.size - 1)  # a pair's second column (unused for real modes)
            im = np.where(pair, 1j, 0.0)
            L, Rt = np.linalg.solve(R, BW[idx]), CV[:, idx] @ R
            lam.append(wr[keep] + 1j * wi[keep])
            left.append((L[keep] - im[:, None] * L[nxt]) * np.where(pair, 0.5, 1.0)[:, None])  # T^-1 [Bt | W]
            right.append((Rt[:, keep] + im * Rt[:, nxt]) * np.where(pair, 2.0, 1.0))  # [Ct ; V] T
        Lk, Rk = np.concatenate(left), np.concatenate(right, axis=1)
        return np.concatenate(lam), Lk[:, :n_in], Rk[:n_out], Rk[n_out:], Lk[:, n_in:]

    def arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """The arrays under ``prefix`` (for an ``.npz`` file)."""
        return {f"{prefix}{k}": getattr(self, k) for k in _CLUSTER_FIELDS}

    @classmethod
    def from_arrays(cls, z: dict, prefix: str) -> ModeCluster:
        """Inverse of :meth:`arrays`."""
        return cls(*(np.asarray(z[f"{prefix}{k}"]) for k in _CLUSTER_FIELDS))


_CLUSTER_FIELDS = ("A", "P", "Bt", "dBt", "Ct", "dCt", "V", "W")
