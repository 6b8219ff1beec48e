"""Locate disagreement: z-scores, Benjamini-Hochberg bands, normalised chi^2."""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2

from amb_env.discrepancy.frf import Observation


def zscores(obs: Observation, predicted: np.ndarray) -> np.ndarray:
    """Complex z = (measured - model) / sigma, shape (K, C); ``2 |z|^2 ~ chi^2(2)``."""
    return (obs.value - predicted) / obs.sigma


def gap(z: np.ndarray) -> float:
    """Normalised chi^2 ``mean |z|^2`` [-]; about 1 when consistent with noise."""
    return float(np.mean(np.abs(z) ** 2))


def flagged(z: np.ndarray, q: float = 0.01) -> np.ndarray:
    """Bins x channels rejected by Benjamini-Hochberg at FDR ``q``, bool (K, C)."""
    p = chi2.sf(2 * np.abs(z) ** 2, 2).ravel()
    order = np.argsort(p)
    m = p.size
    ok = p[order] <= q * np.arange(1, m + 1) / m
    n_rej = (np.flatnonzero(ok).max() + 1) if ok.any() else 0
    out = np.zeros(m, bool)
    out[order[:n_rej]] = True
    return out.reshape(z.shape)


def bands(obs: Observation, z: np.ndarray, q: float = 0.01) -> list[dict]:
    """Contiguous flagged bins per channel: ``{channel, f_lo_hz, f_hi_hz, max_abs_z}``."""
    flag = flagged(z, q)
    out = []
    for c, name in enumerate(obs.channels):
        k = 0
        while k < flag.shape[0]:
            if not flag[k, c]:
                k += 1
                continue
            j = k
            while j + 1 < flag.shape[0] and flag[j + 1, c]:
                j += 1
            out.append({"channel": name, "f_lo_hz": float(obs.f_hz[k]),
                        "f_hi_hz": float(obs.f_hz[j]),
                        "max_abs_z": float(np.abs(z[k:j + 1, c]).max())})
            k = j + 1
    return out


def residual_shape(obs: Observation, z: np.ndarray, predicted: np.ndarray) -> str:
    """Coarse description of a residual: local resonance, phase lag linear in f, broadband."""
    w = np.abs(z) ** 2
    per_bin = w.mean(axis=1)
    if per_bin.max() < 3:
        return "none (consistent with noise)"
    peak = int(np.argmax(per_bin))
    share = per_bin[max(peak - 2, 0):peak + 3].sum() / per_bin.sum()
    if share > 0.5:
        return f"local resonance near {obs.f_hz[peak]:.0f} Hz"
    ratio = obs.value / np.where(predicted == 0, 1, predicted)
    ph = np.unwrap(np.angle(np.median(ratio, axis=1)))
    fit = np.polyfit(obs.f_hz, ph, 1)
    if np.std(ph - np.polyval(fit, obs.f_hz)) < 0.2 * np.ptp(ph) and fit[0] < 0:
        return f"phase lag linear in frequency ({-fit[0] / (2 * np.pi) * 1e6:.0f} us)"
    return "broadband"


def consistent(z: np.ndarray, q: float = 0.01) -> bool:
    """Residual consistent with noise: no BH flag at FDR ``q`` and gap <= 1 + 4/sqrt(K C)."""
    return not flagged(z, q).any() and gap(z) <= 1 + 4 / math.sqrt(z.size)
