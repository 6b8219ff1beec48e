"""The unknown-fault benchmark: out-of-menu component faults, and leave-one-out over the menu.

Episode sets (seeds of :mod:`agents.episodes`; evaluation seeds disjoint from training seeds):

* training: ``train_episodes`` episodes on training seeds, ``fault_menu`` faults only (the
  supervised classifier gets ``SUPERVISED_TRAIN_FACTOR`` x as many, as in the detector
  benchmark); test-only faults never enter (:func:`agents.episodes.episode_specs` refuses it);
* known: ``episodes`` evaluation episodes of the menu (reference, dry_run, wear, loose_nut);
* novel: ``unknown_episodes`` evaluation episodes of the component faults
  (:data:`amb_env.channels.COMPONENT_FAULTS`, ``unknown_menu``), one after the other.

Out of menu: every baseline is fitted on the training set with its heads
(:func:`agents.open_set.fit_heads`); its unknown score on the settled known blocks is
compared with that on the settled component-fault blocks (:func:`agents.open_set.unknown_metrics`).

Leave-one-out: for each menu fault ``f``, each detector's unknown head is refitted on the
training episodes *without* ``f`` (whole episodes dropped, so ``f`` never enters), and the
settled known blocks of the other states are compared with the settled blocks of ``f``.
The unknown head depends on the detector's features only (not on its classifier), so
only the head is refitted.

Unstable loops: a component-fault episode whose loop is unstable (a degraded amplifier on
some rig B units) is reset first, left out of the scores and listed in ``unstable_episodes``
(:func:`stable_specs`). In the fleet world the component-fault episodes name their unit
(training-split units in turn), and :mod:`agents.unknown_study` adds the full-vector
Gaussian score per strategy (``nominal``, ``baseline_normalized``) and aggregation.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from agents.base import Agent
from agents.benchmark import env_kwargs_for, fitted_baselines, records, supervised_episodes
from agents.episodes import FAULT_STATES, EpisodeSpec, eval_seed, flat_blocks, stack_records, train_seed
from agents.open_set import FALSE_UNKNOWN_RATE, _sub, settled_scores, split_blocks, unknown_metrics
from agents.sweep import run_episodes
from agents.unknown_heads import UnknownHead
from agents.unknown_study import FLEET_UNITS, run_unknown_study
from amb_env.model.fleet import unit_ids

COMPONENT_FAULTS = ("sensor_gain_drift", "amplifier_degradation", "coil_short")
#: Detectors of the unknown benchmark (those with an unknown head).
DETECTORS = ("minimum_residual", "nearest_mean", "ci_multi_model", "ci_transfer_factor", "supervised")
#: Seed offset of the novel set (its own evaluation seeds, disjoint from the known set's).
NOVEL_SEED_OFFSET = 1


def novel_specs(n: int, seed: int, env_kw: dict[str, Any], units: tuple[int, ...] = ()) -> list[EpisodeSpec]:
    """The component-fault evaluation episodes: ``unknown_menu`` set, faults in turn, evaluation seeds;
    with ``units``, episode ``i`` runs on unit ``units[(i // 3) % len(units)]`` (the unknown study's
    ``baseline_normalized`` needs each episode's unit)."""
    kw = dict(env_kw, unknown_menu=COMPONENT_FAULTS)
    if units:
        kw.update(unit="random", fleet_split="train", fleet_size=len(units))
    return [EpisodeSpec(i, eval_seed(seed + NOVEL_SEED_OFFSET, i), {"fault": COMPONENT_FAULTS[i % 3]} | (
        {"unit": units[(i // 3) % len(units)]} if units else {}), kw) for i in range(int(n))]


def stable_specs(specs: list[EpisodeSpec]) -> tuple[list[EpisodeSpec], list[dict[str, Any]]]:
    """The specs whose closed loops are stable, and the others with the reason.

    A degraded amplifier can make a unit's loop unstable (rig B: units 1 and 7 of the training
    split above about 0.72 / 0.57 severity at their worst operating point, ``docs`` of
    :mod:`amb_env.model.component_faults`). That is a real consequence of the fault: the
    bearing would lose the rotor, a trip any monitor detects. A linear simulation of it is
    meaningless, so each episode is reset here first (cheap: its models are built, then read
    from the disk cache by the workers); an unstable one is left out of the scores and listed
    (``unstable_episodes``: index, seed, fault, message), counted as detected.
    """
    from agents.episodes import get_env
    from amb_env.model.closed_loop import UnstableLoopError

    kept, dropped = [], []
    for s in specs:
        try:
            get_env(s.env_kwargs).reset(seed=s.seed, options=s.options)
            kept.append(s)
        except UnstableLoopError as e:
            dropped.append({"index": s.index, "seed": s.seed, "fault": s.options["fault"], "message": str(e)})
    return kept, dropped


def _out_of_menu(head: UnknownHead, known: dict, novel: dict) -> dict[str, Any]:
    k = settled_scores(head, known, (0, 1, 2, 3))
    res = unknown_metrics(k, settled_scores(head, novel, (4, 5, 6)), head.threshold)
    res["by_fault"] = {f: unknown_metrics(k, settled_scores(head, novel, (4 + j,)), head.threshold)
                       for j, f in enumerate(COMPONENT_FAULTS)}
    return res


def _episodes_without(batch: dict[str, np.ndarray], fault: int) -> dict[str, np.ndarray]:
    keep = batch["episode_fault"][:, 0] != fault
    return {k: v[keep] for k, v in batch.items()}


def leave_one_out(agent: Agent, train: dict[str, np.ndarray], known: dict[str, np.ndarray],
                  rate: float = FALSE_UNKNOWN_RATE) -> dict[str, Any]:
    """Per held-out menu fault: the agent's unknown head refitted without it, its metrics on it."""
    keys = agent.heads["unknown"].keys
    out: dict[str, Any] = {}
    for f in range(1, len(FAULT_STATES)):
        obs, truth = flat_blocks(_episodes_without(train, f))
        fit, cal = split_blocks(truth, cycle=len(FAULT_STATES) - 1)
        head = UnknownHead(keys, false_unknown_rate=rate).fit(_sub(obs, fit), _sub(obs, cal))
        others = tuple(s for s in range(len(FAULT_STATES)) if s != f)
        k, u = settled_scores(head, known, others), settled_scores(head, known, (f,))
        out[FAULT_STATES[f]] = unknown_metrics(k, u, head.threshold, rate)
    return out


def run_unknown_benchmark(rig: str = "A", episodes: int = 24, unknown_episodes: int = 24, seed: int = 0,
                          train_episodes: int = 32, out_dir: str | None = None, executor: str = "local",
                          workers: int = 2, address: str | None = None, episode_blocks: int | None = None,
                          progress: bool = True, env_overrides: dict[str, Any] | None = None,
                          supervised_train_episodes: int | None = None,
                          strategies: tuple[str, ...] = ("nominal", "baseline_normalized"),
                          aggregate_blocks: tuple[int, ...] = (1, 8, 16), eval_seed_set: int | None = None,
                          detectors: bool = True, severity: bool = True) -> dict[str, Any]:
    """Run the benchmark (module docstring); returns ``{"detectors": {name: metrics}, "study": ...}``.

    ``strategies`` and ``aggregate_blocks``: of the full-vector study (:mod:`agents.unknown_study`;
    ``baseline_normalized`` needs the fleet world, ``unit="random"``); ``()``: no study. The study
    trains on its own ``supervised_train_episodes`` training episodes (each naming its unit).
    ``eval_seed_set``: the set seed of the evaluation episodes, known and novel (default
    ``seed``; the training episodes always use the training seeds of ``seed``).
    ``detectors=False``: the study only (no detector heads, no leave-one-out); ``severity=False``:
    the study without its severity part.
    """
    t0 = time.perf_counter()
    env_kw = env_kwargs_for(rig, episode_blocks, env_overrides)
    sweep: dict[str, Any] = {"out_dir": out_dir, "executor": executor, "workers": workers, "address": address,
                             "progress": progress}
    n_sup = supervised_episodes(train_episodes, supervised_train_episodes)
    ev = seed if eval_seed_set is None else int(eval_seed_set)
    fleet = env_kw.get("unit") == "random"
    for name in ("baseline_normalized", "oracle"):
        if name in strategies and not fleet:
            raise ValueError(f"strategy {name} needs the fleet world (unit='random'); use --world fleet "
                             "or drop it from --strategies")
    units = tuple(unit_ids("train", FLEET_UNITS)) if fleet else ()
    nspecs, unstable = stable_specs(novel_specs(unknown_episodes, ev, env_kw, units))
    results = _detector_results(env_kw, train_episodes, n_sup, episodes, seed, ev, nspecs, sweep) if detectors else {}
    study = (run_unknown_study(env_kw, n_sup, episodes, nspecs, seed, sweep, strategies, aggregate_blocks,
                               severity=severity, eval_seed_set=ev) if strategies else {})
    return {"rig": rig, "episodes": int(episodes), "unknown_episodes": int(unknown_episodes), "seed": int(seed),
            "eval_seed_set": ev, "train_episodes": int(train_episodes), "supervised_train_episodes": n_sup,
            "false_unknown_rate": FALSE_UNKNOWN_RATE, "env_kwargs": env_kw,
            "seeds": {"train": [train_seed(seed, 0), train_seed(seed, max(train_episodes, n_sup) - 1)],
                      "known": [eval_seed(ev, 0), eval_seed(ev, episodes - 1)],
                      "novel": [eval_seed(ev + NOVEL_SEED_OFFSET, 0),
                                eval_seed(ev + NOVEL_SEED_OFFSET, unknown_episodes - 1)]},
            "unstable_episodes": unstable, "study": study,
            "wall_time_s": time.perf_counter() - t0, "detectors": results}


def _detector_results(env_kw: dict[str, Any], train_episodes: int, n_sup: int, episodes: int, seed: int, ev: int,
                      nspecs: list[EpisodeSpec], sweep: dict[str, Any]) -> dict[str, Any]:
    """The detectors' own unknown heads: out of menu and leave-one-out (module docstring)."""
    dets = fitted_baselines(env_kw, train_episodes, seed, sweep, names=DETECTORS, supervised_train_episodes=n_sup)
    train = records(env_kw, max(train_episodes, n_sup), seed, True, sweep)  # resumed from the sweep cache
    known = records(env_kw, episodes, ev, False, sweep)
    novel = stack_records(run_episodes(nspecs, desc="novel episodes", **sweep))
    results = {}
    for name, agent in dets.items():
        if "unknown" not in agent.heads:
            continue
        n = n_sup if name.startswith("supervised") else train_episodes
        res = _out_of_menu(agent.heads["unknown"], known, novel)
        res["leave_one_out"] = leave_one_out(agent, {k: v[:n] for k, v in train.items()}, known)
        res["threshold"] = float(agent.heads["unknown"].threshold)
        results[name] = res
    return results
