"""Write the workflow report: JSON + Markdown + plots, every file written atomically.

Plots (PNG, if matplotlib is available):

``frf.png``
    Measured (with 95 % confidence band, +-1.96 sigma) against nominal, calibrated and
    final (calibrated + named effects) responses, magnitude per channel.
``zmap.png``
    |z| over channel x frequency: nominal, calibrated, final.
``gap.png``
    Normalised chi^2 before and after, per channel and overall.
``calibration.png``
    Each calibrated parameter's estimate and 95 % interval against its tolerance band,
    as a fraction of the band's half-width (grey: prior only).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from amb_env._io import atomic_savefig, atomic_write_text

#: The files of one workflow output set (the directory holds nothing else).
OUTPUT_FILES = ("augmented_model.json", "twin.json", "twin.npz", "report.json", "report.md", "frf.png", "zmap.png",
                "gap.png", "calibration.png")


def check_output_dir(out: str | Path) -> Path:
    """Check that ``out`` can receive a workflow output set, replacing it as a whole.

    ``out`` must be absent, an empty directory or a previous output set (only
    :data:`OUTPUT_FILES`), and not the working directory or one above it, since the set
    is swapped in whole (:func:`amb_env._io.atomic_directory`).

    Raises
    ------
    ValueError
        Naming the directory, what is wrong and the fix.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a directory; give a directory name")
    here = Path.cwd().resolve()
    if out.resolve() == here or out.resolve() in here.parents:
        raise ValueError(f"--out {out}: is the working directory or above it; the output set replaces "
                         "the whole directory, give a new one such as results/discrepancy")
    if out.is_dir():
        foreign = sorted(p.name for p in out.iterdir() if p.name not in OUTPUT_FILES)
        if foreign:
            raise ValueError(f"--out {out}: holds {foreign[0]!r}, which is not part of a discrepancy "
                             "output set (the set replaces the whole directory); give a new or empty "
                             "directory")
    return out


def public(result: dict) -> dict:
    """The JSON-serialisable part of a workflow result."""
    return {k: v for k, v in result.items() if not k.startswith("_")}


def _save(fig, path: Path) -> str:
    atomic_savefig(fig, path, "png", dpi=90)
    return path.name


def _finish(plt, fig, path: Path) -> str:
    """Lay out, save (atomically) and close a figure; returns its file name."""
    fig.tight_layout()
    name = _save(fig, path)
    plt.close(fig)
    return name


def _plot_frf(plt, out: Path, a: dict) -> str:
    obs = a["obs"]
    meas, nom, aug = obs.value, obs.predict(a["h0"]), obs.predict(a["h1"])
    n = min(len(obs.channels), 8)
    fig, axs = plt.subplots(2, 4, figsize=(14, 6), sharex=True)
    for c, ax in zip(range(n), axs.ravel(), strict=False):
        mag, band = np.abs(meas[:, c]), 1.96 * obs.sigma[:, c]
        ax.fill_between(obs.f_hz, np.maximum(mag - band, 1e-30), mag + band, alpha=0.3,
                        color="k", label="measured 95 %")
        ax.semilogy(obs.f_hz, mag, "k.", ms=3, label="measured")
        ax.semilogy(obs.f_hz, np.abs(nom[:, c]), "r-", lw=1, label="nominal")
        if a.get("hc") is not None:
            ax.semilogy(obs.f_hz, np.abs(obs.predict(a["hc"])[:, c]), "g-", lw=1, label="calibrated")
        ax.semilogy(obs.f_hz, np.abs(aug[:, c]), "b--", lw=1, label="final")
        ax.set_title(obs.channels[c], fontsize=9)
    axs[0, 0].legend(fontsize=7)
    for ax in axs[1]:
        ax.set_xlabel("frequency [Hz]")
    fig.suptitle(f"closed-loop responses ({obs.mode}; DFT units for 'response')")
    fig.tight_layout()
    name = _save(fig, out / "frf.png")
    plt.close(fig)
    return name


def _plot_zmap(plt, out: Path, a: dict) -> str:
    obs = a["obs"]
    panels = [("z0", "nominal"), *([("zc", "calibrated")] if a.get("zc") is not None else []), ("z1", "final")]
    fig, ax = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 3.8), sharey=True)
    im = None
    for axi, (key, title) in zip(ax, panels, strict=True):
        im = axi.imshow(np.abs(a[key]).T, aspect="auto", origin="lower", vmin=0, vmax=6,
                        extent=[obs.f_hz[0], obs.f_hz[-1], -0.5, len(obs.channels) - 0.5])
        axi.set_title(f"|z|, {title}")
        axi.set_xlabel("frequency [Hz]")
    ax[0].set_yticks(range(len(obs.channels)), obs.channels, fontsize=7)
    fig.colorbar(im, ax=ax, label="|z|")
    name = _save(fig, out / "zmap.png")
    plt.close(fig)
    return name


