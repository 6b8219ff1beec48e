"""The transfer benchmark: every strategy x condition on held-out units of the test split.

For each unit (ids of the fleet's ``"test"`` split) and each group of conditions sharing
the unit's effects, the runner writes the unit file, rolls out its commissioning record,
and lets every strategy commission a detector set from what it may use
(:mod:`agents.transfer.strategies`); each detector then diagnoses the same evaluation
episodes of the unit (evaluation seeds, the same plant and scenario for every strategy; the
features come from the strategy's model: the nominal bank, or the oracle's bank on the
unit). Predictions of a finished unit are written atomically to
``out_dir/transfer/<run tag>/``, so an interrupted run resumes at the next unit; roll-outs
resume through :func:`agents.sweep.run_episodes`. Saved agents (``TransferContext.agents``, rows
of ``fleet_randomized``) are not part of the run tag: each one's diagnoses of a unit are saved
apart, under the agent file's content key (:func:`agent_results`), so a rerun with a new or
retrained agent reuses every strategy's saved results and scores only that agent. Fitting and
scoring of a unit run in one process (this one, or with ``processes > 1`` a worker of a spawn pool, after the one-off
training here), so the results do not depend on the executor or the process count. A strategy
that fails on a unit (an exception in its commissioning or in the roll-outs on its bank) is
recorded with the reason (``failed`` in its ``info__`` entry) and scored as leaving that unit
unmonitored (:mod:`agents.transfer.aggregate`); the run goes on.

Metrics per strategy x condition x detector are those of the detector benchmark
(:func:`agents.evaluation.summarize`, ``accuracy_severity_ge_0.5``) over all units' episodes,
plus ``gap_closed = (acc - acc_nominal) / (acc_oracle - acc_nominal)`` (same detector; ``None``
when the oracle is less than 0.01 above nominal). ``commissioning_s`` is the median over
units of a strategy's :meth:`~agents.transfer.strategies.Strategy.commission` wall time (the
record itself is a 20 s recording on a real pump and is not counted); ``prepare_s`` the
one-off, unit-independent training (run only when some unit is not yet saved, so a run over
units that other processes computed, ``--unit-start``, only collects them).
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from agents.episodes import TRUTH_KEYS
from agents.evaluation import predict_episodes
from agents.sweep import env_code_fingerprint
from agents.transfer.aggregate import aggregate
from agents.transfer.strategies import STRATEGIES, DetectorSet, Strategy, UnitEnvFactory, check_strategies
from agents.transfer.twin import IDENTIFICATION_S, IDENTIFICATION_SIGNAL
from agents.transfer.worlds import (
    BLOCK_S,
    COMMISSION_BLOCKS,
    COMMISSION_POINT,
    Condition,
    IdentificationRecord,
    TransferContext,
    eval_sets,
    identification_seed,
    unit_file,
)
from amb_env._io import atomic_write_bytes, atomic_write_text


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _load_npz(path: Path) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 (any damage: truncated zip, missing key)
        print(f"warning: {path} cannot be read ({type(exc).__name__}: {exc}); recomputing it", flush=True)
        return None


def _records(ctx: TransferContext, strategies: list[Strategy], path: Path, unit_id: int) -> dict[str, Any]:
    """The unit's commissioning records the ``strategies`` need: ``features`` (the monitoring
    record's stacked features) and/or ``identification`` (:class:`IdentificationRecord`)."""
    kinds = {s.record for s in strategies if s.uses == "commissioning_record"}
    out: dict[str, Any] = {}
    if "features" in kinds:
        out["features"] = ctx.commissioning_record(str(path), unit_id, "runner")
    if "identification" in kinds:
        from agents.transfer.twin import identification_record

        out["identification"] = IdentificationRecord(identification_record(path, identification_seed(
            ctx.seed, unit_id)), path.parent / path.stem)
    return out


def _failure(exc: BaseException) -> str:
    """One line naming a strategy's failure on a unit (kept in the results, never raised)."""
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:500]


