"""Hidden-Markov forward filter over the block posteriors of an episode.

Used by :class:`agents.supervised.SupervisedClassifier` (:func:`transition_matrix`,
:func:`filter_step`, :func:`filter_episodes`). The state of a pump changes from
reference to a fault at most once and the fault type never changes, so the filter carries
the belief of the previous block through a transition prior (reference → each fault with
probability ``onset / 3`` per block; fault → reference with probability ``reset``, which
lets the filter leave a false alarm; no fault → fault change) and multiplies it by the
block's scaled likelihood ``(p(state | x) / prior(state)) ** gamma``. ``gamma`` tempers the
evidence: the 4-block averaging windows of consecutive blocks overlap, so their
likelihoods are not independent, and the network's posteriors are not calibrated. The
errors the filter removes are the isolated wear ↔ dry-run confusions of stationary blocks
and of the blocks long after onset, and isolated false alarms; the price is a block of
delay after some onsets.
"""

from __future__ import annotations

import numpy as np

#: Floor of the block posteriors in the filter's likelihoods.
PROBA_FLOOR = 1e-12


def transition_matrix(classes: np.ndarray, onset: float, reset: float) -> np.ndarray:
    """Transition prior of the episode filter between consecutive blocks.

    Parameters
    ----------
    classes : ndarray of int, shape (k,)
        Class labels in the classifier's order; label 0 is ``reference``, the others faults.
    onset : float
        Probability per block that a reference pump develops a fault (split equally over
        the fault classes).
    reset : float
        Probability per block that a fault belief returns to reference (the plant never
        heals; this lets the filter leave a false alarm).

    Returns
    -------
    ndarray, shape (k, k)
        ``A[i, j]`` = P(state j at block t | state i at block t - 1); rows sum to 1.
    """
    classes = np.asarray(classes)
    ref = classes == 0
    n_fault = int(np.count_nonzero(~ref))
    if ref.sum() != 1 or n_fault == 0:
        raise ValueError(f"the filter needs the reference class 0 and at least one fault class, got {classes}")
    A = np.zeros((classes.size, classes.size))
    A[np.ix_(ref, ~ref)] = onset / n_fault
    A[np.ix_(ref, ref)] = 1.0 - onset
    A[np.ix_(~ref, ref)] = reset
    fault = np.flatnonzero(~ref)
    A[fault, fault] = 1.0 - reset  # the fault type is kept
    return A


def initial_belief(classes: np.ndarray) -> np.ndarray:
    """Belief before an episode's first block: reference (the monitored pump starts healthy).

    Parameters
    ----------
    classes : ndarray of int, shape (k,)
        Class labels in the classifier's order.

    Returns
    -------
    ndarray, shape (k,)
    """
    return (np.asarray(classes) == 0).astype(float)


def filter_step(belief: np.ndarray, proba: np.ndarray, prior: np.ndarray, A: np.ndarray,
                gamma: float) -> np.ndarray:
    """One forward-filter step: the belief after the next block of every episode.

    Parameters
    ----------
    belief : ndarray, shape (n, k)
        Filtered posterior after the previous block (:func:`initial_belief` at a start).
    proba : ndarray, shape (n, k)
        Classifier posterior of the new block.
    prior : ndarray, shape (k,)
        Class frequencies of the classifier's training blocks (posterior / prior is the
        scaled likelihood).
    A : ndarray, shape (k, k)
        :func:`transition_matrix`.
    gamma : float
        Exponent of the scaled likelihood.

    Returns
    -------
    ndarray, shape (n, k)
        Filtered posterior of the new block (rows sum to 1).
    """
    lik = (np.maximum(proba, PROBA_FLOOR) / prior) ** gamma
    post = (belief @ A) * lik
    return post / post.sum(axis=1, keepdims=True)


def filter_episodes(proba: np.ndarray, groups: np.ndarray, classes: np.ndarray, prior: np.ndarray,
                    onset: float, reset: float, gamma: float) -> np.ndarray:
    """Filtered posteriors of concatenated episodes (blocks of each episode in time order).

    Parameters
    ----------
    proba : ndarray, shape (n, k)
        Classifier posteriors of the blocks.
    groups : ndarray of int, shape (n,)
        Episode index of each block (:func:`agents.supervised.episode_ids`); an episode's blocks are contiguous.
    classes, prior, onset, reset, gamma
        See :func:`transition_matrix` and :func:`filter_step`.

    Returns
    -------
    ndarray, shape (n, k)
    """
    g = np.asarray(groups)
    n = g.size
    start = np.r_[True, g[1:] != g[:-1]] if n else np.zeros(0, bool)
    pos = np.arange(n) - np.maximum.accumulate(np.where(start, np.arange(n), 0))
    A = transition_matrix(classes, onset, reset)
    out = np.empty((n, len(classes)))
    for t in range(int(pos.max()) + 1 if n else 0):
        idx = np.flatnonzero(pos == t)
        belief = np.broadcast_to(initial_belief(classes), (idx.size, len(classes))) if t == 0 else out[idx - 1]
        out[idx] = filter_step(belief, proba[idx], prior, A, gamma)
    return out
