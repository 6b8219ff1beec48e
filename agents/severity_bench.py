"""The severity study in the fleet world: ``nominal``, ``baseline_normalized``, ``oracle``, ``calibrated_twin``.

Where the severity error comes from: the supervised classifier and the severity heads of
:mod:`agents.severity_study` trained and scored per strategy, on the issue's fleet world
(a training-split unit, flow 0.5-1.3 x nominal and 10-60 degC per episode).

Strategies (:data:`STRATEGIES`)
    ``nominal``: detectors on the nominal model, trained over the fleet (the study sets of
    :func:`agents.unknown_study.study_sets`: episode ``i`` on unit ``units[(i // 4) % 8]``).
    ``baseline_normalized``: the same episodes re-centred on each unit's healthy commissioning
    centre, the centre as an extra input (:func:`agents.unknown_study.commissioning_centres`).
    ``oracle``: the unit's scatter removed. Per unit, the bank built on the true unit
    (``model=<unit file>``) and the classifier and heads trained on episodes of the true unit
    (``unit=<unit file>``), as the transfer issue's oracle; scored on the evaluation episodes of
    that unit (the same seeds, states and units as the other strategies' evaluation set; exact
    operating-point models, :data:`agents.transfer.worlds.OPERATING_MODEL`). Results pooled over
    the units.
    ``calibrated_twin``: as the oracle, on the unit's twin instead of the truth. The transfer
    issue's workflow (:func:`agents.transfer.twin.identification_record`: 20 s of healthy
    identification record at the commissioning point, seed
    :func:`agents.transfer.worlds.identification_seed`; :func:`agents.transfer.twin.calibrate_unit`)
    gives ``twin.json``; the bank is built on it and the detectors trained on episodes simulated
    on it, then scored on the true unit's evaluation episodes with the bank on the twin.

Seeds: training episodes use the training seeds of set ``seed`` (the oracle's: ``0 ..
oracle_train_episodes - 1`` on every unit), evaluation episodes the evaluation seeds of set
``eval_seed_set``; nothing is fitted or tuned on the evaluation set.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark import env_kwargs_for
from agents.episodes import FAULT_STATES, EpisodeSpec, episode_fault, eval_seed, get_env, stack_records, train_seed
from agents.severity_study import HEAD_KINDS, input_keys, severity_runs, severity_table, strategy_batch
from agents.sweep import run_episodes
from agents.unknown_study import KEYS, commissioning_centres, study_sets

STRATEGIES = ("nominal", "baseline_normalized", "oracle", "calibrated_twin")
#: Strategies trained per unit (:func:`_per_unit`).
PER_UNIT = ("oracle", "calibrated_twin")
#: The issue's fleet world (``AMBPump-v1``'s defaults of the benchmarks' ``--world fleet``).
FLEET_WORLD = {"unit": "random", "flow_range_rel": (0.5, 1.3), "temperature_range_c": (10.0, 60.0)}


def oracle_specs(kw: dict[str, Any], unit_path: str, unit_index: int, n_units: int, n_train: int, episodes: int,
                 seed: int, ev: int, twin: str | None = None) -> tuple[list[EpisodeSpec], list[EpisodeSpec]]:
    """Training and evaluation episodes of one unit for the oracle (module docstring): training
    seeds ``0 .. n_train - 1`` of set ``seed``; the evaluation episodes ``i`` of set ``ev`` that the
    fleet sets run on this unit (``(i // 4) % n_units == unit_index``). With ``twin`` (a twin's
    JSON), the training plant and the bank are the twin; the evaluation plant stays the unit."""
    from agents.transfer.worlds import OPERATING_MODEL

    base = {k: v for k, v in kw.items() if k not in ("fleet_split", "fleet_size", "unit")}
    bank = twin or unit_path
    tkw = dict(base, unit=bank, model=bank, operating_model=OPERATING_MODEL)
    ekw = dict(tkw, unit=unit_path)
    train = [EpisodeSpec(i, train_seed(seed, i), {"fault": episode_fault(i)}, tkw) for i in range(int(n_train))]
    known = [EpisodeSpec(i, eval_seed(ev, i), {"fault": episode_fault(i)}, ekw) for i in range(int(episodes))
             if (i // len(FAULT_STATES)) % n_units == unit_index]
    return train, known


def unit_twin(rig: str, unit_id: int, unit_path: str, seed: int, out_dir: Path) -> dict[str, Any]:
    """The calibrated twin of a unit (module docstring); ``calibrate_unit``'s summary (``twin``: its
    path), saved under ``out_dir/twins/unit_<id>`` and reused for the same record."""
    from agents.transfer.twin import calibrate_unit, identification_record
    from agents.transfer.worlds import identification_seed

    rec = identification_record(unit_path, identification_seed(seed, unit_id))
    return calibrate_unit(rec, rig, out_dir / "twins" / f"unit_{rig}_{unit_id}")


def _concat(parts: list[Any]) -> Any:
    if isinstance(parts[0], dict):
        return {k: _concat([p[k] for p in parts]) for k in parts[0]}
    return np.concatenate(parts, axis=0)


def _per_unit(strategy: str, kw: dict[str, Any], units: tuple[int, ...], n_train: int, episodes: int, seed: int,
              ev: int, sweep: dict[str, Any], kinds: tuple[str, ...], windows: tuple[int, ...], out_dir: Path,
              twins: dict[str, Any]) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]], dict[str, np.ndarray]]:
    """``oracle`` or ``calibrated_twin``, unit by unit, pooled; each twin's summary into ``twins``."""
    from agents.transfer.worlds import unit_file

    preds, infos, kbs = [], [], []
    rig = str(kw["rig"])
    for j, u in enumerate(units):
        path = str(unit_file(out_dir, rig, u, ()))
        tr, kn = oracle_specs(kw, path, j, len(units), n_train, episodes, seed, ev)
        if not kn:
            continue  # no evaluation episode on this unit: nothing to commission or train
        if strategy == "calibrated_twin":
            twins[str(u)] = unit_twin(rig, u, path, seed, out_dir)
            tr, kn = oracle_specs(kw, path, j, len(units), n_train, episodes, seed, ev, str(twins[str(u)]["twin"]))
        tb = stack_records(run_episodes(tr, desc=f"{strategy} unit {u} training", **sweep))
        kb = stack_records(run_episodes(kn, desc=f"{strategy} unit {u} evaluation", **sweep))
        space = get_env(tr[0].env_kwargs).observation_space
        pred, info = severity_runs(tb, kb, KEYS, space, seed, kinds, windows)
        preds.append(pred)
        infos.append(info)
        kbs.append(kb)
    return _concat(preds), _concat(infos), _concat(kbs)


