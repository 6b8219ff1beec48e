"""Synthetic lightly damped MIMO test systems for developing the detectors.

These stand in for a rig: a 4-input / 4-output modal system with a handful of lightly
damped modes between 50 Hz and 1 kHz, discretised with a zero-order hold. "Fault"
variants shift one mode's frequency and damping by a few percent, which is how the
paper's fault states act (multiplicative faults changing modal parameters).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import cont2discrete

from detectors.defaults import FS_HZ
from detectors.statespace import DiscreteStateSpace


@dataclass(frozen=True)
class ModalSpec:
    """Modal parameters of a synthetic system.

    Parameters
    ----------
    freqs_hz : tuple of float
        Undamped natural frequencies [Hz].
    zetas : tuple of float
        Modal damping ratios [-].
    n_io : int
        Number of inputs = outputs (axes).
    gain : float
        Static compliance scale [m/A].
    seed : int
        Seed for the random mode shapes.
    """

    freqs_hz: tuple[float, ...] = (80.0, 140.0, 285.0, 410.0, 640.0, 820.0)
    zetas: tuple[float, ...] = (0.05, 0.04, 0.02, 0.03, 0.02, 0.025)
    n_io: int = 4
    gain: float = 1e-5
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.freqs_hz) != len(self.zetas):
            raise ValueError("freqs_hz and zetas must have the same length")
        if min(self.freqs_hz) <= 0 or min(self.zetas) <= 0:
            raise ValueError("frequencies and damping ratios must be positive")

    def shifted(self, mode: int, df_rel: float, dzeta_rel: float = 0.0) -> ModalSpec:
        """Copy with mode ``mode`` moved by ``df_rel`` (relative) in frequency and damping."""
        f = list(self.freqs_hz)
        z = list(self.zetas)
        f[mode] *= 1 + df_rel
        z[mode] *= 1 + dzeta_rel
        return ModalSpec(tuple(f), tuple(z), self.n_io, self.gain, self.seed)


def modal_system(spec: ModalSpec, fs: float = FS_HZ) -> DiscreteStateSpace:
    """Build the discrete (ZOH) model of a modal system, output = displacement.

    Each mode ``i`` contributes ``phi_i phi_i^T / (s² + 2ζω s + ω²)`` scaled so that
    low modes dominate (compliance falls as 1/ω², the low-pass character of a
    process sensitivity function).

    Parameters
    ----------
    spec : ModalSpec
    fs : float
        Sample rate [Hz].

    Returns
    -------
    DiscreteStateSpace
        ``2 × n_modes`` states, ``n_io`` inputs [A] and outputs [m].
    """
    rng = np.random.default_rng(spec.seed)
    n_modes = len(spec.freqs_hz)
    phi = rng.standard_normal((spec.n_io, n_modes)) + 0.3
    w = 2 * np.pi * np.asarray(spec.freqs_hz)
    w0 = w[0]
    A = np.zeros((2 * n_modes, 2 * n_modes))
    B = np.zeros((2 * n_modes, spec.n_io))
    C = np.zeros((spec.n_io, 2 * n_modes))
    for i, (wi, zi) in enumerate(zip(w, spec.zetas, strict=True)):
        A[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = [[0.0, 1.0], [-(wi**2), -2 * zi * wi]]
        B[2 * i + 1] = phi[:, i] * w0**2 * spec.gain
        C[:, 2 * i] = phi[:, i]
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, np.zeros((spec.n_io, spec.n_io))), 1 / fs)
    return DiscreteStateSpace(Ad, Bd, Cd, Dd, 1 / fs)


def fault_family(
    base: ModalSpec | None = None,
    names: Sequence[str] = ("reference", "dry_run", "wear", "loose_nut"),
    shifts: Sequence[tuple[int, float, float]] = (
        (0, 0, 0),
        (2, -0.04, 0.3),
        (4, 0.03, 0.0),
        (1, -0.05, 0.2),
    ),
    fs: float = FS_HZ,
) -> dict[str, DiscreteStateSpace]:
    """A reference system and fault variants, each shifting one mode.

    Parameters
    ----------
    base : ModalSpec, optional
        Reference modal parameters (default :class:`ModalSpec()`).
    names : sequence of str
        Class names, in order.
    shifts : sequence of (mode, df_rel, dzeta_rel)
        Per class: which mode moves, by how much in frequency and in damping (relative).
    fs : float
        Sample rate [Hz].

    Returns
    -------
    dict
        Class name → discrete model.
    """
    base = ModalSpec() if base is None else base
    return {
        name: modal_system(base.shifted(m, df, dz), fs)
        for name, (m, df, dz) in zip(names, shifts, strict=True)
    }
