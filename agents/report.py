"""Benchmark outputs: JSON, CSV tables and plots, all written atomically."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from agents.episodes import FAULT_STATES
from amb_env._io import atomic_savefig, atomic_write_text

TABLE_KEYS = ("accuracy", "macro_f1", "false_alarm_rate", "missed_detection_rate",
              "detection_delay_median_blocks", "detection_delay_p95_blocks",
              "detection_delay_median_s", "detection_delay_p95_s", "accuracy_severity_ge_0.5")


def _finite(v: Any) -> Any:
    """``v`` with every non-finite float (a metric without samples) as ``None`` (JSON ``null``)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return type(v)(_finite(x) for x in v)
    if isinstance(v, float | np.floating) and not math.isfinite(v):
        return None
    return v


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The result without private (``_``-prefixed) metric entries, for JSON output.

    A metric that has no samples (``NaN``, e.g. the accuracy at severity >= 0.5 on a set
    without such episodes) becomes ``None``, so the JSON is valid (``allow_nan=False``).
    """
    dets = {n: {k: v for k, v in m.items() if not k.startswith("_")} for n, m in result["detectors"].items()}
    return _finite({**result, "detectors": dets})


def _csv(rows: list[list[Any]]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


def _fmt(v: Any) -> str:
    return "" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)


def table_text(result: dict[str, Any]) -> str:
    """Plain-text results table (one row per detector)."""
    head = ["detector", "acc", "macroF1", "FA rate", "missed", "delay med [blk]", "delay p95 [blk]",
            "acc sev>=0.5", "sev MAE s>=0.3", "sev 90% cover"]
    keys = ("accuracy", "macro_f1", "false_alarm_rate", "missed_detection_rate",
            "detection_delay_median_blocks", "detection_delay_p95_blocks", "accuracy_severity_ge_0.5")
    rows = [[n] + [_fmt(m.get(k)) for k in keys]
            + [_fmt(m.get("severity_mae", {}).get("s_ge_0.3")),
               _fmt(m.get("severity_interval_coverage", {}).get("all"))]
            for n, m in result["detectors"].items()]
    w = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    return "\n".join("  ".join(str(c).ljust(w[i]) for i, c in enumerate(r)) for r in [head, *rows])


def write_tables(result: dict[str, Any], out: Path) -> None:
    """``results.json``, ``results.csv`` and ``breakdown.csv`` (per fault, severity, speed)."""
    atomic_write_text(out / "results.json", json.dumps(public(result), indent=1, allow_nan=False) + "\n")
    rows = [["detector", *TABLE_KEYS]]
    rows += [[n, *(_fmt(m.get(k)) for k in TABLE_KEYS)] for n, m in result["detectors"].items()]
    atomic_write_text(out / "results.csv", _csv(rows))
    sub = ("episodes", "accuracy", "false_alarm_rate", "missed_detection_rate", "detection_delay_median_blocks")
    rows = [["detector", "group", "value", *sub]]
    for n, m in result["detectors"].items():
        for g in ("by_fault", "by_severity", "by_speed"):
            for val, mm in m[g].items():
                rows.append([n, g, val, *(_fmt(mm.get(k)) for k in sub)])
    atomic_write_text(out / "breakdown.csv", _csv(rows))


def _save(fig, path: Path) -> None:
    atomic_savefig(fig, path, "png", dpi=90)


def write_plots(result: dict[str, Any], out: Path) -> None:
    """``confusion.png``, ``accuracy_vs_severity.png``, ``delay_hist.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dets = result["detectors"]
    n = len(dets)
    cols = min(n, 4)
    fig, axes = plt.subplots(-(-n // cols), cols, figsize=(3.2 * cols, 3 * -(-n // cols)), squeeze=False)
    for ax, (name, m) in zip(axes.flat, dets.items(), strict=False):
        c = np.asarray(m["confusion"], float)
        ax.imshow(c / np.maximum(c.sum(1, keepdims=True), 1), vmin=0, vmax=1, cmap="Blues")
        ax.set_title(name, fontsize=8)
        ax.set_xticks(range(4), [s[:4] for s in FAULT_STATES], fontsize=6)
        ax.set_yticks(range(4), [s[:4] for s in FAULT_STATES], fontsize=6)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    _save(fig, out / "confusion.png")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, m in dets.items():
        bins = [b for b in m["by_severity"] if b != "none"]
        ax.plot(bins, [m["by_severity"][b]["accuracy"] for b in bins], marker="o", label=name)
    ax.set_xlabel("fault severity bin")
    ax.set_ylabel("block accuracy")
    ax.legend(fontsize=7)
    _save(fig, out / "accuracy_vs_severity.png")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, m in dets.items():
        d = m.get("_delays_blocks") or []
        if d:
            ax.hist(d, bins=(np.arange(0, max(d) + 2) - 0.5).tolist(), histtype="step", label=name)
    ax.set_xlabel("detection delay after onset [blocks]")
    ax.set_ylabel("episodes")
    ax.legend(fontsize=7)
    _save(fig, out / "delay_hist.png")
    plt.close(fig)
    with_sev = {n: m["_severity_points"] for n, m in dets.items() if "_severity_points" in m}
    if with_sev:
        severity_plot(with_sev, out / "severity_vs_true.png")


def severity_plot(points: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    """Estimated against true severity (median and 90 % interval per true level), one panel per detector."""
    import matplotlib.pyplot as plt

    n = len(points)
    fig, axes = plt.subplots(1, n, figsize=(2.6 * n, 3.0), squeeze=False, sharey=True)
    for ax, (name, p) in zip(axes.flat, points.items(), strict=True):
        for f, color in zip((1, 2, 3), ("C0", "C1", "C2"), strict=True):
            sel = np.asarray(p["fault"]) == f
            t, e = np.asarray(p["true"])[sel], np.asarray(p["estimate"])[sel]
            lv = np.unique(np.round(t, 2))
            if lv.size:
                med = [np.median(e[np.isclose(t, v)]) for v in lv]
                lo = [np.median(np.asarray(p["low"])[sel][np.isclose(t, v)]) for v in lv]
                hi = [np.median(np.asarray(p["high"])[sel][np.isclose(t, v)]) for v in lv]
                off = (f - 2) * 0.012
                ax.errorbar(lv + off, med, yerr=[np.subtract(med, lo), np.subtract(hi, med)], fmt="o", ms=3,
                            color=color, lw=0.8, label=FAULT_STATES[f])
        ax.plot([0, 1], [0, 1], "k:", lw=0.8)
        ax.set(title=name, xlabel="true severity", xlim=(0.1, 1.05), ylim=(0, 1.05))
    axes.flat[0].set_ylabel("estimated severity")
    fig.suptitle("settled, correctly diagnosed blocks: median estimate and median 90 % interval per true level",
                 fontsize=8)
    axes.flat[0].legend(fontsize=6)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
