"""Modal transformation and truncation of the discrete closed loop.

The full loop ``x[k+1] = A x[k] + B u[k]`` is diagonalised with right eigenvectors ``V``
and left eigenvectors ``W = V^-1``. Each mode's weight is its peak contribution to the
input-output behaviour over the evaluation band (1 Hz .. 1 kHz by default), with every
input and output scaled by the full model's own peak gain on that channel so that
currents, forces and displacements count alike, and measured as the error that
residualising the mode would leave. The heaviest modes are kept until
``n_states`` real states are reached (a conjugate pair counts twice); the rest are
residualised with their DC gain ``c b / (1 - lambda)``, which keeps the static behaviour
exact. See :class:`amb_env.model.modal.DiscreteModalModel` for the folded storage.
"""

from __future__ import annotations

import numpy as np

from amb_env.model.loop_frf import state_space_frf
from amb_env.model.modal import DiscreteModalModel

BAND_HZ = (1.0, 1000.0)


def _channel_scales(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, z: np.ndarray):
    """Peak |H| per input column and per output row of the full model on the grid ``z``."""
    peaks = np.abs(state_space_frf(A, B, C, D, z)).max(axis=0)
    peaks = np.where(peaks > 0, peaks, 1.0)
    return 1.0 / np.sqrt(peaks.max(axis=0)), 1.0 / np.sqrt(peaks.max(axis=1))


def modal_reduce(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float, *,
                 n_states: int = 44, band_hz: tuple[float, float] = BAND_HZ,
                 meta: dict | None = None) -> DiscreteModalModel:
    """Reduce a discrete real system to ``n_states`` modal states (see module docstring).

    Parameters
    ----------
    A, B, C, D : ndarray
        Full discrete system.
    dt : float
        Sample time [s].
    n_states : int
        Real states to keep (pairs count 2).
    band_hz : tuple
        Band in which the modal contributions are weighed [Hz].
    """
    lam, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    Bt, Ct = W @ B, C @ V
    z = np.exp(2j * np.pi * np.geomspace(*band_hz, 120) * dt)
    su, sy = _channel_scales(A, B, C, D, z[::4])
    upper = lam.imag >= 0  # one representative per pair, plus real modes
    pair = lam.imag != 0  # LAPACK returns real eigenvalues with imag exactly 0
    # weight = the error that residualising the mode would cause, |c b| |1/(z-l) - 1/(1-l)|,
    # taken as the larger of two relative figures: on the test-signal -> displacement
    # block (the process sensitivity) and on all channels, each scaled by its peak
    resid = np.max(np.abs(1.0 / (z[:, None] - lam[None, :]) - 1.0 / (1.0 - lam[None, :])), axis=0)
    Cs, Bs = Ct * sy[:, None], Bt * su[None, :]
    w_all = np.linalg.norm(Cs, axis=0) * np.linalg.norm(Bs, axis=1) * resid
    w_ts = np.linalg.norm(Cs[:4], axis=0) * np.linalg.norm(Bs[:, :4], axis=1) * resid
    weight = np.maximum(w_all / w_all.max(), w_ts / w_ts.max())
    weight = np.where(upper, weight, -np.inf)
    keep = _select(lam, upper, pair, weight, n_states)
    keep_arr = np.array(sorted(keep, key=lambda j: (abs(np.angle(lam[j])), -abs(lam[j]))))
    drop = np.setdiff1d(np.arange(lam.size), np.concatenate([keep_arr, _conj_partners(lam, keep_arr)]))
    D_res = D + np.real(Ct[:, drop] @ (Bt[drop] / (1.0 - lam[drop])[:, None]))
    fold = np.where(pair[keep_arr], 2.0, 1.0)
    lam_keep = np.where(pair[keep_arr], lam[keep_arr], lam[keep_arr].real + 0j)  # real modes: imag exactly 0
    return DiscreteModalModel(
        lam=lam_keep, Bm=Bt[keep_arr].astype(complex), Cm=Ct[:, keep_arr] * fold,
        D=np.asarray(D_res, dtype=float), Vm=V[:, keep_arr] * fold, Wm=W[keep_arr].astype(complex), dt=dt,
        meta=dict(meta or {}, n_states_full=int(A.shape[0])),
    )


