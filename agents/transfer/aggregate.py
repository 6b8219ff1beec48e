"""Metrics of the transfer benchmark, pooled over units, and the gap closed.

Per strategy x condition x detector: the detector benchmark's metrics
(:func:`agents.evaluation.summarize`, ``accuracy_severity_ge_0.5``) over all units' episodes,
and ``gap_closed = (acc - acc_nominal) / (acc_oracle - acc_nominal)`` against the same
detector of ``nominal`` and ``oracle`` (``None`` when the oracle is less than :data:`MIN_GAP`
above nominal).

Per strategy x condition, the *headline*: on each unit, the detector the strategy chose before
evaluation (:mod:`agents.transfer.select`), pooled over units. Its ``gap_closed`` is measured
against the *best* detector of ``nominal`` and of ``oracle`` in that condition, picked after the
evaluation: the reference rows need no choice, and picking their best is the conservative
way round (a higher nominal and a higher oracle both lower the gap closed). Beside it,
``gap_closed_headline`` measures it against the *headlines* of ``nominal`` and ``oracle``: each
reference row's detector chosen by the same rule, before evaluation, under the same false-alarm
cap; ``ratio_to_oracle`` and ``ratio_to_oracle_headline`` are the accuracy ratios of the two
readings. A best-after-the-fact reference may be a detector the rule excludes for its false
alarms (``supervised`` of the oracle at 4-10 % on rig A), so the first reading compares a capped
choice with an uncapped one; the second compares like with like. Both are reported.

A strategy that failed on a unit (``failed`` in its ``info__`` entry, :mod:`agents.transfer.run`)
has no detector there: the unit is unmonitored, scored as calling every block healthy
(``reference``, so its faults are missed and it raises no false alarm), and the unit is listed
with the reason under ``failed_units``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from agents.episodes import TRUTH_KEYS
from agents.evaluation import accuracy_at_severity, summarize
from agents.transfer.select import choose
from agents.transfer.worlds import Condition

#: Minimum oracle - nominal accuracy for a gap closed to be defined.
MIN_GAP = 0.01


def metrics(pred: np.ndarray, batch: dict[str, np.ndarray]) -> dict[str, Any]:
    """The detector benchmark's metrics of diagnoses ``pred`` (E, T)."""
    m = {k: v for k, v in summarize(pred, batch).items() if not k.startswith("_")}
    m["accuracy_severity_ge_0.5"] = accuracy_at_severity(pred, batch, 0.5)
    return m


def gap(acc: float, nominal: float | None, oracle: float | None) -> float | None:
    """``(acc - nominal) / (oracle - nominal)``; ``None`` below :data:`MIN_GAP`."""
    if nominal is None or oracle is None or oracle - nominal < MIN_GAP:
        return None
    return (acc - nominal) / (oracle - nominal)


def headline_of(res: dict[str, np.ndarray], cond: str, strategy: str) -> str | None:
    """The detector ``strategy`` chose for a unit in condition ``cond``, if recorded: the rule
    (:func:`agents.transfer.select.choose`) re-applied to the saved held-out training scores
    (``holdout`` of its ``info__`` entry), else the saved ``headline``; so results saved under
    an earlier rule are re-scored under the current one without re-running them."""
    info = info_of(res, cond, strategy)
    if info.get("holdout"):
        return choose(info["holdout"])
    return info.get("headline")


def info_of(res: dict[str, np.ndarray], cond: str, strategy: str) -> dict[str, Any]:
    """The ``info__`` entry of ``strategy`` on a unit (``{}`` when not recorded)."""
    key = f"info__{cond}__{strategy}"
    return json.loads(str(res[key])) if key in res else {}


def _pred(res: dict[str, np.ndarray], key: str, truth: np.ndarray) -> np.ndarray:
    """The saved diagnoses ``key``, or every block ``reference`` (0) on a unit where they are missing."""
    return res[key] if key in res else np.zeros_like(truth)


