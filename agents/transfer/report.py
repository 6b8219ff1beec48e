"""Outputs of the transfer benchmark: JSON, CSV tables and plots, all written atomically."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from agents.report import TABLE_KEYS, _csv, _finite, _fmt, _save
from amb_env._io import atomic_write_text

ROW_KEYS = (*TABLE_KEYS, "gap_closed", "gap_closed_headline")


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The result as valid JSON values (a metric without samples becomes ``None``)."""
    return _finite(result)


def table_rows(result: dict[str, Any], detector: str | None = None) -> list[list[Any]]:
    """One row per strategy x condition x detector (only ``detector`` when given; ``"headline"``:
    each strategy's headline detector)."""
    rows: list[list[Any]] = [["strategy", "condition", "detector", *ROW_KEYS]]
    for s, conds in result["strategies"].items():
        for c, entry in conds.items():
            if detector in (None, "headline"):
                rows.append([s, c, f"headline ({entry['headline']})",
                             *(_fmt(entry["headline_metrics"].get(k)) for k in ROW_KEYS)])
            for d, m in entry["detectors"].items():
                if detector is None or d == detector:
                    rows.append([s, c, d, *(_fmt(m.get(k)) for k in ROW_KEYS)])
    return rows


def table_text(result: dict[str, Any]) -> str:
    """Plain-text table of each strategy's headline detector per condition (chosen before evaluation;
    gap closed and ratio to the oracle against the best nominal and oracle detectors, then against
    their headlines), the units a strategy failed on, and the commissioning cost."""
    keys = ("accuracy", "macro_f1", "false_alarm_rate", "missed_detection_rate", "accuracy_severity_ge_0.5",
            "gap_closed")
    head = ["strategy", "condition", "headline detector", "acc", "macroF1", "FA rate", "missed", "acc sev>=0.5",
            "gap closed", "x oracle", "gap (headlines)", "x oracle (headline)", "commission [s]"]
    rows = [head]
    for s, conds in result["strategies"].items():
        for c, entry in conds.items():
            m = entry["headline_metrics"]
            failed = entry.get("failed_units") or {}
            name = entry["headline"] + (f" [failed on units {', '.join(failed)}: unmonitored]" if failed else "")
            rows.append([s, c, name, *(_fmt(m.get(k)) for k in keys), _fmt(entry.get("ratio_to_oracle")),
                         _fmt(entry.get("gap_closed_headline")), _fmt(entry.get("ratio_to_oracle_headline")),
                         _fmt(result["commissioning_s"].get(s))])
    w = [max(len(str(r[i])) for r in rows) for i in range(len(head))]
    return "\n".join("  ".join(str(x).ljust(w[i]) for i, x in enumerate(r)) for r in rows)


def write_tables(result: dict[str, Any], out: Path) -> None:
    """``results.json``, ``results.csv`` (every detector) and ``per_unit.csv`` (accuracy and
    gap closed of every unit)."""
    atomic_write_text(out / "results.json", json.dumps(public(result), indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "results.csv", _csv(table_rows(result)))
    rows = [["strategy", "condition", "detector", "unit", "accuracy", "gap_closed"]]
    for s, conds in result["strategies"].items():
        for c, entry in conds.items():
            for d, m in entry["detectors"].items():
                rows += [[s, c, d, u, _fmt(v["accuracy"]), _fmt(v["gap_closed"])] for u, v in m["per_unit"].items()]
    atomic_write_text(out / "per_unit.csv", _csv(rows))


def _none_nan(v: float | None) -> float:
    return np.nan if v is None else float(v)


def write_plots(result: dict[str, Any], out: Path) -> None:
    """``accuracy_false_alarms.png`` (headline detector per strategy and condition) and
    ``gap_closed_per_unit.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    strategies = list(result["strategies"])
    conds = list(dict.fromkeys(c for s in strategies for c in result["strategies"][s]))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.8 / max(len(strategies), 1)
    for ax, key, label in ((axes[0], "accuracy", "block accuracy"), (axes[1], "false_alarm_rate",
                                                                        "false-alarm rate")):
        for i, s in enumerate(strategies):
            vals = [result["strategies"][s].get(c, {}).get(key) for c in conds]
            ax.bar(np.arange(len(conds)) + i * width, [np.nan if v is None else v for v in vals], width, label=s)
        ax.set_xticks(np.arange(len(conds)) + 0.4 - width / 2, conds, rotation=30, ha="right", fontsize=7)
        ax.set_ylabel(f"{label} (headline detector)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    _save(fig, out / "accuracy_false_alarms.png")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 4))
    for s in strategies:
        entry = result["strategies"][s].get("main") or next(iter(result["strategies"][s].values()))
        pu = entry["headline_metrics"]["per_unit"]
        line = ax.plot(list(pu), [_none_nan(v.get("gap_closed_headline")) for v in pu.values()], marker="o",
                       label=f"{s} (against the headlines)")
        ax.plot(list(pu), [_none_nan(v["gap_closed"]) for v in pu.values()], ls=":", marker=".",
                color=line[0].get_color(), alpha=0.6, label=f"{s} (against the best detectors)")
    ax.axhline(0.9, color="grey", ls=":", lw=1)
    ax.set_xlabel("test unit id")
    ax.set_ylabel("gap closed, main condition (headline detector)")
    ax.legend(fontsize=7)
    _save(fig, out / "gap_closed_per_unit.png")
    plt.close(fig)
