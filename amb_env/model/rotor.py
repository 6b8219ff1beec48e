"""Timoshenko beam finite elements and rigid disks for the pump shaft.

Each node has 4 DOF, ordered ``(x, y, phi_x, phi_y)``: translations [m] and the
cross-section rotations [rad] in the x-z and y-z planes (``phi_x ~ dx/dz``). With this
convention both bending planes use the same planar element matrices, and the spin
couples them through the skew-symmetric gyroscopic matrix ``G``:

.. math:: M \\ddot q + (D + \\Omega G) \\dot q + K q = F

Element matrices follow Przemieniecki / Friswell et al., *Dynamics of Rotating
Machines* (2010), ch. 5: shear parameter ``Phi = 12 E I / (kappa G A L^2)``, consistent
translational and rotary inertia including the shear terms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DOF_PER_NODE = 4


@dataclass(frozen=True)
class ShaftElement:
    """A uniform hollow or solid shaft segment between two neighbouring nodes.

    Parameters
    ----------
    length : float
        Element length [m].
    d_outer, d_inner : float
        Outer and inner diameter [m].
    E : float
        Young's modulus [Pa].
    G : float
        Shear modulus [Pa].
    rho : float
        Density [kg/m^3].
    stiffness_factor : float
        Multiplier on ``E`` and ``G`` (1 for an intact shaft; < 1 models a compliant
        joint such as a loosened shaft nut).
    """

    length: float
    d_outer: float
    d_inner: float = 0.0
    E: float = 2.1e11
    G: float = 8.1e10
    rho: float = 7850.0
    stiffness_factor: float = 1.0

    def __post_init__(self) -> None:
        for name in ("length", "d_outer", "E", "G", "rho", "stiffness_factor"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"ShaftElement.{name} = {value!r}: must be finite and > 0")
        if not 0 <= self.d_inner < self.d_outer:
            raise ValueError(
                f"ShaftElement.d_inner = {self.d_inner!r}: must satisfy 0 <= d_inner < d_outer "
                f"({self.d_outer!r})"
            )

    @property
    def area(self) -> float:
        """Cross-section area [m^2]."""
        return np.pi / 4 * (self.d_outer**2 - self.d_inner**2)

    @property
    def I(self) -> float:
        """Diametral second moment of area [m^4]."""
        return np.pi / 64 * (self.d_outer**4 - self.d_inner**4)

    @property
    def kappa(self) -> float:
        """Shear coefficient of a (hollow) circular section (Cowper 1966, nu = 0.3)."""
        nu = 0.3
        r = self.d_inner / self.d_outer
        num = 6 * (1 + nu) * (1 + r**2) ** 2
        den = (7 + 6 * nu) * (1 + r**2) ** 2 + (20 + 12 * nu) * r**2
        return num / den

    @property
    def mass(self) -> float:
        """Element mass [kg]."""
        return self.rho * self.area * self.length

    def phi(self, shear: bool = True) -> float:
        """Shear deformation parameter ``12 E I / (kappa G A L^2)`` (0 without shear)."""
        if not shear:
            return 0.0
        return 12 * self.E * self.I / (self.kappa * self.G * self.area * self.length**2)

    def planar_K(self, shear: bool = True) -> np.ndarray:
        """Planar stiffness matrix for DOF ``(w1, phi1, w2, phi2)`` [N/m, N, N m]."""
        L, P = self.length, self.phi(shear)
        EI = self.E * self.I * self.stiffness_factor
        k = EI / (L**3 * (1 + P))
        return k * np.array(
            [
                [12, 6 * L, -12, 6 * L],
                [6 * L, (4 + P) * L**2, -6 * L, (2 - P) * L**2],
                [-12, -6 * L, 12, -6 * L],
                [6 * L, (2 - P) * L**2, -6 * L, (4 + P) * L**2],
            ]
        )

    def planar_M(self, shear: bool = True, rotary: bool = True) -> np.ndarray:
        """Planar consistent mass matrix (translational + rotary inertia) [kg, kg m^2]."""
        return self._M_trans(shear) + (self._M_rot(shear) if rotary else 0.0)

    def _M_trans(self, shear: bool) -> np.ndarray:
        L, P = self.length, self.phi(shear)
        m1 = 13 / 35 + 7 * P / 10 + P**2 / 3
        m2 = (11 / 210 + 11 * P / 120 + P**2 / 24) * L
        m3 = 9 / 70 + 3 * P / 10 + P**2 / 6
        m4 = -(13 / 420 + 3 * P / 40 + P**2 / 24) * L
        m5 = (1 / 105 + P / 60 + P**2 / 120) * L**2
        m6 = -(1 / 140 + P / 60 + P**2 / 120) * L**2
        mat = np.array([[m1, m2, m3, m4], [m2, m5, -m4, m6], [m3, -m4, m1, -m2], [m4, m6, -m2, m5]])
        return self.rho * self.area * L / (1 + P) ** 2 * mat

    def _M_rot(self, shear: bool) -> np.ndarray:
        L, P = self.length, self.phi(shear)
        r1 = 6 / 5
        r2 = (1 / 10 - P / 2) * L
        r3 = (2 / 15 + P / 6 + P**2 / 3) * L**2
        r4 = (-1 / 30 - P / 6 + P**2 / 6) * L**2
        mat = np.array([[r1, r2, -r1, r2], [r2, r3, -r2, r4], [-r1, -r2, r1, -r2], [r2, r4, -r2, r3]])
        return self.rho * self.I / (L * (1 + P) ** 2) * mat

    def planar_G(self, shear: bool = True) -> np.ndarray:
        """Planar gyroscopic block: twice the rotary inertia (polar = 2 x diametral)."""
        return 2.0 * self._M_rot(shear)


@dataclass(frozen=True)
class Disk:
    """A rigid disk at a node (impeller, bearing lamination, sensor target, nut).

    Parameters
    ----------
    node : int
        0-based node index.
    mass : float
        Mass [kg].
    Ip : float
        Polar moment of inertia [kg m^2].
    Id : float
        Diametral moment of inertia [kg m^2].
    name : str
        Label.
    """

    node: int
    mass: float
    Ip: float
    Id: float
    name: str = ""

    def __post_init__(self) -> None:
        for name in ("mass", "Ip", "Id"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"Disk({self.name}).{name} = {value!r}: must be finite and >= 0")




def plane_indices(n0: int, plane: str) -> list[int]:
    """Global DOF indices ``(w1, phi1, w2, phi2)`` of element ``n0`` in plane 'x' or 'y'."""
    w, p = (0, 2) if plane == "x" else (1, 3)
    return [n0 * 4 + w, n0 * 4 + p, (n0 + 1) * 4 + w, (n0 + 1) * 4 + p]


@dataclass(frozen=True)
class RotorMatrices:
    """Global rotor matrices, all of shape (n_dof, n_dof); ``G`` is per rad/s of spin."""

    M: np.ndarray
    K: np.ndarray
    G: np.ndarray

    @property
    def n_dof(self) -> int:
        return self.M.shape[0]


def assemble(elements: tuple[ShaftElement, ...], disks: tuple[Disk, ...], *, shear: bool = True,
             rotary: bool = True) -> RotorMatrices:
    """Assemble the free-free rotor: ``len(elements) + 1`` nodes, 4 DOF each.

    Parameters
    ----------
    elements : tuple of ShaftElement
        Consecutive shaft elements; element ``e`` joins nodes ``e`` and ``e + 1``.
    disks : tuple of Disk
        Rigid disks at nodes.
    shear, rotary : bool
        Include shear deformation and rotary inertia (``False`` gives Euler-Bernoulli).
    """
    n_nodes = len(elements) + 1
    n = n_nodes * DOF_PER_NODE
    M, K, G = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    for e, el in enumerate(elements):
        Me, Ke, Ge = el.planar_M(shear, rotary), el.planar_K(shear), el.planar_G(shear)
        ix, iy = plane_indices(e, "x"), plane_indices(e, "y")
        for idx in (ix, iy):
            M[np.ix_(idx, idx)] += Me
            K[np.ix_(idx, idx)] += Ke
        # Gyroscopic coupling of the planes: skew-symmetric, slopes couple x <-> y.
        G[np.ix_(ix, iy)] += Ge
        G[np.ix_(iy, ix)] -= Ge
    for d in disks:
        if not 0 <= d.node < n_nodes:
            raise ValueError(f"Disk({d.name}).node = {d.node}: must be in [0, {n_nodes - 1}]")
        add_disk(M, G, d, d.node * 4)
    return RotorMatrices(M=M, K=K, G=G)


def add_disk(M: np.ndarray, G: np.ndarray, d: Disk, b: int) -> None:
    """Add rigid disk ``d`` on the DOF ``b .. b + 3`` (x, y, phi_x, phi_y) of ``M`` and ``G``, in place."""
    M[b, b] += d.mass
    M[b + 1, b + 1] += d.mass
    M[b + 2, b + 2] += d.Id
    M[b + 3, b + 3] += d.Id
    G[b + 2, b + 3] += d.Ip
    G[b + 3, b + 2] -= d.Ip


def free_free_bending_hz(elements: tuple[ShaftElement, ...], disks: tuple[Disk, ...], n: int = 3,
                         **kw: bool) -> np.ndarray:
    """First ``n`` free-free bending frequencies at 0 rpm [Hz] (one plane; rigid modes skipped)."""
    from scipy.linalg import eigh

    rm = assemble(elements, disks, **kw)
    ix = np.arange(rm.n_dof).reshape(-1, 4)[:, [0, 2]].ravel()
    w2 = eigh(rm.K[np.ix_(ix, ix)], rm.M[np.ix_(ix, ix)], eigvals_only=True)
    w2 = np.sort(w2)[2 : 2 + n]  # skip the translation and tilt rigid-body modes
    return np.sqrt(np.clip(w2, 0, None)) / (2 * np.pi)