def _select(lam: np.ndarray, upper: np.ndarray, pair: np.ndarray, weight: np.ndarray, n_states: int) -> list[int]:
    """Heaviest modes up to ``n_states`` real states, keeping repeated eigenvalues together.

    Without gyroscopics the x and y planes have equal eigenvalues; their eigenvectors are
    any basis of a shared eigenspace, so keeping one and dropping the other would cut
    that space in half. Such clusters (relative distance < 1e-6) are kept or dropped whole.
    """
    cand = [j for j in np.argsort(-weight) if upper[j]]
    keep: list[int] = []
    taken: set[int] = set()
    count = 0
    for j in cand:
        if j in taken:
            continue
        scale = max(abs(1.0 - lam[j]), 1e-12)
        group = [k for k in cand if k not in taken and abs(lam[k] - lam[j]) < 1e-6 * scale]
        size = sum(2 if pair[k] else 1 for k in group)
        taken.update(group)
        if count + size > n_states:
            continue
        keep += group
        count += size
        if count == n_states:
            break
    return keep


def _conj_partners(lam: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Indices of the conjugate partners of the kept complex modes."""
    out = []
    for j in keep:
        if lam[j].imag != 0:
            out.append(int(np.argmin(np.abs(lam - np.conj(lam[j])))))
    return np.array(out, dtype=int)


def hinf_rel_error(full: tuple, red: DiscreteModalModel, f_hz: np.ndarray, rows=slice(0, 4),
                   cols=slice(0, 4)) -> float:
    """``max_f sigma_max(H_red - H_full) / max_f sigma_max(H_full)`` on a sub-block."""
    A, B, C, D = full
    n = A.shape[0]
    Hr = red.frequency_response(f_hz)[:, rows, cols]
    num = den = 0.0
    for k, f in enumerate(f_hz):
        zk = np.exp(2j * np.pi * f * red.dt)
        Hf = (C @ np.linalg.solve(zk * np.eye(n) - A, B) + D)[rows, cols]
        num = max(num, float(np.linalg.norm(Hr[k] - Hf, 2)))
        den = max(den, float(np.linalg.norm(Hf, 2)))
    return num / den


def scaled_rel_error(full: tuple, red: DiscreteModalModel, f_hz: np.ndarray, Hf: np.ndarray | None = None) -> float:
    """Largest relative error over all channels, each channel scaled by its own peak gain.

    ``Hf``: the full model's response on ``f_hz`` if already known (shape (n_f, n_out, n_in)).
    """
    if Hf is None:
        A, B, C, D = full
        Hf = state_space_frf(A, B, C, D, np.exp(2j * np.pi * np.asarray(f_hz) * red.dt))
    Hr = red.diagonal_response(f_hz)
    peak = np.maximum(np.abs(Hf).max(axis=0), 1e-300)
    rows = np.sqrt(peak.max(axis=1))[:, None]
    cols = np.sqrt(peak.max(axis=0))[None, :]
    return float(np.max(np.abs(Hr - Hf) / (rows * cols)))


def reduce_to_tolerance(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float, *,
                        n_min: int = 52, tol: float = 5e-3, step: int = 6, meta: dict | None = None,
                        band_hz: tuple[float, float] = BAND_HZ) -> DiscreteModalModel:
    """Fewest modal states (from ``n_min``, in steps of ``step``) within ``tol`` on every channel.

    Effects that add dynamics (eddy-current lag, extra delay) need more states than the
    as-built rig; the count adapts instead of being fixed.
    """
    f = np.geomspace(*band_hz, 40)
    n = min(n_min, A.shape[0])
    Hf = None  # the full model's response, once
    while True:
        red = modal_reduce(A, B, C, D, dt, n_states=n, band_hz=band_hz, meta=meta)
        if n >= A.shape[0]:
            return red
        if Hf is None:
            Hf = state_space_frf(A, B, C, D, np.exp(2j * np.pi * f * dt))
        if scaled_rel_error((A, B, C, D), red, f, Hf) <= tol:
            return red
        n = min(n + step, A.shape[0])
