"""Unknown scores on the full feature vector, per block and over ``k`` settled blocks, with and
without the transfer issue's ``baseline_normalized`` re-centring (issue 20).

The detectors' own unknown heads (:mod:`agents.unknown_benchmark`) score one block. This
study asks whether the observation carries the component faults at all, on the *full*
vector :data:`KEYS` (every ``multi_model`` residual, every ``transfer_factor`` line and the
opt-in ``current_factor``, test -> coil current: 48 entries; :data:`FEATURE_SETS`
``"asymmetry"``, the planes' x - y differences, is the alternative tried, AUROC 0.50-0.68
on the development sets).

Scores (``head`` of :func:`study_scores`)
    ``manifold_blocks`` (the headline): :class:`agents.unknown_heads.ManifoldUnknown` fitted
    on single settled training blocks (per known state a curve over severity and speed, its
    own covariance); a window's score is the smallest over the states of the mean distance
    of its ``k`` blocks. ``manifold``: the same head fitted on the ``k``-block mean features.
    ``gaussian``: :class:`agents.unknown_heads.GaussianUnknown` (one Gaussian per state) on
    the ``k``-block mean features.

Strategies (``strategies``)
    ``nominal``: the features as observed (detectors on the nominal model).
    ``baseline_normalized``: the features minus the unit's healthy commissioning centre
    (:func:`commissioning_centres`: 400 healthy blocks at 2500 rpm, nominal flow, 20 degC,
    commissioning seeds of :func:`agents.transfer.worlds.commission_seed`), the best
    non-truth strategy of the transfer issue. It needs each episode's unit, so every episode
    set of the study forces its unit: episode ``i`` runs on training-split unit
    ``units[(i // m) % n]`` (``m`` the size of its menu), as the transfer benchmark's fleet
    training does.

Aggregation (``aggregate_blocks``)
    ``k = 1``: one block. ``k > 1``: the last ``k`` consecutive settled blocks of an episode
    (an episode-level score: the environment delivers a block stream, so a monitor may
    average it; the score of a block then uses the ``k - 1`` blocks before it). The first
    :data:`WARMUP_BLOCKS` of an episode never enter a window. Training, thresholds and
    evaluation all use the same ``k``.

Severity (:func:`agents.severity_study.study_severity`): the supervised classifier and its
ensemble severity head trained on the study's training set per strategy, scored as the detector
benchmark scores severity (settled, correctly diagnosed fault blocks of the known evaluation set).

Threshold: the 98th percentile of the windows of the held-out quarter of the training
episodes (:func:`agents.open_set.split_blocks`), so a stated 2 % false-unknown rate; the
evaluation seeds (known set ``eval_seed_set``, default ``seed``; component faults of the
set after it) are never used to fit or tune anything.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from agents.baselines import stationary_mask
from agents.episodes import FAULT_STATES, EpisodeSpec, episode_fault, eval_seed, obs_of, stack_records, train_seed
from agents.open_set import FALSE_UNKNOWN_RATE, split_blocks, unknown_metrics
from agents.sweep import run_episodes
from agents.unknown_heads import GaussianUnknown, ManifoldUnknown
from amb_env.channels import COMPONENT_FAULTS

#: The study's features: the paper's two (displacement only) and the test -> coil-current factors
#: (:mod:`agents.unknown_physics`: a drifting probe gain or a shorted coil scales the
#: displacement-to-current ratio, which the displacement features alone hardly see).
KEYS = ("multi_model", "transfer_factor", "current_factor")
STRATEGIES = ("nominal", "baseline_normalized")
FLEET_UNITS = 8


def unit_specs(n: int, seed: int, env_kw: dict[str, Any], menu: tuple[str, ...], units: tuple[int, ...],
               train: bool) -> list[EpisodeSpec]:
    """Episode ``i``: state ``menu[i % m]`` on unit ``units[(i // m) % len(units)]`` (module docstring)."""
    if train and set(menu) - set(FAULT_STATES):
        raise ValueError(f"menu {menu}: test-only faults never enter training")
    f = train_seed if train else eval_seed
    m = len(menu)
    return [EpisodeSpec(i, f(seed, i), {"fault": episode_fault(i, menu), "unit": units[(i // m) % len(units)]},
                        env_kw) for i in range(int(n))]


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


def asymmetry(X: np.ndarray) -> np.ndarray:
    """The x-minus-y differences of each bearing plane, (..., 48) study vector -> (..., 24).

    The rotor, the seal, the impeller nut and the tolerance table are axisymmetric per plane
    (one probe gain, one magnet constant per bearing), so a menu fault moves the x and y
    axes of a plane alike, and a unit's tolerances do too. A drifting probe or a shorted
    coil acts on one axis. Per plane: the ``multi_model`` residuals' differences (4), and
    ``log |T|`` and ``angle T`` differences of the displacement and current factors at the two
    lines (2 x 2 x 2).
    """
    mm, tx, ti = X[..., :16], X[..., 16:32], X[..., 32:48]
    out = [mm[..., 0::4] - mm[..., 1::4], mm[..., 2::4] - mm[..., 3::4]]
    for t in (tx, ti):
        T = t[..., :8] + 1j * t[..., 8:]  # entry 4 f + a: line f, axis a
        for a, b in ((0, 1), (2, 3)):
            r = T[..., a::4] / np.where(np.abs(T[..., b::4]) > 1e-12, T[..., b::4], 1e-12)
            out += [np.log(np.maximum(np.abs(r), 1e-12)), np.angle(r)]
    return np.concatenate(out, axis=-1)


#: Feature vectors of the study: every entry (``full``) or the plane asymmetries (:func:`asymmetry`).
FEATURE_SETS = {"full": lambda X: X, "asymmetry": asymmetry}


def features(batch: dict[str, np.ndarray], centres: dict[int, np.ndarray] | None,
             units: np.ndarray, kind: str = "full") -> np.ndarray:
    """(E, T, d) feature vectors of :data:`FEATURE_SETS` ``kind``, minus each episode's unit's
    (its commissioning centre through the same map) with ``centres``."""
    obs = obs_of(batch)
    E, T = batch["state"].shape
    f = FEATURE_SETS[kind]
    X = f(np.concatenate([np.asarray(obs[k], float).reshape(E, T, -1) for k in KEYS], axis=2))
    if centres is not None:
        X = X - np.stack([f(centres[int(u)]) for u in units])[:, None]
    return X


def study_scores(sets: dict[str, tuple[dict, np.ndarray]], centres: dict[int, np.ndarray] | None, k: int,
                 rate: float = FALSE_UNKNOWN_RATE, head: str = "manifold", kind: str = "full") -> dict[str, Any]:
    """Fit the unknown score on the training windows, score known and novel windows.

    ``head``: ``"manifold_blocks"``, ``"manifold"`` or ``"gaussian"`` (module docstring);
    ``kind``: the feature set (:data:`FEATURE_SETS`). The result holds the metrics of
    :func:`agents.open_set.unknown_metrics`, overall and ``by_fault``, and ``_scores`` (the
    window scores, for plots and checks; the callers drop it from the JSON).
    """
    win = {}
    for name, (b, u) in sets.items():
        rows, ep, state = settled_windows(features(b, centres, u, kind), b, k)
        e, t = window_ends(b, k)
        win[name] = (rows, ep, state, b["severity"][e, t], b["speed_rpm"][e, t])
    rows, ep, state, sev, speed = win["train"]
    train_batch = sets["train"][0]
    E, T = train_batch["state"].shape
    fit_ep, cal_ep = (np.unique(np.nonzero(m.reshape(E, T))[0]) for m in split_blocks(
        {key: train_batch[key].reshape(-1) for key in ("state", "severity", "fault_severity",
                                                       "time_since_onset_s", "time_s")}))
    fit, cal = np.isin(ep, fit_ep), np.isin(ep, cal_ep)

    def obs(w: tuple, m: np.ndarray | slice = slice(None)) -> dict[str, np.ndarray]:
        return {"x": w[0][m], "speed_rpm": w[4][m]}

    tr = win["train"]
    if head == "manifold_blocks":
        return _block_scores(sets, centres, k, rate, (fit_ep, cal_ep), kind)
    if head == "gaussian":
        h: Any = GaussianUnknown(("x",), false_unknown_rate=rate).fit(obs(tr, fit), obs(tr, cal), state[fit])
    elif head == "manifold":
        h = ManifoldUnknown(("x",), false_unknown_rate=rate).fit(obs(tr, fit), obs(tr, cal), state[fit], sev[fit])
    else:
        raise ValueError(f"head = {head!r}: allowed values are ('manifold_blocks', 'manifold', 'gaussian')")
    known = h.score(obs(win["known"]))
    nstate = win["novel"][2]
    novel = h.score(obs(win["novel"])) if len(nstate) else np.zeros(0)
    res = unknown_metrics(known, novel, h.threshold, rate)
    res["head"] = head
    res["by_fault"] = {f: unknown_metrics(known, novel[nstate == 4 + j], h.threshold, rate)
                       for j, f in enumerate(COMPONENT_FAULTS)}
    res["_scores"] = {"known": known, "novel": novel, "novel_state": nstate, "novel_severity": win["novel"][3],
                      "known_state": win["known"][2]}
    return res


def _block_scores(sets: dict[str, tuple[dict, np.ndarray]], centres: dict[int, np.ndarray] | None, k: int,
                  rate: float, episodes: tuple[np.ndarray, np.ndarray], kind: str = "full") -> dict[str, Any]:
    """``head="manifold_blocks"``: :class:`ManifoldUnknown` fitted on single settled training
    blocks; a window's score is ``min_c`` of the mean over its ``k`` blocks of the block's
    distance to state ``c`` (at each block's best severity)."""
    flat = {}
    for name, (b, u) in sets.items():
        flat[name] = (features(b, centres, u, kind), b)
    Xtr, btr = flat["train"]
    e1, t1 = window_ends(btr, 1)
    fit_ep, cal_ep = episodes
    fit = np.isin(e1, fit_ep)
    h = ManifoldUnknown(("x",), false_unknown_rate=rate).fit(  # threshold: on the windows, below
        {"x": Xtr[e1[fit], t1[fit]], "speed_rpm": btr["speed_rpm"][e1[fit], t1[fit]]}, None,
        btr["state"][e1[fit], t1[fit]], btr["severity"][e1[fit], t1[fit]])

    def windows(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X, b = flat[name]
        E, T, d = X.shape
        d2 = h.distances({"x": X.reshape(E * T, d), "speed_rpm": b["speed_rpm"].reshape(-1)})[0]
        rows, ep, st = settled_windows(d2.T.reshape(E, T, -1), b, k)
        e, t = window_ends(b, k)
        return rows.min(axis=1), ep, np.stack([st, b["severity"][e, t]])

    tr, tr_ep, _ = windows("train")
    threshold = float(np.quantile(tr[np.isin(tr_ep, cal_ep)], 1 - rate))
    known, _, _ = windows("known")
    novel, _, ns = windows("novel")
    res = unknown_metrics(known, novel, threshold, rate)
    res["head"] = "manifold_blocks"
    nstate = ns[0].astype(int)
    res["by_fault"] = {f: unknown_metrics(known, novel[nstate == 4 + j], threshold, rate)
                       for j, f in enumerate(COMPONENT_FAULTS)}
    kst = settled_windows(np.zeros(sets["known"][0]["state"].shape + (1,)), sets["known"][0], k)[2]
    res["_scores"] = {"known": known, "novel": novel, "novel_state": nstate, "novel_severity": ns[1],
                      "known_state": kst}
    return res


def commissioning_centres(ctx: Any, units: tuple[int, ...]) -> dict[int, dict[str, np.ndarray]]:
    """Each unit's healthy centre on every study key: the mean of the healthy blocks of its
    commissioning record after the first :data:`~agents.transfer.recentre.SKIP_BLOCKS`
    (:func:`agents.transfer.recentre.unit_centre`, which centres the paper's two keys only)."""
    from agents.transfer.recentre import SKIP_BLOCKS, unit_centre

    out = {}
    for u in units:
        rec = ctx.commissioning_record(u, u, "unknown_study")
        unit_centre(rec)  # its checks: a healthy record, long enough
        obs = obs_of(rec)
        out[u] = {k: np.asarray(obs[k], float).reshape(-1, *obs[k].shape[2:])[SKIP_BLOCKS:].mean(axis=0)
                  for k in KEYS}
    return out


def _flat_centres(centres: dict[int, dict[str, np.ndarray]]) -> dict[int, np.ndarray]:
    return {u: np.concatenate([np.ravel(c[k]) for k in KEYS]) for u, c in centres.items()}


def study_sets(env_kw: dict[str, Any], train_episodes: int, episodes: int, novel_specs_: list[EpisodeSpec],
               seed: int, sweep: dict[str, Any], eval_seed_set: int | None = None
               ) -> tuple[dict[str, tuple[dict, np.ndarray]], dict[str, Any], tuple[int, ...]]:
    """The study's episode sets ``{"train" | "known" | "novel": (stacked batch, unit per episode)}``,
    its env kwargs and units. Training episodes use the training seeds of set ``seed``, the known
    evaluation episodes the evaluation seeds of set ``eval_seed_set`` (default ``seed``)."""
    from amb_env.model.fleet import unit_ids

    units = tuple(unit_ids("train", FLEET_UNITS))
    kw = dict(env_kw, unit="random", fleet_split="train", fleet_size=FLEET_UNITS, features=KEYS)
    novel = [replace(s, env_kwargs=dict(s.env_kwargs, features=KEYS)) for s in novel_specs_]
    ev = seed if eval_seed_set is None else int(eval_seed_set)
    sets: dict[str, tuple[dict, np.ndarray]] = {}
    for name, specs in (("train", unit_specs(train_episodes, seed, kw, FAULT_STATES, units, True)),
                        ("known", unit_specs(episodes, ev, kw, FAULT_STATES, units, False)),
                        ("novel", novel)):
        if specs:  # (no novel set: a severity-only study)
            b = stack_records(run_episodes(specs, desc=f"study {name}", **sweep))
            sets[name] = (b, np.array([s.options["unit"] for s in sorted(specs, key=lambda s: s.index)]))
    return sets, kw, units


def run_unknown_study(env_kw: dict[str, Any], train_episodes: int, episodes: int, novel_specs_: list[EpisodeSpec],
                      seed: int, sweep: dict[str, Any], strategies: tuple[str, ...] = STRATEGIES,
                      aggregate_blocks: tuple[int, ...] = (1, 8, 16), severity: bool = True,
                      eval_seed_set: int | None = None,
                      heads: tuple[str, ...] = ("manifold_blocks", "manifold", "gaussian")
                      ) -> dict[str, Any]:
    """The study (module docstring): ``{strategy: {"k=<k>": metrics, "severity": ...}}`` plus the units.

    ``severity``: also :func:`agents.severity_study.study_severity` per strategy (the supervised classifier and its
    severity head trained on the study's training set). ``heads``: the unknown scores of
    :func:`study_scores`, the first under ``"k=<k>"``, the others under ``"<head> k=<k>"``.

    ``novel_specs_``: the component-fault episodes (already checked for a stable loop by the
    caller); their options must name a unit (:func:`unit_specs`).
    """
    from agents.episodes import get_env
    from agents.severity_study import study_severity
    from agents.transfer.worlds import TransferContext

    sets, kw, units = study_sets(env_kw, train_episodes, episodes, novel_specs_, seed, sweep, eval_seed_set)
    space = get_env(kw).observation_space
    centres = None
    out: dict[str, Any] = {"units": list(units), "keys": list(KEYS), "aggregate_blocks": list(aggregate_blocks),
                           "heads": list(heads)}
    for strategy in strategies:
        if strategy == "baseline_normalized" and centres is None:
            ctx = TransferContext(str(env_kw["rig"]), seed, kw, 0, units, 0, sweep)
            centres = commissioning_centres(ctx, units)
        c = centres if strategy == "baseline_normalized" else None
        out[strategy] = {}
        for j, head in enumerate(heads):
            for k in aggregate_blocks:
                r = study_scores(sets, _flat_centres(c) if c else None, k, head=head)
                r.pop("_scores")
                out[strategy][f"k={k}" if j == 0 else f"{head} k={k}"] = r
        if severity:
            out[strategy]["severity"] = study_severity(sets, c, space, seed, keys=KEYS)
            out[strategy]["severity"].pop("_severity_points", None)
    return out
