"""The transfer benchmark: every strategy x condition on held-out units of the test split.

For each unit (ids of the fleet's ``"test"`` split) and each group of conditions sharing
the unit's effects, the runner writes the unit file, rolls out its commissioning record,
and lets every strategy commission a detector set from what it may use
(:mod:`agents.transfer.strategies`); each detector then diagnoses the same evaluation
episodes of the unit (evaluation seeds, the same plant and scenario for every strategy; the
features come from the strategy's model: the nominal bank, or the oracle's bank on the
unit). Predictions of a finished unit are written atomically to
``out_dir/transfer/<run tag>/``, so an interrupted run resumes at the next unit; roll-outs
resume through :func:`agents.sweep.run_episodes`. Fitting and scoring run in this process,
so the results do not depend on the executor.

Metrics per strategy x condition x detector are those of the detector benchmark
(:func:`agents.evaluation.summarize`, ``accuracy_severity_ge_0.5``) over all units' episodes,
plus ``gap_closed = (acc - acc_nominal) / (acc_oracle - acc_nominal)`` (same detector; ``None``
when the oracle is less than 0.01 above nominal). ``commissioning_s`` is the median over
units of a strategy's :meth:`~agents.transfer.strategies.Strategy.commission` wall time (the
record itself is a 20 s recording on a real pump and is not counted); ``prepare_s`` the
one-off, unit-independent training.
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.episodes import TRUTH_KEYS
from agents.evaluation import accuracy_at_severity, predict_episodes, summarize
from agents.sweep import env_code_fingerprint
from agents.transfer.strategies import HEADLINE, STRATEGIES, Strategy, UnitEnvFactory, check_strategies
from agents.transfer.worlds import BLOCK_S, COMMISSION_BLOCKS, COMMISSION_POINT, Condition, TransferContext, unit_file
from amb_env._io import atomic_write_bytes, atomic_write_text

#: Minimum oracle - nominal accuracy for a gap closed to be defined.
MIN_GAP = 0.01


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


def unit_results(ctx: TransferContext, strategies: list[Strategy], conds: list[Condition], unit_id: int,
                 episodes: int, out: Path) -> dict[str, np.ndarray]:
    """Predictions, truth and commissioning times of one unit for the conditions ``conds``
    (all with the same effects): ``pred__<cond>__<strategy>__<detector>`` (E, T),
    ``truth__<cond>__<key>`` (E, T), ``commissioning_s__<strategy>`` ()."""
    path = unit_file(out, ctx.rig, unit_id, conds[0].effects)
    record = ctx.commissioning_record(str(path), unit_id, "runner")
    res: dict[str, np.ndarray] = {}
    batches: dict[tuple[str, str | None], dict[str, np.ndarray]] = {}
    p = str(path)
    for s in strategies:
        factory: UnitEnvFactory | None = (lambda world: ctx.env(world, p, p)) if s.uses == "truth" else None
        rec = record if s.uses == "commissioning_record" else None
        t0 = time.perf_counter()
        dset = s.commission(factory, rec, ctx)
        res[f"commissioning_s__{s.name}"] = np.asarray(time.perf_counter() - t0)
        for c in conds:
            key = (c.name, dset.model)
            if key not in batches:
                batches[key] = ctx.eval_set(c.world, str(path), dset.model, episodes,
                                            f"unit {unit_id} {c.name} ({'own' if dset.model else 'nominal'} bank)")
            batch = batches[key]
            for k in TRUTH_KEYS:
                t = res.setdefault(f"truth__{c.name}__{k}", batch[k])
                if not np.array_equal(t, batch[k], equal_nan=True):
                    raise RuntimeError(f"unit {unit_id}, {c.name}: the episodes of strategy {s.name!r} differ in "
                                       f"{k!r} from the others' (same seeds and plant expected)")
            for name, agent in dset.detectors.items():
                res[f"pred__{c.name}__{s.name}__{name}"] = predict_episodes(agent, batch)
    return res


def _metrics(pred: np.ndarray, batch: dict[str, np.ndarray]) -> dict[str, Any]:
    m = {k: v for k, v in summarize(pred, batch).items() if not k.startswith("_")}
    m["accuracy_severity_ge_0.5"] = accuracy_at_severity(pred, batch, 0.5)
    return m


def _gap(acc: float, nominal: float | None, oracle: float | None) -> float | None:
    if nominal is None or oracle is None or oracle - nominal < MIN_GAP:
        return None
    return (acc - nominal) / (oracle - nominal)


def aggregate(per_unit: dict[int, dict[str, np.ndarray]], strategies: tuple[str, ...],
              conds: list[Condition]) -> dict[str, Any]:
    """``strategies`` entry of the result: per strategy, condition: detectors' metrics and gap closed."""
    out: dict[str, Any] = {s: {} for s in strategies}
    units = sorted(per_unit)
    for c in conds:
        have = [u for u in units if f"truth__{c.name}__state" in per_unit[u]]
        if not have:
            continue
        batch = {k: np.concatenate([per_unit[u][f"truth__{c.name}__{k}"] for u in have]) for k in TRUTH_KEYS}
        acc: dict[tuple[str, str], float] = {}
        unit_acc: dict[tuple[str, str], list[float]] = {}
        for s in strategies:
            dets = sorted({k.split("__")[3] for k in per_unit[have[0]] if k.startswith(f"pred__{c.name}__{s}__")})
            entry: dict[str, Any] = {"detectors": {}}
            for d in dets:
                preds = [per_unit[u][f"pred__{c.name}__{s}__{d}"] for u in have]
                entry["detectors"][d] = _metrics(np.concatenate(preds), batch)
                acc[s, d] = entry["detectors"][d]["accuracy"]
                unit_acc[s, d] = [float(np.mean(p == per_unit[u][f"truth__{c.name}__state"]))
                                  for p, u in zip(preds, have, strict=True)]
            out[s][c.name] = entry
        for s in strategies:
            entry = out[s][c.name]
            for d, m in entry["detectors"].items():
                m["gap_closed"] = _gap(m["accuracy"], acc.get(("nominal", d)), acc.get(("oracle", d)))
                m["per_unit"] = {str(u): {"accuracy": a, "gap_closed": _gap(a, n, o)} for u, a, n, o in zip(
                    have, unit_acc[s, d], unit_acc.get(("nominal", d), [None] * len(have)),
                    unit_acc.get(("oracle", d), [None] * len(have)), strict=True)}
            best = max(entry["detectors"], key=lambda d: entry["detectors"][d]["accuracy"])
            head = HEADLINE if HEADLINE in entry["detectors"] else best
            entry.update(headline=head, best_detector=best, units=have,
                         **{k: entry["detectors"][head][k] for k in ("accuracy", "false_alarm_rate", "gap_closed")})
    return out


