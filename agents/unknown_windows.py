"""Windows of settled blocks, the study's calibration split, and the per-block manifold heads (issue 20).

Used by :mod:`agents.unknown_study`: which blocks of an episode form a window of ``k``
settled blocks (:func:`window_ends`, after :data:`WARMUP_BLOCKS`), how the training episodes
split into fit and calibration parts (:func:`calibration_split`, and the out-of-fold windows of
:func:`part_windows`), the episode-level interval of a rate over windows
(:func:`episode_bootstrap`), and the :class:`~agents.unknown_heads.ManifoldUnknown` heads fitted
on single blocks, one or one per unit (:func:`manifold_heads`).
"""

from __future__ import annotations

import numpy as np

from agents.baselines import stationary_mask
from agents.unknown_heads import ManifoldUnknown

#: Blocks at the start of an episode left out of every window: the synchronous average (4
#: blocks) and its harmonic fit fill first; a partial average has up to 2x the noise and is
#: not the steady feature the scores are fitted on (``stationary_mask`` counts every
#: reference block as settled, these too).
WARMUP_BLOCKS = 4


def window_ends(batch: dict[str, np.ndarray], k: int, warmup: int = WARMUP_BLOCKS) -> tuple[np.ndarray, np.ndarray]:
    """``(episode, block)`` of the last block of every run of ``k`` consecutive settled blocks,
    none of them among the first ``warmup`` of its episode."""
    E, T = batch["state"].shape
    truth = {key: batch[key].reshape(-1) for key in ("state", "severity", "fault_severity", "time_since_onset_s")}
    st = stationary_mask(truth).reshape(E, T)
    st[:, :warmup] = False
    # a window ends at t when blocks t-k+1..t are settled: a running count of settled blocks
    run = np.zeros((E, T), int)
    for j in range(T):
        run[:, j] = np.where(st[:, j], (run[:, j - 1] if j else 0) + 1, 0)
    e, t = np.nonzero(run >= k)
    return e, t


