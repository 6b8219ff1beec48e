"""Features re-centred on a unit's own healthy statistics ("learn normal per machine").

A unit's *centre* is the mean of each feature entry (``multi_model`` log stds,
``transfer_factor`` real/imaginary parts) over the healthy blocks of its commissioning
record (:mod:`agents.transfer.worlds`), the first :data:`SKIP_BLOCKS` left out (the
multi-model feature averages over 12 blocks, so the first ones are still filling).
:func:`recentre` subtracts it and adds the centre itself as the entry ``"commissioning"``:
a learner trained over the fleet on these inputs sees both where a block sits relative to
its unit's healthy cluster and which kind of unit it is, so it can learn how the fault
clusters move with the unit (a plain shift cannot: the mismatch moves each state's cluster
differently, issue 19).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import Agent
from agents.episodes import obs_of

#: Leading blocks of the commissioning record left out of the centre.
SKIP_BLOCKS = 12
#: Observation entries that are re-centred.
KEYS = ("multi_model", "transfer_factor")
#: Added entry: the unit's centre (all of :data:`KEYS`, concatenated).
CENTRE_KEY = "commissioning"


def unit_centre(record: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Mean feature entries over the healthy blocks of a commissioning record.

    Parameters
    ----------
    record : dict
        Stacked record of one episode (``obs/<key>`` of shape (1, T, ...), ``state`` (1, T)).

    Raises
    ------
    ValueError
        The record has a faulty block, or fewer than ``SKIP_BLOCKS + 10`` blocks.
    """
    state = np.asarray(record["state"])
    if np.any(state != 0):
        raise ValueError(f"commissioning record has {int(np.sum(state != 0))} faulty blocks; it must be healthy")
    if state.shape[-1] < SKIP_BLOCKS + 10:
        raise ValueError(f"commissioning record has {state.shape[-1]} blocks; need at least {SKIP_BLOCKS + 10}")
    obs = obs_of(record)
    return {k: np.asarray(obs[k], float).reshape(-1, *obs[k].shape[2:])[SKIP_BLOCKS:].mean(axis=0) for k in KEYS}


def recentre(obs: dict[str, np.ndarray], centre: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Batched observations (n, ...) minus the centre, plus the centre as :data:`CENTRE_KEY`."""
    n = len(obs[KEYS[0]])
    out = {k: np.asarray(obs[k], float) - centre[k] for k in KEYS}
    out[CENTRE_KEY] = np.broadcast_to(np.concatenate([centre[k].ravel() for k in KEYS]), (n, sum(
        centre[k].size for k in KEYS)))
    return out


def recentre_blocks(obs: dict[str, np.ndarray], centres: list[dict[str, np.ndarray]],
                    owner: np.ndarray) -> dict[str, np.ndarray]:
    """Flat training blocks (n, ...) re-centred on the centre of each block's unit.

    Parameters
    ----------
    obs : dict of ndarray, each (n, ...)
    centres : list of dict
        One :func:`unit_centre` per unit.
    owner : ndarray of int, shape (n,)
        Index into ``centres`` of each block's unit.
    """
    stack = {k: np.stack([c[k] for c in centres]) for k in KEYS}
    out = {k: np.asarray(obs[k], float) - stack[k][owner] for k in KEYS}
    out[CENTRE_KEY] = np.concatenate([stack[k].reshape(len(centres), -1) for k in KEYS], axis=1)[owner]
    return out


class Recentred(Agent):
    """A detector fitted on re-centred features, acting on one unit's raw observations.

    Parameters
    ----------
    inner : Agent
        Fitted on :func:`recentre_blocks` inputs.
    centre : dict
        The unit's :func:`unit_centre`.
    """

    kind = "recentred"
    needs = KEYS

    def __init__(self, inner: Agent, centre: dict[str, np.ndarray]) -> None:
        super().__init__(inner.name, inner.signature)
        self.inner, self.centre = inner, centre

    def _act(self, obs: Any, state: Any) -> tuple[np.ndarray, Any]:
        return self.inner._act(recentre(obs, self.centre), state)

    def _clear_state(self, state: Any, starts: np.ndarray) -> Any:
        return self.inner._clear_state(state, starts)

    def fallback_rates(self) -> dict[str, float]:
        """The inner detector's fallback rates (confidence-region classifiers), else none."""
        return self.inner.fallback_rates() if hasattr(self.inner, "fallback_rates") else {}
