"""Closed-loop analysis used by the model report: sensitivity, modes, stability, Campbell.

ISO 14839-3 zone limits of the peak output sensitivity (as commonly quoted for the
standard; check them against your copy): zone A below 3.0 (9.5 dB), B below 4.0
(12 dB), C below 5.0 (14 dB), D above.
"""

from __future__ import annotations

import numpy as np

from amb_env.channels import FAULT_STATES, IDX_DISP, IDX_NOISE, IDX_TEST
from amb_env.model.build import full_loop, resolve
from amb_env.model.closed_loop import UnstableLoopError
from amb_env.model.rigs import RigParams

ISO_14839_ZONES = (("A", 3.0), ("B", 4.0), ("C", 5.0))


def iso_zone(peak: float) -> str:
    """ISO 14839-3 zone of a peak sensitivity magnitude."""
    for zone, limit in ISO_14839_ZONES:
        if peak < limit:
            return zone
    return "D"


def freq_response(sys, f_hz: np.ndarray) -> np.ndarray:
    """Discrete frequency response ``H(e^{j w dt})``, shape (n_f, n_out, n_in)."""
    A, B, C, D = sys.A, sys.B, sys.C, sys.D
    n = A.shape[0]
    out = np.empty((len(f_hz), C.shape[0], B.shape[1]), dtype=complex)
    for k, f in enumerate(f_hz):
        z = np.exp(2j * np.pi * f * sys.dt)
        out[k] = C @ np.linalg.solve(z * np.eye(n) - A, B) + D
    return out


def sensitivity(sys, f_hz: np.ndarray) -> np.ndarray:
    """Output sensitivity per axis ``|S_aa(f)|``, sensor noise -> measured displacement; (n_f, 4)."""
    H = freq_response(sys, f_hz)[:, IDX_DISP, IDX_NOISE]
    return np.abs(np.diagonal(H, axis1=1, axis2=2))


def process_sensitivity(sys, f_hz: np.ndarray) -> np.ndarray:
    """Test signal -> measured displacement response, (n_f, 4, 4) [m/A]."""
    return freq_response(sys, f_hz)[:, IDX_DISP, IDX_TEST]


def modes(sys, f_max_hz: float = 1500.0) -> list[dict]:
    """Closed-loop natural frequencies [Hz] and damping ratios of the modes below ``f_max_hz``."""
    z = np.linalg.eigvals(sys.A)
    z = z[(z.imag > 1e-12) & (np.abs(z) > 1e-9)]
    s = np.log(z) / sys.dt
    wn = np.abs(s)
    out = [{"f_hz": float(w / (2 * np.pi)), "damping": float(-si.real / w)} for si, w in zip(s, wn, strict=True)]
    return sorted((m for m in out if m["f_hz"] < f_max_hz), key=lambda m: m["f_hz"])


def stable_on_grid(params: str | RigParams, speeds_rpm=tuple(range(0, 3001, 250)),
                   states=FAULT_STATES) -> tuple[bool, list[str]]:
    """Closed-loop stability of every state at severity 1 on a speed grid."""
    p = resolve(params)
    failures = []
    for st in states:
        for n in speeds_rpm:
            try:
                full_loop(p, st, 1.0, speed_rpm=n)
            except UnstableLoopError as exc:
                failures.append(f"{st} @ {n} rpm: {exc}")
    return not failures, failures


def campbell(params: str | RigParams, speeds_rpm: np.ndarray, f_max_hz: float = 1500.0) -> list[list[dict]]:
    """Closed-loop modes (reference state) at each speed."""
    p = resolve(params)
    return [modes(full_loop(p, speed_rpm=float(n), check=False), f_max_hz) for n in speeds_rpm]