def run_tag(config: dict[str, Any]) -> str:
    """Short hash of a run's configuration and the environment code (resume folder name)."""
    text = json.dumps([config, env_code_fingerprint()], sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def run_transfer(ctx: TransferContext, strategy_names: tuple[str, ...], conds: list[Condition], unit_ids: list[int],
                 episodes: int, out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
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
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    names = check_strategies(strategy_names)
    out = Path(out_dir)
    config = {"rig": ctx.rig, "seed": ctx.seed, "base_env": ctx.base_env, "train": ctx.train_episodes,
              "fleet": [ctx.fleet_units, ctx.fleet_train_episodes], "strategies": names,
              "conditions": [(c.name, c.effects, c.world) for c in conds], "episodes": episodes}
    folder = out / "transfer" / run_tag(config)
    atomic_write_text(folder / "config.json", json.dumps(config, indent=1, default=str) + "\n")
    strategies = [STRATEGIES[n]() for n in names]
    prepare_s = {}
    for strategy in strategies:
        t1 = time.perf_counter()
        strategy.prepare(ctx)
        prepare_s[strategy.name] = time.perf_counter() - t1
    groups: dict[tuple[str, ...], list[Condition]] = {}
    for c in conds:
        groups.setdefault(c.effects, []).append(c)
    per_unit: dict[int, dict[str, np.ndarray]] = {u: {} for u in unit_ids}
    times: dict[str, list[float]] = {s: [] for s in names}
    bar = tqdm(total=len(unit_ids) * len(groups), desc="units x effects", disable=not progress, leave=False)
    for effects, cs in groups.items():
        for u in unit_ids:
            path = folder / f"unit_{u}{'_' + '_'.join(effects) if effects else ''}.npz"
            res = _load_npz(path) if path.exists() else None
            if res is None:
                res = unit_results(ctx, strategies, cs, u, episodes, out)
                _save_npz(path, res)
            per_unit[u].update(res)
            for s in names:
                times[s].append(float(res[f"commissioning_s__{s}"]))
            bar.update(1)
    bar.close()
    comm = {s: float(np.median(t)) for s, t in times.items()}
    return {"rig": ctx.rig, "seed": ctx.seed, "episodes_per_unit": int(episodes), "units": list(unit_ids),
            "conditions": [c.name for c in conds], "strategies": aggregate(per_unit, names, conds),
            "commissioning_s": comm, "prepare_s": prepare_s,
            "commissioning_record": {"blocks": COMMISSION_BLOCKS, "duration_s": COMMISSION_BLOCKS * BLOCK_S,
                                     "operating_point": COMMISSION_POINT, "signal": "monitoring multisine"},
            "train_episodes": ctx.train_episodes, "fleet_units": list(ctx.fleet_units),
            "fleet_train_episodes": ctx.fleet_train_episodes, "data_audit": ctx.audit,
            "wall_time_s": time.perf_counter() - t0}
