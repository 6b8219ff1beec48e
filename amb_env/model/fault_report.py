"""What each fault does to the closed loop: mode shifts, the loose impeller's 1x change, and
the reduction error of every fault variant (keys of ``scripts/model_report.py --json``).

Modes are paired by the modal assurance criterion (MAC) of the closed-loop eigenvectors:
the full loops (no Ritz projection) of the reference and of a fault share one state
layout, so ``MAC = |v_r^H v_f|^2 / (|v_r|^2 |v_f|^2)`` compares mode shapes directly, and
an optimal assignment (``scipy.optimize.linear_sum_assignment`` on ``1 - MAC``) pairs them
one to one. Nearest frequency alone would swap the x/y pairs that a fault moves through
each other.
"""

from __future__ import annotations

import numpy as np

from amb_env.channels import FAULT_STATES, IDX_DISP, IDX_FORCE, IDX_TEST
from amb_env.model.analysis import freq_response
from amb_env.model.build import build_model, full_loop, resolve
from amb_env.model.joint import fit_unbalance_force
from amb_env.model.reduction import hinf_rel_error
from amb_env.model.rigs import RigParams

#: Band of the reduction error (as ``reduction_error`` of the model report) [Hz].
F_BAND = np.geomspace(1.0, 1000.0, 200)
#: Modes below this frequency are compared [Hz].
F_MODES_HZ = 1200.0
#: The faulted loop's modes are searched up to this frequency, so a mode pushed just above
#: ``F_MODES_HZ`` still finds its partner [Hz].
F_SEARCH_HZ = 1500.0


def _modes_with_vectors(sys, f_max_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frequencies [Hz], damping ratios [-] and eigenvectors of the oscillating modes below ``f_max_hz``."""
    z, V = np.linalg.eig(sys.A)
    sel = (z.imag > 1e-12) & (np.abs(z) > 1e-9)
    s = np.log(z[sel]) / sys.dt
    f = np.abs(s) / (2 * np.pi)
    keep = f < f_max_hz
    order = np.argsort(f[keep])
    return f[keep][order], (-s.real / np.abs(s))[keep][order], V[:, sel][:, keep][:, order]


def mode_shifts(rig_or_params: str | RigParams, state: str, severity: float = 1.0) -> list[dict]:
    """Each reference closed-loop mode below 1.2 kHz and its partner in fault ``state``.

    Returns
    -------
    list of dict
        ``reference_hz``, ``faulted_hz`` (``None`` without a partner of MAC >= 0.5),
        ``shift_rel`` (faulted / reference - 1), ``mac``, ``reference_damping``,
        ``faulted_damping``.
    """
    from scipy.optimize import linear_sum_assignment

    p = resolve(rig_or_params)
    fr, zr, Vr = _modes_with_vectors(full_loop(p, ritz=False), F_MODES_HZ)
    ff, zf, Vf = _modes_with_vectors(full_loop(p, state, severity, ritz=False), F_SEARCH_HZ)
    num = np.abs(Vr.conj().T @ Vf) ** 2
    mac = num / np.outer(np.sum(np.abs(Vr) ** 2, axis=0), np.sum(np.abs(Vf) ** 2, axis=0))
    rows, cols = linear_sum_assignment(1.0 - mac)
    partner = dict(zip(rows.tolist(), cols.tolist(), strict=True))
    out = []
    for i in range(fr.size):
        j = partner.get(i)
        ok = j is not None and mac[i, j] >= 0.5
        out.append(dict(reference_hz=float(fr[i]), faulted_hz=float(ff[j]) if ok else None,
                        shift_rel=float(ff[j] / fr[i] - 1.0) if ok else None,
                        mac=float(mac[i, j]) if j is not None else 0.0, reference_damping=float(zr[i]),
                        faulted_damping=float(zf[j]) if ok else None))
    return out


def reduction_error(rig_or_params: str | RigParams, state: str = "reference", severity: float = 1.0) -> float:
    """Relative H-infinity error of the reduced model on the test -> displacement block,
    1-1000 Hz, against the full FE loop (no Ritz projection, no truncation)."""
    p = resolve(rig_or_params)
    full = full_loop(p, state, severity, ritz=False)
    red = build_model(p, state, severity)
    return float(hinf_rel_error((full.A, full.B, full.C, full.D), red, F_BAND, rows=IDX_DISP, cols=IDX_TEST))


def fault_reduction_errors(rig_or_params: str | RigParams, severity: float = 1.0) -> dict[str, float]:
    """:func:`reduction_error` of every fault at ``severity``."""
    return {st: reduction_error(rig_or_params, st, severity) for st in FAULT_STATES[1:]}


def unbalance_response(rig_or_params: str | RigParams, state: str, severity: float, force: complex) -> np.ndarray:
    """1x displacement phasors of the four axes [m] under a rotating impeller force ``force``
    (complex amplitude of ``F_x + j F_y``, ``x = |F| cos(Omega t + arg F)``) at the nominal speed."""
    p = resolve(rig_or_params)
    sys = full_loop(p, state, severity)
    H = freq_response(sys, np.array([p.nominal.speed_rpm / 60.0]))[0][IDX_DISP, IDX_FORCE]
    return H @ np.array([force, -1j * force])


def loose_nut_unbalance_change(rig_or_params: str | RigParams, residual_force: complex, fit_phase_rad: float,
                               severities: tuple[float, ...] = (0.5, 1.0)) -> dict:
    """1x displacement change of a loose nut at ``severities``: the residual unbalance plus the
    impeller's shift on its fit, through the faulted loop, against the residual unbalance
    through the reference loop, at the nominal speed.

    Parameters
    ----------
    rig_or_params : str or RigParams
        Rig.
    residual_force : complex
        Residual unbalance force ``F_x + j F_y`` [N] (a run's, e.g.
        ``DisturbanceGenerator(...).coef1[0]``).
    fit_phase_rad : float
        Angular position of the fit shift [rad] (``loose_fit_phase(seed)``).
    severities : tuple of float
        loose_nut severities.

    Returns
    -------
    dict
        ``residual_force_n``, ``axis`` (of the largest reference response), and per
        severity (key ``"s=0.5"``): ``fit_force_n``, ``amplitude_ratio`` (RMS over the four
        axes, faulted / reference), ``phase_deg`` (phase change at ``axis``).
    """
    p = resolve(rig_or_params)
    x_ref = unbalance_response(p, "reference", 1.0, residual_force)
    axis = int(np.argmax(np.abs(x_ref)))
    out: dict = dict(residual_force_n=abs(residual_force), axis=axis)
    for s in severities:
        f_fit = float(fit_unbalance_force(p, p.nominal.speed_rpm, s)) * np.exp(1j * fit_phase_rad)
        x = unbalance_response(p, "loose_nut", s, residual_force + f_fit)
        out[f"s={s:g}"] = dict(fit_force_n=abs(f_fit), amplitude_ratio=float(np.linalg.norm(x) / np.linalg.norm(x_ref)),
                               phase_deg=float(np.degrees(np.angle(x[axis] / x_ref[axis]))))
    return out
