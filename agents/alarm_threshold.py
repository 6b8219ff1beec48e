"""A supervised classifier with its alarm threshold set for a false-alarm rate.

The learned classifier (:class:`~agents.supervised.SupervisedClassifier`) names the faults
best, but its argmax decision has no say over the false alarms: on rig A's transfer
benchmark it raises 3-11 % of them even on the plant it was trained on, mostly as whole
healthy episodes whose filtered belief drifts into a fault and stays there. Condition
monitoring fixes the false-alarm rate first and maximises detection under it (the
Neyman-Pearson criterion; Kay 1998, *Fundamentals of Statistical Signal Processing II:
Detection Theory*, §3.3). :class:`AlarmThreshold` does that with the classifier's own
posteriors: a block is a fault only when the log posterior ratio of the likeliest fault to
the reference state (:func:`~agents.supervised.alarm_margin`) exceeds a threshold, and then
it is that fault.

The threshold is set on *calibration episodes*: healthy episodes of the plant the classifier
was trained on, simulated at training seeds it was not fitted on
(:meth:`agents.transfer.worlds.TransferContext.calibration_set`). Their margins, run through
the classifier as in an evaluation (the episode filter's belief from each episode's start),
are out of sample; the threshold is the smallest value, never below 0 (so the detector alarms
at most where the argmax decision does), at which the share of them above it is at most
``false_alarm_rate`` with 95 % confidence (:func:`alarm_threshold`: an upper bound over the
episodes, the independent samples). A plain quantile of 32 episodes lies above its target
about half the time: on a fresh seed the oracle's thresholded detector, with no model
mismatch at all, alarmed 1.3 % against a 1 % quantile. Why calibration episodes and not the
classifier's own held-out blocks: its validation split holds about two healthy episodes, and
the alarms come episode by episode, so a 1 % quantile of those blocks said nothing about a
fresh episode (development seed 77: 0.5-9.4 % on the transfer benchmark's held-out
episodes; ``docs/benchmarks.md``). It needs no data of the unit and no evaluation data.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import Agent
from agents.episodes import obs_of
from agents.supervised import SupervisedClassifier, alarm_margin

#: Name of the thresholded detector the transfer strategies add (``supervised`` at :data:`ALARM_RATE`).
THRESHOLDED = "supervised_np"
#: Its false-alarm rate on the healthy calibration episodes (half the transfer
#: benchmark's headline limit, :data:`agents.transfer.select.MAX_FALSE_ALARM`, leaving a margin
#: for the shift from the training plant to the unit).
ALARM_RATE = 0.01
#: Confidence of the threshold's false-alarm bound on the calibration episodes (one-sided 95 %).
CONFIDENCE_Z = 1.645


def alarm_threshold(margins: np.ndarray, false_alarm_rate: float, z: float = CONFIDENCE_Z) -> float:
    """The smallest threshold ``>= 0`` whose false-alarm rate on ``margins`` is at most
    ``false_alarm_rate`` with one-sided confidence ``z``.

    The rate at threshold ``c`` is the share ``p(c)`` of the blocks with a margin above ``c``;
    its bound is ``p(c) + z s(c) / sqrt(E)``, with ``s(c)`` the standard deviation of the ``E``
    episodes' own shares (alarms come episode by episode, so the episode, not the block, is the
    independent sample). ``z = 0`` gives the empirical upper quantile. When no threshold meets
    the bound, the largest margin (no calibration block above it).

    Parameters
    ----------
    margins : ndarray, shape (E, T) or (n,)
        Margins (:func:`~agents.supervised.alarm_margin`) of healthy blocks, one row per
        episode; a 1-D array counts each block as an episode of its own.
    false_alarm_rate : float
        In (0, 1).
    z : float
        Standard-normal quantile of the bound (1.645: 95 %, one-sided).
    """
    if not 0.0 < false_alarm_rate < 1.0:
        raise ValueError(f"false_alarm_rate = {false_alarm_rate}: must be in (0, 1), e.g. 0.01")
    m = np.asarray(margins, float)
    m = m.reshape(-1, 1) if m.ndim == 1 else m
    if m.size == 0:
        raise ValueError("no reference margins: the calibration set has no blocks; simulate healthy episodes "
                         "of the classifier's training plant")
    E, T = m.shape
    cand = np.unique(np.r_[0.0, m[m > 0]])  # ascending; 0 is the argmax decision
    srt = np.sort(m, axis=1)
    share = np.stack([T - np.searchsorted(row, cand, side="right") for row in srt]) / T  # (E, candidates)
    sd = share.std(axis=0, ddof=1) if E > 1 else np.zeros(cand.size)
    ok = share.mean(axis=0) + z * sd / np.sqrt(E) <= false_alarm_rate * (1 + 1e-9)  # a share equal to the rate
    return float(cand[np.argmax(ok)] if ok.any() else cand[-1])


def episode_margins(inner: SupervisedClassifier, batch: dict[str, np.ndarray]) -> np.ndarray:
    """Margins (:func:`~agents.supervised.alarm_margin`) of every block of stacked episodes
    ``batch`` (E, T, ...), each episode run through ``inner`` from its start; shape (E, T)."""
    obs = obs_of(batch)
    E, T = batch["state"].shape
    out = np.empty((E, T))
    state = None
    for t in range(T):
        classes, post, state = inner.posterior({k: v[:, t] for k, v in obs.items()}, state)
        out[:, t] = alarm_margin(post, classes)
    return out


class AlarmThreshold(Agent):
    """``inner``'s fault names, alarmed only above a threshold (module docstring).

    Parameters
    ----------
    name : str
    inner : SupervisedClassifier
        Fitted.
    calibration : dict of ndarray
        Stacked healthy episodes (E, T, ...) of ``inner``'s training plant that it was not
        fitted on; every block must be in the reference state.
    false_alarm_rate : float
        Target share of the calibration blocks above the threshold.

    Attributes
    ----------
    threshold : float
        On the log posterior ratio (dimensionless, natural log).
    calibration_blocks : int
    """

    kind = "alarm_threshold"

    def __init__(self, name: str, inner: SupervisedClassifier, calibration: dict[str, np.ndarray],
                 false_alarm_rate: float = ALARM_RATE) -> None:
        super().__init__(name, inner.signature)
        states = np.unique(calibration["state"])
        if states.size != 1 or states[0] != 0:
            raise ValueError(f"calibration episodes for {name!r}: states {states.tolist()}; the alarm threshold is "
                             "set on healthy (reference) episodes only")
        self.inner, self.false_alarm_rate = inner, float(false_alarm_rate)
        margins = episode_margins(inner, calibration)
        self.threshold = alarm_threshold(margins, self.false_alarm_rate)  # episodes as the samples
        self.calibration_blocks = int(margins.size)
        self.needs = inner.needs

    def _act(self, obs: Any, state: Any) -> tuple[np.ndarray, Any]:
        classes, post, state = self.inner.posterior(obs, state)
        faults = np.flatnonzero(classes != 0)
        named = classes[faults][np.argmax(post[:, faults], axis=1)]
        return np.where(alarm_margin(post, classes) > self.threshold, named, 0), state

    def _clear_state(self, state: Any, starts: np.ndarray) -> Any:
        return self.inner._clear_state(state, starts)


def thresholded(detectors: dict[str, Agent], calibration: dict[str, np.ndarray], inner: str = "supervised",
                name: str = THRESHOLDED, false_alarm_rate: float = ALARM_RATE) -> dict[str, Agent]:
    """``detectors`` plus ``name``: ``detectors[inner]`` at ``false_alarm_rate`` on the healthy
    ``calibration`` episodes (unchanged when ``inner`` is missing or not a
    :class:`SupervisedClassifier`)."""
    base = detectors.get(inner)
    if not isinstance(base, SupervisedClassifier):
        return detectors
    return {**detectors, name: AlarmThreshold(name, base, calibration, false_alarm_rate)}
