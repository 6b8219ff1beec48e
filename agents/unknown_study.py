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
    ``oracle``: the ``manifold_blocks`` head of each unit fitted on that unit's own training
    episodes (the upper bound: no unit-to-unit scatter left), one threshold over the pooled
    calibration windows.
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
    :data:`~agents.unknown_windows.WARMUP_BLOCKS` of an episode never enter a window. Training, thresholds and
    evaluation all use the same ``k``.

Severity (:func:`agents.severity_study.study_severity`): the supervised classifier and its ensemble severity head
trained on the study's training set per strategy, scored as the detector benchmark scores
severity (settled, correctly diagnosed fault blocks of the known evaluation set).

Threshold (``manifold_blocks``): the 98th percentile of every training window, each scored out of
fold (:func:`~agents.unknown_windows.part_windows`: four folds of whole rounds over the units,
:func:`~agents.unknown_windows.calibration_split`); the other heads: of the windows of the held-out
quarter. So a stated 2 % false-unknown rate; the
evaluation seeds (known set ``eval_seed_set``, default ``seed``; component faults of the
set after it) are never used to fit or tune anything.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from agents.episodes import FAULT_STATES, EpisodeSpec, episode_fault, eval_seed, obs_of, stack_records, train_seed
from agents.open_set import FALSE_UNKNOWN_RATE, unknown_metrics
from agents.sweep import run_episodes
from agents.unknown_heads import GaussianUnknown, ManifoldUnknown
from agents.unknown_windows import (
    calibration_split,
    episode_bootstrap,
    part_windows,
    settled_windows,
    window_ends,
)
from amb_env.channels import COMPONENT_FAULTS

#: The study's features: the paper's two (displacement only) and the test -> coil-current factors
#: (:mod:`agents.unknown_physics`: a drifting probe gain or a shorted coil scales the
#: displacement-to-current ratio, which the displacement features alone hardly see).
KEYS = ("multi_model", "transfer_factor", "current_factor")
#: The unknown scores' features: :data:`KEYS` and the coil impedance relative to the model's
#: (``coil_impedance``, :mod:`amb_env.envs.features`: the current loop, moved only by the amplifier
#: and the coil; a shorted coil's ``L' / L``), 64 entries. The severity head reads :data:`KEYS`.
UNKNOWN_KEYS = (*KEYS, "coil_impedance")
STRATEGIES = ("nominal", "baseline_normalized", "oracle")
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


def plane_ratios(X: np.ndarray) -> np.ndarray:
    """Per bearing plane, the x-over-y ratios the unit's tolerances cancel in, (..., 64) -> (..., 16).

    Per line ``f`` and plane (axes ``x_b``, ``y_b``), ``log |q|`` and ``angle q`` of

    * ``q = (T_x / T_i)_x / (T_x / T_i)_y``: the plant as seen through each probe. A probe of
      gain ``g`` measures ``g x``, so ``T_x / T_i = g P`` on its axis, ``P`` the bearing's plant
      from current to displacement; a drifting probe moves its axis's ratio by ``g`` and the
      plane's other axis not at all. The fleet's probe-gain tolerance is one gain per unit (every
      probe alike) and the magnet constant's one per bearing, so both cancel in ``q``; a menu
      fault (seal, nut, dry run) is axisymmetric and moves both axes alike.
    * ``q = Z_y / Z_x``, the coil impedances (``coil_impedance``): a shorted coil lowers its own
      axis's ``L``; the amplifier-bandwidth tolerance and a degraded amplifier move every axis alike.
    """
    tx, ti, z = X[..., 16:32], X[..., 32:48], X[..., 48:64]

    def cplx(t: np.ndarray) -> np.ndarray:
        return t[..., :8] + 1j * t[..., 8:]  # entry 4 f + a: line f, axis a

    def safe(v: np.ndarray) -> np.ndarray:
        return np.where(np.abs(v) > 1e-12, v, 1e-12)

    r, zc = cplx(tx) / safe(cplx(ti)), cplx(z)
    out = []
    for v, a, b in ((r, 0, 1), (r, 2, 3), (zc, 1, 0), (zc, 3, 2)):  # axes x1, y1, x2, y2
        q = v[..., a::4] / safe(v[..., b::4])  # (..., 2 lines)
        out += [np.log(np.maximum(np.abs(q), 1e-12)), np.angle(q)]
    return np.concatenate(out, axis=-1)


