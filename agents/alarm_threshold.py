"""A supervised classifier with its alarm threshold set for a false-alarm rate.

The learned classifier (:class:`~agents.supervised.SupervisedClassifier`) names the faults
best, but its argmax decision has no say over the false alarms: on rig A's transfer
benchmark it raises 3-11 % of them even on the plant it was trained on. Condition
monitoring fixes the false-alarm rate first and maximises detection under it (the
Neyman-Pearson criterion; Kay 1998, *Fundamentals of Statistical Signal Processing II:
Detection Theory*, §3.3). :class:`AlarmThreshold` does that with the classifier's own
posteriors: a block is a fault only when the log posterior ratio of the likeliest fault to
the reference state (:func:`~agents.supervised.alarm_margin`) exceeds a threshold, and then
it is that fault.

The threshold is the smallest value with at most a ``false_alarm_rate`` share of the margins
above it (an upper empirical quantile) of the margins of the classifier's
held-out *reference* blocks (:attr:`~agents.supervised.SupervisedClassifier.reference_margins`:
models fitted on the other training episodes, so the quantile is out of sample), and never
below 0: the detector alarms at most where the argmax decision does. It needs no data of
its own and no evaluation data.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import Agent
from agents.supervised import SupervisedClassifier, alarm_margin

#: Name of the thresholded detector the transfer strategies add (``supervised`` at :data:`ALARM_RATE`).
THRESHOLDED = "supervised_np"
#: Its false-alarm rate on the classifier's held-out reference blocks (half the transfer
#: benchmark's headline limit, :data:`agents.transfer.select.MAX_FALSE_ALARM`, leaving a margin
#: for the shift from the training plant to the unit).
ALARM_RATE = 0.01


def alarm_threshold(margins: np.ndarray, false_alarm_rate: float) -> float:
    """The smallest threshold ``>= 0`` above which at most ``false_alarm_rate`` of ``margins`` lie.

    Parameters
    ----------
    margins : ndarray, shape (n,)
        Margins (:func:`~agents.supervised.alarm_margin`) of reference blocks.
    false_alarm_rate : float
        In (0, 1).
    """
    if not 0.0 < false_alarm_rate < 1.0:
        raise ValueError(f"false_alarm_rate = {false_alarm_rate}: must be in (0, 1), e.g. 0.01")
    m = np.sort(np.asarray(margins, float).ravel())
    if m.size == 0:
        raise ValueError("no reference margins: the classifier's validation split had no reference blocks")
    above = int(np.floor(false_alarm_rate * m.size))  # margins allowed above the threshold
    return max(float(m[m.size - above - 1]), 0.0)


class AlarmThreshold(Agent):
    """``inner``'s fault names, alarmed only above a threshold (module docstring).

    Parameters
    ----------
    name : str
    inner : SupervisedClassifier
        Fitted, with :attr:`~agents.supervised.SupervisedClassifier.reference_margins`.
    false_alarm_rate : float
        Target rate on the held-out reference blocks.

    Attributes
    ----------
    threshold : float
        On the log posterior ratio (dimensionless, natural log).
    """

    kind = "alarm_threshold"

    def __init__(self, name: str, inner: SupervisedClassifier, false_alarm_rate: float = ALARM_RATE) -> None:
        super().__init__(name, inner.signature)
        if inner.reference_margins is None:
            raise ValueError(f"detector {inner.name!r} has no held-out reference margins (it was fitted "
                             "without a validation split: fewer than 16 training episodes, or one family and "
                             "no filter); fit it on more episodes")
        self.inner, self.false_alarm_rate = inner, float(false_alarm_rate)
        self.threshold = alarm_threshold(inner.reference_margins, self.false_alarm_rate)
        self.needs = inner.needs

    def _act(self, obs: Any, state: Any) -> tuple[np.ndarray, Any]:
        classes, post, state = self.inner.posterior(obs, state)
        faults = np.flatnonzero(classes != 0)
        named = classes[faults][np.argmax(post[:, faults], axis=1)]
        return np.where(alarm_margin(post, classes) > self.threshold, named, 0), state

    def _clear_state(self, state: Any, starts: np.ndarray) -> Any:
        return self.inner._clear_state(state, starts)


def thresholded(detectors: dict[str, Agent], inner: str = "supervised", name: str = THRESHOLDED,
                false_alarm_rate: float = ALARM_RATE) -> dict[str, Agent]:
    """``detectors`` plus ``name``: ``detectors[inner]`` at ``false_alarm_rate`` (unchanged when
    ``inner`` is missing, not a :class:`SupervisedClassifier`, or has no held-out margins)."""
    base = detectors.get(inner)
    if not isinstance(base, SupervisedClassifier) or base.reference_margins is None:
        return detectors
    return {**detectors, name: AlarmThreshold(name, base, false_alarm_rate)}