def _commission(ctx: TransferContext, s: Strategy, p: str, records: dict[str, Any]) -> DetectorSet:
    """``s.commission`` with what ``s`` may use of unit file ``p``; a failure becomes a detector set
    without detectors whose ``info['failed']`` names it (the unit is then unmonitored for ``s``:
    :mod:`agents.transfer.aggregate` scores it as calling every block healthy)."""
    factory: UnitEnvFactory | None = (lambda world: ctx.env(world, p, p)) if s.uses == "truth" else None
    rec = records[s.record] if s.uses == "commissioning_record" else None
    try:
        return s.commission(factory, rec, ctx)
    except Exception as exc:  # noqa: BLE001 (one unit's failure is a row of the results, not the end of the run)
        print(f"warning: strategy {s.name!r} failed on {Path(p).name}: {_failure(exc)}", flush=True)
        return DetectorSet({}, info={"failed": _failure(exc)})


def unit_results(ctx: TransferContext, strategies: list[Strategy], conds: list[Condition], unit_id: int,
                 episodes: int, out: Path) -> dict[str, np.ndarray]:
    """Predictions, truth and commissioning times of one unit for the conditions ``conds``
    (all with the same effects): ``pred__<cond>__<strategy>__<detector>`` (E, T),
    ``truth__<cond>__<key>`` (E, T), ``commissioning_s__<strategy>`` (), ``info__<cond>__<strategy>``
    (JSON text: the headline detector and what the commissioning found, or ``failed``: why the
    strategy produced no detector for this unit; evaluation episodes that cannot be rolled out on
    a strategy's bank fail that strategy the same way)."""
    path = unit_file(out, ctx.rig, unit_id, conds[0].effects)
    records = _records(ctx, strategies, path, unit_id)
    res: dict[str, np.ndarray] = {}
    sets: dict[str, DetectorSet] = {}
    p = str(path)
    for s in strategies:
        t0 = time.perf_counter()
        sets[s.name] = _commission(ctx, s, p, records)
        res[f"commissioning_s__{s.name}"] = np.asarray(time.perf_counter() - t0)
    for c in conds:
        models = list(dict.fromkeys(d.model for d in sets.values() if d.detectors))
        batches: dict[str | None, dict[str, np.ndarray]] = {}
        for m in models:
            try:
                batches.update(eval_sets(ctx, c.world, p, [m], episodes, f"unit {unit_id} {c.name}"))
            except Exception as exc:  # noqa: BLE001 (as in _commission)
                for d in sets.values():
                    if d.model == m and d.detectors:
                        d.info["failed"] = f"evaluation on its bank: {_failure(exc)}"
        if not batches:
            raise RuntimeError(f"unit {unit_id} {c.name}: no bank could roll out the evaluation episodes")
        for k in TRUTH_KEYS:
            res[f"truth__{c.name}__{k}"] = next(iter(batches.values()))[k]
        for name, dset in sets.items():
            res[f"info__{c.name}__{name}"] = np.asarray(dset.info_json())
            if dset.model not in batches or "failed" in dset.info:
                continue
            for det, agent in dset.detectors.items():
                res[f"pred__{c.name}__{name}__{det}"] = predict_episodes(agent, batches[dset.model])
    return res


def agent_key(path: str | Path) -> str:
    """Content key of a saved agent file (SHA-1 of its bytes, 12 hex digits): what a unit's saved
    diagnoses by that agent are tied to (:attr:`TransferContext.agent_keys`)."""
    return hashlib.sha1(Path(path).read_bytes()).hexdigest()[:12]


def check_agent_names(names: list[str]) -> None:
    """Refuse agent names that would clash with a fleet detector or break the result keys."""
    from agents.alarm_threshold import THRESHOLDED
    from agents.transfer.gated import GATED
    from agents.transfer.strategies import FLEET_DETECTORS

    taken = (*FLEET_DETECTORS, GATED, THRESHOLDED)
    for n in names:
        if not n or "__" in n or n in taken:
            raise ValueError(f"saved agent name {n!r}: must be non-empty, without '__', and not one of the "
                             f"fleet detectors {taken}; save the agent under another name")