def settled_windows(X: np.ndarray, batch: dict[str, np.ndarray], k: int,
                    warmup: int = WARMUP_BLOCKS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Means of ``X`` (E, T, d) over every run of ``k`` consecutive settled blocks of an episode.

    Returns
    -------
    rows : ndarray (n, d)
    episode : ndarray (n,) of int
        Episode of each row.
    state : ndarray (n,) of int
        State of the window's last block.
    """
    e, t = window_ends(batch, k, warmup)
    csum = np.concatenate([np.zeros((X.shape[0], 1, X.shape[2])), np.cumsum(X, axis=1)], axis=1)
    rows = (csum[e, t + 1] - csum[e, t + 1 - k]) / k
    return rows, e, batch["state"][e, t]


def calibration_split(n_episodes: int, n_units: int, n_states: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(fit, calibration) training episodes of :func:`unit_specs` sets: every fourth round over the units.

    Episode ``i`` runs state ``i % n_states`` on unit ``(i // n_states) % n_units``; a round is
    ``n_states * n_units`` consecutive episodes (every state on every unit once), and rounds
    ``r % 4 == 3`` calibrate. So both parts hold every unit and state in the same shares. (The
    block split of :func:`agents.open_set.split_blocks`, every fourth *group of four* episodes,
    held out units ``units[3]`` and ``units[7]`` alone on 8 units: the threshold came from two
    units that the score had never been fitted on.)

    Raises
    ------
    ValueError
        Fewer than four rounds (no calibration episode).
    """
    i = np.arange(int(n_episodes))
    held = (i // (n_states * n_units)) % 4 == 3
    if not held.any():
        raise ValueError(f"{n_episodes} training episodes on {n_units} units: the study calibrates on every "
                         f"fourth round of {n_states * n_units} episodes; use at least {4 * n_states * n_units}")
    return i[~held], i[held]


def episode_bootstrap(flag: np.ndarray, episode: np.ndarray, n: int = 2000, seed: int = 0) -> list[float]:
    """90 % interval of the share of ``flag`` over windows, resampling whole episodes.

    The windows of one episode overlap and share its unit and operating point, so they are not
    independent draws: the interval resamples episodes (with replacement, ``n`` times, fixed
    ``seed``) and takes the 5th and 95th percentiles of the pooled share."""
    eps, inv = np.unique(episode, return_inverse=True)
    hits, count = np.bincount(inv, flag.astype(float), len(eps)), np.bincount(inv, minlength=len(eps))
    pick = np.random.default_rng(seed).integers(0, len(eps), (n, len(eps)))
    share = hits[pick].sum(axis=1) / np.maximum(count[pick].sum(axis=1), 1)
    return [float(v) for v in np.quantile(share, [0.05, 0.95])]


def manifold_heads(X: np.ndarray, b: dict[str, np.ndarray], owner: np.ndarray, fit_ep: np.ndarray,
                    rate: float, per_unit: bool) -> dict[int | None, ManifoldUnknown]:
    """:class:`ManifoldUnknown` on the single settled blocks of the training episodes ``fit_ep``:
    one (key ``None``), or one per unit on its own episodes (``per_unit``)."""
    e1, t1 = window_ends(b, 1)
    groups: list[int | None] = [int(u) for u in np.unique(owner)] if per_unit else [None]
    heads: dict[int | None, ManifoldUnknown] = {}
    states = np.unique(b["state"][e1, t1])
    for g in groups:
        m = np.isin(e1, fit_ep) & ((owner[e1] == g) if g is not None else True)
        if not np.array_equal(np.unique(b["state"][e1[m], t1[m]]), states):
            raise ValueError(f"unit {g}: its fit episodes lack a state of {states.tolist()}; the per-unit heads "
                             "(strategy oracle) need every state on every unit: use more training episodes")
        heads[g] = ManifoldUnknown(("x",), false_unknown_rate=rate).fit(  # threshold: on the windows
            {"x": X[e1[m], t1[m]], "speed_rpm": b["speed_rpm"][e1[m], t1[m]]}, None,
            b["state"][e1[m], t1[m]], b["severity"][e1[m], t1[m]])
    return heads


def block_distances(heads: dict[int | None, ManifoldUnknown], X: np.ndarray, b: dict[str, np.ndarray],
                     owner: np.ndarray) -> np.ndarray:
    """(E, T, n_states) distances of every block, by its episode's unit's head (or the one head)."""
    E, T, d = X.shape
    out = np.full((E, T, len(next(iter(heads.values())).states)), np.inf)
    for g, h in heads.items():
        rows = np.flatnonzero(owner == g) if g is not None else np.arange(E)
        if rows.size:
            d2 = h.distances({"x": X[rows].reshape(-1, d), "speed_rpm": b["speed_rpm"][rows].reshape(-1)})[0]
            out[rows] = d2.T.reshape(rows.size, T, -1)
    return out


#: Folds of the cross-fitted threshold: the rounds ``r % 4`` of :func:`calibration_split`.
FOLDS = 4
def take(b: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
    return {key: v[rows] for key, v in b.items() if not key.startswith("obs/")}


def window_min(heads: dict[int | None, ManifoldUnknown], X: np.ndarray, b: dict[str, np.ndarray],
                owner: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    rows, ep, _ = settled_windows(block_distances(heads, X, b, owner), b, k)
    return rows.min(axis=1), ep


def part_windows(flat: dict[str, tuple], sl: slice, k: int, rate: float, n_units: int,
                  per_unit: bool, rounds: np.ndarray | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Window scores ``(score, episode)`` of one part ``sl`` of the vector. Training windows out of
    fold: fold ``f`` (rounds ``r % 4 == f``) scored by heads fitted on the other rounds; known and
    novel windows by the heads of the last fold's complement (:func:`calibration_split`'s fit part).
    ``rounds``: the fold of each training episode (default from its position, :func:`calibration_split`'s
    layout; a subset of a set's episodes passes their folds in the whole set)."""
    Xtr, btr, otr = flat["train"]
    if rounds is None:
        rnd = (np.arange(Xtr.shape[0]) // (4 * n_units)) % FOLDS
        calibration_split(Xtr.shape[0], n_units)  # its check: enough rounds
    else:
        rnd = np.asarray(rounds)
        if rnd.shape != (Xtr.shape[0],) or not np.array_equal(np.unique(rnd), np.arange(FOLDS)):
            raise ValueError(f"rounds: need one fold in 0..{FOLDS - 1} per training episode, every fold present")
    scores, eps = [], []
    for f in range(FOLDS):
        heads = manifold_heads(Xtr[..., sl], btr, otr, np.flatnonzero(rnd != f), rate, per_unit)
        rows = np.flatnonzero(rnd == f)
        sc, ep = window_min(heads, Xtr[rows][..., sl], take(btr, rows), otr[rows], k)
        scores.append(sc)
        eps.append(rows[ep])
    out = {"train": (np.concatenate(scores), np.concatenate(eps))}
    for name in ("known", "novel"):
        X, b, owner = flat[name]
        out[name] = window_min(heads, X[..., sl], b, owner, k)
    return out