def _plot_gap(plt, out: Path, a: dict) -> str:
    obs = a["obs"]
    g0 = np.mean(np.abs(a["z0"]) ** 2, axis=0)
    g1 = np.mean(np.abs(a["z1"]) ** 2, axis=0)
    labels = [*obs.channels, "all"]
    g0, g1 = np.append(g0, np.mean(g0)), np.append(g1, np.mean(g1))
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(max(6, 0.5 * len(labels)), 3.5))
    ax.bar(x - 0.2, g0, 0.4, label="before (nominal)", color="r")
    ax.bar(x + 0.2, g1, 0.4, label="after (augmented)", color="b")
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.set_xticks(x, labels, rotation=60, fontsize=7)
    ax.set_ylabel("normalised chi^2")
    ax.legend(fontsize=8)
    return _finish(plt, fig, out / "gap.png")


def _plots(out: Path, result: dict) -> dict[str, str]:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return {}
    a = result["_arrays"]
    figs = {"frf": _plot_frf(plt, out, a), "zmap": _plot_zmap(plt, out, a), "gap": _plot_gap(plt, out, a)}
    if result.get("calibrated"):
        figs["calibration"] = _plot_calibration(plt, out, result["calibrated"])
    return figs


def _plot_calibration(plt, out: Path, rows: list[dict]) -> str:
    """Estimates and 95 % intervals relative to the tolerance band: -1 and 1 are its edges."""
    rows = [r for r in rows if r["prior_band"][1] > r["prior_band"][0]]
    fig, ax = plt.subplots(figsize=(7, 0.32 * len(rows) + 1.2))
    for k, r in enumerate(rows):
        lo, hi = r["prior_band"]
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        e, (c0, c1) = (r["estimate"] - mid) / half, ((v - mid) / half for v in r["ci95"])
        color = "C0" if r["identifiable"] else "0.6"
        ax.plot([c0, c1], [k, k], "-", color=color, lw=2)
        ax.plot(e, k, "o", color="C3" if r["outside_prior"] else color, ms=4)
    ax.axvspan(-1, 1, color="0.9", zorder=0, label="tolerance band")
    ax.set_yticks(range(len(rows)), [r["parameter"] for r in rows], fontsize=7)
    ax.set_xlabel("estimate and 95 % interval / band half-width (grey: prior only, red: outside)")
    ax.legend(fontsize=7)
    return _finish(plt, fig, out / "calibration.png")


def _markdown(doc: dict, figs: dict[str, str]) -> str:
    lines = ["# Model-measurement discrepancy report", "",
             f"- gap before: {doc['gap_before']:.3g}, after: {doc['gap_after']:.3g} "
             f"(reduction {doc['gap_reduction']:.3f}); about 1 = consistent with noise",
             f"- unexplained: {doc['unexplained']} (residual shape: {doc['residual_shape']})",
             f"- augmented model: `{doc.get('augmented_model')}`", "",
             "## Named effects", "",
             "| effect | parameter | value | 95 % CI | delta BIC |", "|---|---|---|---|---|"]
    for e in doc["named_effects"]:
        for k, v in e["parameters"].items():
            ci = e["ci95"].get(k, [v, v])
            lines.append(f"| {e['name']} | {k} | {v:.4g} | [{ci[0]:.4g}, {ci[1]:.4g}] | "
                         f"{e['delta_bic']:.1f} |")
    if not doc["named_effects"]:
        lines.append("| (none) | | | | |")
    if doc.get("calibrated"):
        lines += ["", f"## Calibration (gap after calibration {doc['gap_after_calibration']:.3g}; twin "
                  f"`{doc.get('twin_model')}`)", "",
                  "| parameter | nominal | estimate | 95 % CI | prior sd | identifiable |", "|---|---|---|---|---|---|"]
        for r in doc["calibrated"]:
            sd = "" if r["prior_spread"] is None else f"{r['prior_spread']:.3g}"
            flag = ("yes" if r["identifiable"] else "prior only") + (" (outside band)" if r["outside_prior"] else "")
            lines.append(f"| {r['parameter']} | {r['nominal']:.5g} | {r['estimate']:.5g} | "
                         f"[{r['ci95'][0]:.5g}, {r['ci95'][1]:.5g}] | {sd} | {flag} |")
    lines += ["", "## Disagreement bands (nominal, BH FDR 1 %)", "",
              "| channel | f_lo [Hz] | f_hi [Hz] | max abs z |", "|---|---|---|---|"]
    lines += [f"| {b['channel']} | {b['f_lo_hz']:.0f} | {b['f_hi_hz']:.0f} | "
              f"{b['max_abs_z']:.1f} |" for b in doc["disagreement"][:60]]
    if len(doc["disagreement"]) > 60:
        lines.append(f"| ... {len(doc['disagreement']) - 60} more | | | |")
    lines += ["", f"{len(doc.get('remaining_disagreement', []))} bands remain after.", ""]
    titles = {"frf": "responses", "zmap": "z-score map", "gap": "gap before/after",
              "calibration": "calibrated parameters"}
    lines += [f"![{titles[k]}]({v})" for k, v in figs.items()]
    return "\n".join(lines) + "\n"


def write_report(out: Path, result: dict) -> dict[str, str]:
    """Write ``report.json``, ``report.md`` and the plots into ``out``; returns the figures."""
    doc = public(result)
    figs = _plots(out, result)
    doc = {**doc, "figures": figs}
    atomic_write_text(out / "report.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    atomic_write_text(out / "report.md", _markdown(doc, figs))
    return figs