def _unit_acc(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(np.mean(pred == truth))


def _condition(per_unit: dict[int, dict[str, np.ndarray]], strategies: tuple[str, ...], c: Condition,
               have: list[int]) -> dict[str, Any]:
    batch = {k: np.concatenate([per_unit[u][f"truth__{c.name}__{k}"] for u in have]) for k in TRUTH_KEYS}
    truth = {u: per_unit[u][f"truth__{c.name}__state"] for u in have}
    out: dict[str, Any] = {}
    acc: dict[tuple[str, str], float] = {}
    uacc: dict[tuple[str, str], list[float]] = {}
    for s in strategies:
        dets = sorted({k.split("__")[3] for u in have for k in per_unit[u] if k.startswith(f"pred__{c.name}__{s}__")})
        failed = {str(u): f for u in have if (f := info_of(per_unit[u], c.name, s).get("failed"))}
        entry: dict[str, Any] = {"detectors": {}, "units": have, "failed_units": failed}
        for d in dets:
            preds = [_pred(per_unit[u], f"pred__{c.name}__{s}__{d}", truth[u]) for u in have]
            entry["detectors"][d] = metrics(np.concatenate(preds), batch)
            acc[s, d] = entry["detectors"][d]["accuracy"]
            uacc[s, d] = [_unit_acc(p, truth[u]) for p, u in zip(preds, have, strict=True)]
        out[s] = entry
    best = {r: max((d for (s, d) in acc if s == r), key=lambda d: acc[r, d], default=None)
            for r in ("nominal", "oracle")}
    ref = {r: (acc[r, d], uacc[r, d]) if d is not None else (None, [None] * len(have)) for r, d in best.items()}
    for s in strategies:
        entry = out[s]
        for d, m in entry["detectors"].items():
            m["gap_closed"] = gap(m["accuracy"], acc.get(("nominal", d)), acc.get(("oracle", d)))
            m["per_unit"] = {str(u): {"accuracy": a, "gap_closed": gap(a, n, o)} for u, a, n, o in zip(
                have, uacc[s, d], uacc.get(("nominal", d), [None] * len(have)),
                uacc.get(("oracle", d), [None] * len(have)), strict=True)}
        entry["best_detector"] = max(entry["detectors"], key=lambda d: entry["detectors"][d]["accuracy"],
                                     default=None)
        chosen = {u: "unmonitored" if str(u) in entry["failed_units"] else headline_of(per_unit[u], c.name, s)
                  or entry["best_detector"] for u in have}
        preds = [_pred(per_unit[u], f"pred__{c.name}__{s}__{chosen[u]}", truth[u]) for u in have]
        head = metrics(np.concatenate(preds), batch)
        head["gap_closed"] = gap(head["accuracy"], ref["nominal"][0], ref["oracle"][0])
        head["per_unit"] = {str(u): {"detector": chosen[u], "accuracy": a, "gap_closed": gap(a, n, o)}
                            for u, a, n, o in zip(have, [_unit_acc(p, truth[u]) for p, u in zip(preds, have,
                                                                                                 strict=True)],
                                                  ref["nominal"][1], ref["oracle"][1], strict=True)}
        names = sorted({str(n) for n in chosen.values()})
        entry.update(headline=names[0] if len(names) == 1 else "per unit: " + ", ".join(names),
                     headline_metrics=head, reference_detectors=best,
                     **{k: head[k] for k in ("accuracy", "false_alarm_rate", "gap_closed")})
        entry["ratio_to_oracle"] = (head["accuracy"] / ref["oracle"][0]) if ref["oracle"][0] else None
    _headline_gaps(out)
    return out


def _headline_gaps(out: dict[str, Any]) -> None:
    """``gap_closed_headline`` and ``ratio_to_oracle_headline`` of every strategy's headline,
    against the headlines of ``nominal`` and ``oracle`` (module docstring), pooled and per unit."""
    heads = {r: out[r]["headline_metrics"] for r in ("nominal", "oracle") if r in out}
    if len(heads) < 2:
        return
    n_acc, o_acc = heads["nominal"]["accuracy"], heads["oracle"]["accuracy"]
    for entry in out.values():
        head = entry["headline_metrics"]
        entry["gap_closed_headline"] = head["gap_closed_headline"] = gap(head["accuracy"], n_acc, o_acc)
        entry["ratio_to_oracle_headline"] = head["accuracy"] / o_acc if o_acc else None
        for u, v in head["per_unit"].items():
            v["gap_closed_headline"] = gap(v["accuracy"], heads["nominal"]["per_unit"][u]["accuracy"],
                                           heads["oracle"]["per_unit"][u]["accuracy"])


def aggregate(per_unit: dict[int, dict[str, np.ndarray]], strategies: tuple[str, ...],
              conds: list[Condition]) -> dict[str, Any]:
    """``strategies`` entry of the result: per strategy, condition: every detector's metrics, the
    headline's, and the gap closed (module docstring)."""
    out: dict[str, Any] = {s: {} for s in strategies}
    units = sorted(per_unit)
    for c in conds:
        have = [u for u in units if f"truth__{c.name}__state" in per_unit[u]]
        if have:
            for s, entry in _condition(per_unit, strategies, c, have).items():
                out[s][c.name] = entry
    return out