def agent_results(ctx: TransferContext, folder: Path, out: Path, conds: list[Condition], unit_id: int,
                  episodes: int) -> dict[str, np.ndarray]:
    """Diagnoses ``pred__<cond>__fleet_randomized__<agent>`` of every saved agent on one unit.

    The agents act on the unit's evaluation episodes with the nominal bank (``fleet_randomized``'s
    features, the same set :func:`unit_results` rolls out, so it is resumed, not simulated again).
    An agent with a key (:attr:`TransferContext.agent_keys`) has its diagnoses saved as
    ``folder/agent_<name>_<key>_unit_<u>[_<effects>].npz`` and read back on a rerun."""
    res: dict[str, np.ndarray] = {}
    batches: dict[str, dict[str, np.ndarray]] = {}
    tag = "_".join(conds[0].effects)
    for name, agent in sorted(ctx.agents.items()):
        key = ctx.agent_keys.get(name)
        path = folder / f"agent_{name}_{key}_unit_{unit_id}{'_' + tag if tag else ''}.npz" if key else None
        got = _load_npz(path) if path is not None and path.exists() else None
        if got is None:
            p = str(unit_file(out, ctx.rig, unit_id, conds[0].effects))
            got = {}
            for c in conds:
                if c.name not in batches:
                    batches[c.name] = eval_sets(ctx, c.world, p, [None], episodes, f"unit {unit_id} {c.name}")[None]
                got[f"pred__{c.name}__fleet_randomized__{name}"] = predict_episodes(agent, batches[c.name])
            if path is not None:
                _save_npz(path, got)
        res.update(got)
    return res