def run_severity_study(rig: str = "A", seed: int = 0, eval_seed_set: int | None = None, train_episodes: int = 128,
                       episodes: int = 32, sweep: dict[str, Any] | None = None,
                       strategies: tuple[str, ...] = STRATEGIES, kinds: tuple[str, ...] = HEAD_KINDS,
                       windows: tuple[int, ...] = (1,), oracle_train_episodes: int = 64,
                       out_dir: str | Path = "results/severity") -> dict[str, Any]:
    """The study (module docstring): ``{"strategies": {strategy: {"<kind> w=<window>": metrics,
    "accuracy": ...}}, ...}``; each head's per-block points under ``_severity_points`` (plots).

    ``kinds``: severity heads (:data:`agents.severity_study.HEAD_KINDS`); ``windows``: blocks of
    the causal running median (:func:`agents.severity_study.running_median`; 1: per block).
    """
    for s in strategies:
        if s not in STRATEGIES:
            raise ValueError(f"strategy {s!r}: allowed values are {STRATEGIES}")
    t0 = time.perf_counter()
    ev = seed if eval_seed_set is None else int(eval_seed_set)
    out = Path(out_dir)
    sweep = dict(sweep or {}, out_dir=str(out))
    env_kw = env_kwargs_for(rig, None, FLEET_WORLD)
    fleet = [s for s in strategies if s not in PER_UNIT]
    sets, kw, units = study_sets(env_kw, train_episodes if fleet else 4, episodes, [], seed, sweep, ev)
    space = get_env(kw).observation_space
    res: dict[str, Any] = {}
    for s in fleet:
        c = None
        if s == "baseline_normalized":
            from agents.transfer.worlds import TransferContext

            c = commissioning_centres(TransferContext(rig, seed, kw, 0, units, 0, sweep), units)
        tb, kb = strategy_batch(sets["train"], c, keys=KEYS), strategy_batch(sets["known"], c, keys=KEYS)
        pred, info = severity_runs(tb, kb, input_keys(KEYS, c, space), space, seed, kinds, windows)
        res[s] = severity_table(pred, info, kb)
    twins: dict[str, Any] = {}
    for s in (s for s in strategies if s in PER_UNIT):
        res[s] = severity_table(*_per_unit(s, kw, units, oracle_train_episodes, episodes, seed, ev, sweep,
                                           kinds, windows, out, twins))
    return {"twins": twins, "rig": rig, "seed": int(seed), "eval_seed_set": ev, "units": list(units),
            "keys": list(KEYS),
            "train_episodes": int(train_episodes), "oracle_train_episodes": int(oracle_train_episodes),
            "episodes": int(episodes), "heads": list(kinds), "windows": list(windows), "env_kwargs": kw,
            "seeds": {"train": [train_seed(seed, 0), train_seed(seed, max(train_episodes, oracle_train_episodes) - 1)],
                      "known": [eval_seed(ev, 0), eval_seed(ev, episodes - 1)]},
            "strategies": res, "wall_time_s": time.perf_counter() - t0}


def public_severity(v: Any) -> Any:
    """``v`` for JSON: without private (``_``-prefixed) entries at any depth, non-finite floats as ``None``."""
    if isinstance(v, dict):
        return {k: public_severity(x) for k, x in v.items() if not str(k).startswith("_")}
    if isinstance(v, list | tuple):
        return [public_severity(x) for x in v]
    if isinstance(v, float | np.floating):
        return float(v) if np.isfinite(v) else None
    return v
