"""Automatic choice of the "significant" frequencies for the transfer-factor method.

Given transfer factors per class measured in training blocks at candidate frequencies,
pick the ``k`` frequencies (paper: two) whose transfer factors separate the classes
best given their block-to-block scatter. Each frequency contributes the real and
imaginary parts of the per-axis transfer factors as real features (``2 n_ax`` per
frequency); the criterion is the worst-pair separation (:mod:`detectors.separation`),
maximised greedily: the best single frequency first, then the frequency that most
raises the worst pair together with those already chosen.

Features are scaled per candidate by the pooled within-class standard deviation before
the separation is computed, so axes with different magnitudes count alike.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from detectors.separation import separation


@dataclass(frozen=True)
class SignificantFrequencies:
    """Result of :func:`select_frequencies`.

    Attributes
    ----------
    freqs : tuple of float
        Chosen frequencies [Hz], in order of selection.
    indices : tuple of int
        Their indices among the candidates.
    scores : tuple of float
        Worst-pair separation after each greedy step.
    worst_pair : tuple of str
        The hardest pair for the final choice.
    """

    freqs: tuple[float, ...]
    indices: tuple[int, ...]
    scores: tuple[float, ...]
    worst_pair: tuple[str, str]


def transfer_features(T: ArrayLike, indices: Sequence[int]) -> NDArray[np.float64]:
    """Real feature vectors ``[Re, Im]`` of the transfer factors at the chosen indices.

    Parameters
    ----------
    T : array_like, complex, shape (n_blocks, n_freq, n_ax)
    indices : sequence of int

    Returns
    -------
    ndarray, shape (n_blocks, 2 · len(indices) · n_ax)
    """
    sub = np.asarray(T)[:, list(indices), :]
    sub = sub.reshape(sub.shape[0], -1)
    return np.hstack([sub.real, sub.imag])


def select_frequencies(
    samples_by_class: Mapping[str, ArrayLike],
    freqs: ArrayLike,
    k: int = 2,
    metric: str = "bhattacharyya",
) -> SignificantFrequencies:
    """Greedy choice of ``k`` significant frequencies.

    Parameters
    ----------
    samples_by_class : mapping str → array_like, complex, shape (n_blocks, n_freq, n_ax)
        Per-axis transfer factors [m/A] per training block and candidate frequency.
    freqs : array_like, shape (n_freq,)
        Candidate frequencies [Hz].
    k : int
        Number of frequencies to choose.
    metric : {"bhattacharyya", "fisher"}

    Returns
    -------
    SignificantFrequencies
    """
    freqs = np.asarray(freqs, float)
    data = {c: np.asarray(v) for c, v in samples_by_class.items()}
    if not 1 <= k <= len(freqs):
        raise ValueError(f"k must lie in [1, {len(freqs)}], got {k}")
    pooled = np.sqrt(
        np.mean([np.var(v.real, 0) + np.var(v.imag, 0) for v in data.values()], axis=0)
    )
    data = {c: v / np.where(pooled > 0, pooled, 1.0) for c, v in data.items()}
    chosen: list[int] = []
    scores: list[float] = []
    worst_pair: tuple[str, str] = ("", "")
    for _ in range(k):
        best = (-np.inf, -1, ("", ""))
        for j in set(range(len(freqs))) - set(chosen):
            r = separation({c: transfer_features(v, [*chosen, j]) for c, v in data.items()}, metric)
            if r.worst > best[0]:
                best = (r.worst, j, r.worst_pair)
        chosen.append(best[1])
        scores.append(float(best[0]))
        worst_pair = best[2]
    return SignificantFrequencies(
        tuple(float(freqs[i]) for i in chosen), tuple(chosen), tuple(scores), worst_pair
    )