#: The 48 pump entries and the coil impedance at the high test line (entries ``48 + 4 f + a`` and
#: ``56 + 4 f + a`` for line ``f = 0``: 1000 Hz on rig A, 740 Hz on rig B, the extractor's first
#: significant frequency; :func:`run_unknown_study` checks it is the higher one). The sampled
#: amplifier ``G = (1 - a) / (z - a)`` identifies the current loop's bandwidth through its phase lag,
#: ``atan(f / f_bw)``: 34 degrees at 1000 Hz for the 1500 Hz amplifier, 0.8 degrees at 20 Hz (rig B's
#: 60 Hz: 2.3 degrees), where ``L' / L`` is the noise over a transparent amplifier (block scatter 0.5
#: against 0.02 at 1 kHz on the dev records).
HF = np.r_[0:48, 48:52, 56:60]
#: The coil impedances' ``Z_y / Z_x`` of both planes at the high test line in :func:`plane_ratios`
#: (``log |q|`` and ``angle q``): the amplifier-bandwidth tolerance and a degraded amplifier, common
#: to every axis, cancel; a shorted coil does not.
COIL_RATIOS_HF = [8, 10, 12, 14]

#: Feature vectors of the study (on the :data:`UNKNOWN_KEYS` vector): every entry (``full``), the
#: 48 entries of :data:`KEYS` alone (``without_coil``: no ``coil_impedance``), every entry in two
#: parts with a head each (``split``, :data:`PARTS`), the plane asymmetries of the 48
#: (:func:`asymmetry`), or every entry and the 16 plane ratios of :func:`plane_ratios` in three
#: parts (``ratios``).
FEATURE_SETS = {"full": lambda X: X, "without_coil": lambda X: X[..., :48], "split": lambda X: X,
                "asymmetry": lambda X: asymmetry(X[..., :48]),
                "ratios": lambda X: np.concatenate([X, plane_ratios(X)], axis=-1),
                "hf": lambda X: X[..., HF], "split_hf": lambda X: X[..., HF],
                "split3": lambda X: np.concatenate([X[..., HF], plane_ratios(X)[..., COIL_RATIOS_HF]], axis=-1)}


def features(batch: dict[str, np.ndarray], centres: dict[int, np.ndarray] | None,
             units: np.ndarray, kind: str = "full") -> np.ndarray:
    """(E, T, d) feature vectors of :data:`FEATURE_SETS` ``kind``, minus each episode's unit's
    (its commissioning centre through the same map) with ``centres``."""
    obs = obs_of(batch)
    E, T = batch["state"].shape
    f = FEATURE_SETS[kind]
    X = f(np.concatenate([np.asarray(obs[k], float).reshape(E, T, -1) for k in UNKNOWN_KEYS], axis=2))
    if centres is not None:
        X = X - np.stack([f(centres[int(u)]) for u in units])[:, None]
    return X