def run_tag(config: dict[str, Any]) -> str:
    """Short hash of a run's configuration and the environment code (resume folder name)."""
    text = json.dumps([config, env_code_fingerprint()], sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _unit_job(job: tuple) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """One unit in a worker process: its results and the audit of the episode sets it rolled out."""
    ctx, strategies, conds, u, episodes, out = job
    ctx.audit = []
    return unit_results(ctx, strategies, conds, u, episodes, out), ctx.audit


def _computed(ctx: TransferContext, strategies: list[Strategy], jobs: list[tuple[Path, list[Condition], int]],
              episodes: int, out: Path, processes: int):
    """Yield ``(path, results)`` of every job ``(path, conditions, unit)``: in this process, or with
    ``processes > 1`` in a spawn pool, one unit per task (the prepared strategies are sent to the
    workers, so the one-off training is not repeated; each unit's computation is the same as in
    this process, and its roll-outs stay in the worker, ``ctx.sweep`` unchanged)."""
    if processes <= 1 or len(jobs) <= 1:
        for path, cs, u in jobs:
            yield path, unit_results(ctx, strategies, cs, u, episodes, out)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from amb_env.envs.process import exit_with_parent

    light = replace(ctx, audit=[], cache={})  # the fleet training set stays here
    with ProcessPoolExecutor(processes, mp_context=mp.get_context("spawn"), initializer=exit_with_parent) as pool:
        futures = [pool.submit(_unit_job, (light, strategies, cs, u, episodes, out)) for _, cs, u in jobs]
        for (path, _, _), fut in zip(jobs, futures, strict=True):
            res, audit = fut.result()
            ctx.audit.extend(audit)
            yield path, res


def run_transfer(ctx: TransferContext, strategy_names: tuple[str, ...], conds: list[Condition], unit_ids: list[int],
                 episodes: int, out_dir: str | Path, progress: bool = True, processes: int = 1) -> dict[str, Any]:
    """Run (or resume) the benchmark; returns the result (see the script for its keys).

    Parameters
    ----------
    ctx : TransferContext
    strategy_names : tuple of str
        Checked by :func:`~agents.transfer.strategies.check_strategies`.
    conds : list of Condition
    unit_ids : list of int
        Test-split unit ids.
    episodes : int
        Evaluation episodes per unit and condition.
    out_dir : path
    progress : bool
    processes : int
        Units computed in parallel worker processes (1: in this process); the results do not
        depend on it.
    """
    from tqdm import tqdm

    t0, cpu0 = time.perf_counter(), _cpu_s()
    names = check_strategies(strategy_names)
    check_agent_names(list(ctx.agents))
    out = Path(out_dir)
    config = {"rig": ctx.rig, "seed": ctx.seed, "base_env": ctx.base_env, "train": ctx.train_episodes,
              "fleet": [ctx.fleet_units, ctx.fleet_train_episodes], "strategies": names,
              "conditions": [(c.name, c.effects, c.world) for c in conds], "episodes": episodes}
    folder = out / "transfer" / run_tag(config)
    atomic_write_text(folder / "config.json", json.dumps(config, indent=1, default=str) + "\n")
    strategies = [STRATEGIES[n]() for n in names]
    prepare_s: dict[str, float] = {}
    groups: dict[tuple[str, ...], list[Condition]] = {}
    for c in conds:
        groups.setdefault(c.effects, []).append(c)
    per_unit: dict[int, dict[str, np.ndarray]] = {u: {} for u in unit_ids}
    jobs, saved = _pending(folder, groups, unit_ids)
    if jobs:  # the one-off training, only when some unit is not yet saved
        for strategy in strategies:
            t1 = time.perf_counter()
            strategy.prepare(ctx)
            prepare_s[strategy.name] = time.perf_counter() - t1
    bar = tqdm(total=len(jobs), desc="units x effects", disable=not progress, leave=False)
    for path, res in _computed(ctx, strategies, jobs, episodes, out, processes):
        _save_npz(path, res)
        saved[path] = (next(u for p, _, u in jobs if p == path), res)
        bar.update(1)
    bar.close()
    times: dict[str, list[float]] = {s: [] for s in names}
    for u, res in saved.values():
        per_unit[u].update(res)
        for s in names:
            times[s].append(float(res[f"commissioning_s__{s}"]))
    if ctx.agents and "fleet_randomized" in names:
        for cs in groups.values():
            for u in unit_ids:
                per_unit[u].update(agent_results(ctx, folder, out, cs, u, episodes))
    result = _result(ctx, names, conds, unit_ids, episodes, per_unit, prepare_s, times, t0, cpu0)
    result["agents"] = {n: ctx.agent_keys.get(n) for n in sorted(ctx.agents)}
    return result


def _pending(folder: Path, groups: dict[tuple[str, ...], list[Condition]], unit_ids: list[int]):
    """``(jobs, saved)``: the (path, conditions, unit) of every unit x effect group not yet saved in
    ``folder``, and ``{path: (unit, results)}`` of those that are."""
    jobs: list[tuple[Path, list[Condition], int]] = []
    saved: dict[Path, tuple[int, dict[str, np.ndarray]]] = {}
    for effects, cs in groups.items():
        for u in unit_ids:
            path = folder / f"unit_{u}{'_' + '_'.join(effects) if effects else ''}.npz"
            res = _load_npz(path) if path.exists() else None
            if res is None:
                jobs.append((path, cs, u))
            else:
                saved[path] = (u, res)
    return jobs, saved


def _cpu_s() -> float:
    """CPU time [s] of this process and its finished worker processes."""
    import resource

    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def _result(ctx: TransferContext, names: tuple[str, ...], conds: list[Condition], unit_ids: list[int], episodes: int,
            per_unit: dict[int, dict[str, np.ndarray]], prepare_s: dict[str, float], times: dict[str, list[float]],
            t0: float, cpu0: float) -> dict[str, Any]:
    """The run's result document (see ``scripts/benchmark_transfer.py``); ``times``: each strategy's
    commissioning wall times [s] over units x effect groups."""
    comm = {s: float(np.median(t)) for s, t in times.items()}
    found = {s: {c.name: {str(u): json.loads(str(per_unit[u][f"info__{c.name}__{s}"])) for u in unit_ids
                          if f"info__{c.name}__{s}" in per_unit[u]} for c in conds} for s in names}
    return {"rig": ctx.rig, "seed": ctx.seed, "episodes_per_unit": int(episodes), "units": list(unit_ids),
            "conditions": [c.name for c in conds], "strategies": aggregate(per_unit, names, conds),
            "commissioning_s": comm, "prepare_s": prepare_s, "commissioning": found,
            "commissioning_record": {"blocks": COMMISSION_BLOCKS, "duration_s": COMMISSION_BLOCKS * BLOCK_S,
                                     "operating_point": COMMISSION_POINT, "signal": "monitoring multisine",
                                     "identification": {"duration_s": IDENTIFICATION_S,
                                                        "signal": IDENTIFICATION_SIGNAL + " multisine"}},
            "train_episodes": ctx.train_episodes, "fleet_units": list(ctx.fleet_units),
            "fleet_train_episodes": ctx.fleet_train_episodes, "data_audit": ctx.audit,
            "wall_time_s": time.perf_counter() - t0, "cpu_time_s": _cpu_s() - cpu0}