def study_scores(sets: dict[str, tuple[dict, np.ndarray]], centres: dict[int, np.ndarray] | None, k: int,
                 rate: float = FALSE_UNKNOWN_RATE, head: str = "manifold", kind: str = "full",
                 per_unit: bool = False) -> dict[str, Any]:
    """Fit the unknown score on the training windows, score known and novel windows.

    ``head``: ``"manifold_blocks"``, ``"manifold"`` or ``"gaussian"`` (module docstring);
    ``kind``: the feature set (:data:`FEATURE_SETS`); ``per_unit`` (``oracle``, ``manifold_blocks``
    only): one head per unit, fitted on that unit's training episodes and scoring that unit's
    windows. The result holds the metrics of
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
    fit_ep, cal_ep = calibration_split(E, len(np.unique(sets["train"][1])))
    fit, cal = np.isin(ep, fit_ep), np.isin(ep, cal_ep)

    def obs(w: tuple, m: np.ndarray | slice = slice(None)) -> dict[str, np.ndarray]:
        return {"x": w[0][m], "speed_rpm": w[4][m]}

    tr = win["train"]
    if head == "manifold_blocks":
        return _block_scores(sets, centres, k, rate, kind, per_unit)
    if per_unit:
        raise ValueError(f"per_unit (strategy oracle) needs head = 'manifold_blocks', got {head!r}")
    if head == "gaussian":
        h: Any = GaussianUnknown(("x",), false_unknown_rate=rate).fit(obs(tr, fit), obs(tr, cal), state[fit])
    elif head == "manifold":
        h = ManifoldUnknown(("x",), false_unknown_rate=rate).fit(obs(tr, fit), obs(tr, cal), state[fit], sev[fit])
    else:
        raise ValueError(f"head = {head!r}: allowed values are ('manifold_blocks', 'manifold', 'gaussian')")
    known = h.score(obs(win["known"]))
    fault = win["novel"][2] >= 4  # a component fault's windows (not the healthy ones before its onset)
    nwin = tuple(w[fault] for w in win["novel"])
    nstate = nwin[2]
    novel = h.score(obs(nwin)) if len(nstate) else np.zeros(0)
    res = unknown_metrics(known, novel, h.threshold, rate)
    res["head"] = head
    res["by_fault"] = {f: unknown_metrics(known, novel[nstate == 4 + j], h.threshold, rate)
                       for j, f in enumerate(COMPONENT_FAULTS)}
    res["_scores"] = {"known": known, "novel": novel, "novel_state": nstate, "novel_severity": nwin[3],
                      "known_state": win["known"][2]}
    return res


#: Feature sets scored in parts (:func:`_block_scores`): ``split``, the pump's 48 entries and the
#: coil impedance's 16 each with its own head, a window unknown when either part is; ``ratios``,
#: those two and the plane ratios (:func:`plane_ratios`) as a third.
PARTS = {"split": (slice(0, 48), slice(48, 64)), "ratios": (slice(0, 48), slice(48, 64), slice(64, 80)),
         "split_hf": (slice(0, 48), slice(48, 56)), "split3": (slice(0, 48), slice(48, 56), slice(56, 60))}


#: Severity bands of :func:`severity_bands` (lower edges; the last band includes 1).
SEVERITY_BANDS = (0.0, 0.4, 0.6, 0.8)


def severity_bands(known: np.ndarray, novel: np.ndarray, state: np.ndarray, severity: np.ndarray,
                   rate: float = FALSE_UNKNOWN_RATE) -> dict[str, dict[str, dict[str, float | int | None]]]:
    """Per component fault and severity band: recall of its windows at the known windows' ``1 - rate``
    quantile (the ``unknown_recall_at_2pct`` cut) and the number of windows."""
    cut = float(np.quantile(known, 1 - rate))
    edges = [*SEVERITY_BANDS, np.inf]
    out: dict[str, dict[str, dict[str, float | int | None]]] = {}
    for j, f in enumerate(COMPONENT_FAULTS):
        out[f] = {}
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            m = (state == 4 + j) & (severity >= lo) & (severity < hi)
            out[f][f"{lo:.1f}-{min(hi, 1.0):.1f}"] = {"recall": float(np.mean(novel[m] > cut)) if m.any() else None,
                                                    "windows": int(m.sum())}
    return out


def window_scores(sets: dict[str, tuple[dict, np.ndarray]], centres: dict[int, np.ndarray] | None, k: int,
                  rate: float, kind: str = "full", per_unit: bool = False, rounds: np.ndarray | None = None
                  ) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], float]:
    """Every window's ``(score, episode)`` per set of ``sets`` and the cross-fitted threshold of
    :func:`_block_scores` (``rounds``: :func:`~agents.unknown_windows.part_windows`)."""
    flat = {name: (features(b, centres, u, kind), b, np.asarray(u)) for name, (b, u) in sets.items()}
    n_units = len(np.unique(flat["train"][2]))
    parts = [part_windows(flat, sl, k, rate, n_units, per_unit, rounds) for sl in PARTS.get(kind, (slice(None),))]
    if len(parts) == 1:
        win = parts[0]
    else:  # each part normalised by its own out-of-fold quantile; unknown when any part is
        q = [float(np.quantile(p["train"][0], 1 - rate / len(parts))) for p in parts]
        win = {n: (np.max([p[n][0] / qi for p, qi in zip(parts, q, strict=True)], axis=0), parts[0][n][1])
               for n in parts[0]}
    return win, float(np.quantile(win["train"][0], 1 - rate))


def _block_scores(sets: dict[str, tuple[dict, np.ndarray]], centres: dict[int, np.ndarray] | None, k: int,
                  rate: float, kind: str = "full", per_unit: bool = False) -> dict[str, Any]:
    """``head="manifold_blocks"``: :class:`ManifoldUnknown` fitted on single settled training
    blocks; a window's score is ``min_c`` of the mean over its ``k`` blocks of the block's
    distance to state ``c`` (at each block's best severity). ``per_unit``: each unit's own head
    (fitted on its training episodes).

    Threshold, cross-fitted: the 98th percentile of every training window, each scored out of
    fold (:func:`~agents.unknown_windows.part_windows`), so all training episodes calibrate (a quarter did before: the
    false-unknown rate at the threshold then hung on a few episodes). :data:`PARTS`: each part's
    score over its own out-of-fold ``1 - rate / n_parts`` percentile, the window's score their maximum.
    """
    win, threshold = window_scores(sets, centres, k, rate, kind, per_unit)
    tr, tr_ep = win["train"]
    known, known_ep = win["known"]
    e, t = window_ends(sets["novel"][0], k)
    nstate = sets["novel"][0]["state"][e, t].astype(int)
    fault = nstate >= 4  # a component fault's windows (not the healthy ones before its onset)
    novel, nstate, e, t = win["novel"][0][fault], nstate[fault], e[fault], t[fault]
    res = unknown_metrics(known, novel, threshold, rate)
    res["head"] = "manifold_blocks"
    res["calibration_windows"], res["calibration_episodes"] = int(tr.size), int(len(np.unique(tr_ep)))
    res["false_unknown_rate_ci90"] = episode_bootstrap(known > threshold, known_ep)
    res["by_fault"] = {f: unknown_metrics(known, novel[nstate == 4 + j], threshold, rate)
                       for j, f in enumerate(COMPONENT_FAULTS)}
    res["recall_by_severity"] = severity_bands(known, novel, nstate, sets["novel"][0]["severity"][e, t], rate)
    kst = settled_windows(np.zeros(sets["known"][0]["state"].shape + (1,)), sets["known"][0], k)[2]
    res["_scores"] = {"known": known, "novel": novel, "novel_state": nstate,
                      "novel_severity": sets["novel"][0]["severity"][e, t], "known_state": kst}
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
                  for k in UNKNOWN_KEYS}
    return out


def _flat_centres(centres: dict[int, dict[str, np.ndarray]], keys: tuple[str, ...] = KEYS) -> dict[int, np.ndarray]:
    return {u: np.concatenate([np.ravel(c[k]) for k in keys]) for u, c in centres.items()}


def study_sets(env_kw: dict[str, Any], train_episodes: int, episodes: int, novel_specs_: list[EpisodeSpec],
               seed: int, sweep: dict[str, Any], eval_seed_set: int | None = None
               ) -> tuple[dict[str, tuple[dict, np.ndarray]], dict[str, Any], tuple[int, ...]]:
    """The study's episode sets ``{"train" | "known" | "novel": (stacked batch, unit per episode)}``,
    its env kwargs and units. Training episodes use the training seeds of set ``seed``, the known
    evaluation episodes the evaluation seeds of set ``eval_seed_set`` (default ``seed``)."""
    from amb_env.model.fleet import unit_ids

    units = tuple(unit_ids("train", FLEET_UNITS))
    kw = dict(env_kw, unit="random", fleet_split="train", fleet_size=FLEET_UNITS, features=UNKNOWN_KEYS)
    novel = [replace(s, env_kwargs=dict(s.env_kwargs, features=UNKNOWN_KEYS)) for s in novel_specs_]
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
                      heads: tuple[str, ...] = ("manifold_blocks", "manifold", "gaussian"),
                      feature_sets: tuple[str, ...] = ("full", "without_coil", "split", "split_hf"),
                      leave_one_out: bool = True) -> dict[str, Any]:
    """The study (module docstring): ``{strategy: {"k=<k>": metrics, "severity": ...}}`` plus the units.

    ``severity``: also :func:`agents.severity_study.study_severity` per strategy but ``oracle`` (the
    supervised classifier and its severity head trained on the study's training set). ``heads`` x ``feature_sets``: the
    unknown scores of :func:`study_scores`, the first of each under ``"k=<k>"``, the others under
    ``"<head> k=<k>"`` / ``"<head> <feature set> k=<k>"``. ``oracle``: ``manifold_blocks`` per unit
    (its heads see the true unit's training episodes; nothing re-centred). ``leave_one_out``: per
    strategy but ``oracle`` and feature set, :func:`agents.unknown_loo.study_leave_one_out` at the
    largest ``k``, under ``"leave_one_out <feature set> k=<k>"``.

    ``novel_specs_``: the component-fault episodes (already checked for a stable loop by the
    caller); their options must name a unit (:func:`unit_specs`).
    """
    from agents.episodes import get_env
    from agents.severity_study import study_severity
    from agents.transfer.worlds import TransferContext
    from agents.unknown_loo import study_leave_one_out

    sets, kw, units = study_sets(env_kw, train_episodes, episodes, novel_specs_, seed, sweep, eval_seed_set)
    env = get_env(kw)
    space = env.observation_space
    freqs = np.asarray(env.unwrapped._features.bank.freqs, float)
    if any(k.endswith("_hf") or k == "hf" for k in feature_sets) and not freqs[0] > freqs[1:].max():
        raise ValueError(f"feature sets {feature_sets}: HF takes the coil impedance at the first test line, "
                         f"but the lines are {freqs.tolist()} Hz (the first is not the highest)")
    centres = None
    out: dict[str, Any] = {"units": list(units), "keys": list(UNKNOWN_KEYS), "aggregate_blocks": list(aggregate_blocks),
                           "heads": list(heads), "feature_sets": list(feature_sets)}
    for strategy in strategies:
        if strategy == "baseline_normalized" and centres is None:
            ctx = TransferContext(str(env_kw["rig"]), seed, kw, 0, units, 0, sweep)
            centres = commissioning_centres(ctx, units)
        c = centres if strategy == "baseline_normalized" else None
        oracle = strategy == "oracle"
        out[strategy] = {}
        for j, head in enumerate(heads[:1] if oracle else heads):
            for kind in feature_sets:
                if kind in PARTS and head != "manifold_blocks":
                    continue  # scored in parts by the block head only
                for k in aggregate_blocks:
                    r = study_scores(sets, _flat_centres(c, UNKNOWN_KEYS) if c else None, k, head=head, kind=kind,
                                     per_unit=oracle)
                    r.pop("_scores")
                    r["features"] = kind
                    name = [head] * (j > 0 or kind != feature_sets[0]) + [kind] * (kind != feature_sets[0])
                    out[strategy][" ".join([*name, f"k={k}"])] = r
        for kind in feature_sets if leave_one_out and not oracle else ():
            k = max(aggregate_blocks)
            out[strategy][f"leave_one_out {kind} k={k}"] = study_leave_one_out(
                sets, _flat_centres(c, UNKNOWN_KEYS) if c else None, k, window_scores, kind)
        if severity and not oracle:
            out[strategy]["severity"] = study_severity(sets, c, space, seed, keys=KEYS)
            out[strategy]["severity"].pop("_severity_points", None)
    return out
