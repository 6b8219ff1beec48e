"""Reproduce the paper's detector claims on the simulated rig (Schaede et al., Figs. 7, 9, 10).

Usage: ``python scripts/reproduce_paper.py --rig A [--json] [--plots DIR] [--test-amplitude A]``. Prints one
JSON object on stdout (only that with ``--json``); progress goes to stderr. Seeded and
deterministic.

Models: one broadband identification experiment per state (seed 100 + i,
:func:`amb_env.envs.extractor.simulate_identification`). Classifiers: monitoring records of
seeds 0..23 (20 blocks, 40 at n_avg = 12; multisine of ``PAPER_AMPLITUDE_A`` of the rig or
``--test-amplitude``); evaluation on held-out seeds 100..102 (own
unbalance phase and noise). All
multi-model and Goertzel features go through :class:`detectors.synchronous.SynchronousBank`
(the environment's feature path), at ``n_avg`` = 4 (main keys, ``multimodel_window_blocks``)
and 12 (``_navg12``). The multi-model classifier works on the balanced residual power per
model (:meth:`detectors.pipeline.FeatureExtractor.mm_classifier_features`); the
``_logstd`` keys give it on the ``log`` std per model and axis for comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import finite_float, main_guard, parser, precheck, writable_dir  # noqa: E402

#: Monitoring test-signal amplitude per rig [A] (multisine, per axis). Rig B's rotor is
#: heavier: its test response per ampere is 40 % smaller (median |H_aa| 2.8 against 4.7 um/A
#: over 20-1000 Hz), and at 0.25 A no pair of Goertzel tones separates reference and wear
#: in a 4-block average (docs/paper_reproduction.md); 0.5 A restores rig A's level and stays
#: well inside rig B's linear range (1.82 A in its worst state, model_report ``linear_range``).
PAPER_AMPLITUDE_A = {"A": 0.25, "B": 0.5}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options (checked before the heavy imports below)."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--rig", default="A", choices=("A", "B"))
    p.add_argument("--json", action="store_true", help="only the JSON object on stdout")
    p.add_argument("--plots", type=writable_dir, default=None, help="directory for the figures")
    p.add_argument("--test-amplitude", type=finite_float(0.0, 1.5, lo_open=True, unit="A"), default=None,
                   help="monitoring multisine amplitude per axis [A] (default: the rig's PAPER_AMPLITUDE_A)")
    return p.parse_args(argv)


if __name__ == "__main__":
    precheck(parse_args)

import numpy as np  # noqa: E402

from amb_env._io import atomic_savefig  # noqa: E402
from amb_env.envs.extractor import (  # noqa: E402
    known_modes,
    pipeline_config,
    simulate_identification,
    simulate_monitoring,
    simulate_runs,
)
from amb_env.model.build import build_model  # noqa: E402
from amb_env.model.rigs import rig as get_rig  # noqa: E402
from amb_env.sim.disturbances import DisturbanceConfig  # noqa: E402
from amb_env.sim.scenario import FaultEvent, Scenario  # noqa: E402
from amb_env.sim.signals import make_test_signal  # noqa: E402
from detectors import (  # noqa: E402
    LmsConfig,
    goertzel_hold_trace,
    lms_transfer_trace,
    separation,
    settling_samples,
)
from detectors.identification import n4sid_identify  # noqa: E402
from detectors.pipeline import STATES, FeatureExtractor, PipelineConfig  # noqa: E402

N = 500
TRAIN_SEEDS, TEST_SEEDS = tuple(range(24)), (100, 101, 102)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def switching_run(rig, schedule, seed: int, disturbances=None, spec: str = "multisine",
                  amplitude_a: float = 0.25):
    """One run through ``schedule`` [(state, n_blocks), ...]; returns u, x, state per block.

    ``spec`` is the test signal (:func:`amb_env.sim.signals.make_test_signal`) of
    ``amplitude_a`` [A].
    """
    events, t = [], 0.0
    for state, nb in schedule:
        if t > 0 or state != "reference":
            events.append(FaultEvent(state, 1.0, t))
        t += nb * N / 1e4
    ts = make_test_signal(spec, amplitude_a=amplitude_a, seed=0)
    n = N * sum(b for _, b in schedule)
    u, x = simulate_runs(rig, ts, [Scenario(events=tuple(events))], [seed], n, disturbances)
    labels = [s for s, nb in schedule for _ in range(nb)]
    return u[0], x[0], labels


def accuracy(ex: FeatureExtractor, test, n_avg: int) -> tuple[float, float, float]:
    """Block accuracy of both classifiers (unknown/ambiguous count as wrong), and of the
    multi-model one with overlaps resolved by the smallest Mahalanobis distance."""
    clf = ex.mm_classifier
    if clf is None:
        raise ValueError("accuracy: the extractor has no multi-model classifier; fit it first")
    res = dataclasses.replace(clf, cfg=dataclasses.replace(clf.cfg, resolve_ambiguous=True))
    hit_mm = hit_tf = hit_res = tot = 0
    for s, recs in test.items():
        for u, y in recs:
            mm, tf = ex.block_features(u, y, n_avg=n_avg)
            p_mm, p_tf = ex.classify(mm, tf)
            hit_mm += int(np.sum(np.array(p_mm) == s))
            hit_res += int(np.sum(np.array(res.predict(ex.mm_classifier_features(mm))) == s))
            hit_tf += int(np.sum(np.array(p_tf) == s))
            tot += len(mm)
    return hit_mm / tot, hit_tf / tot, hit_res / tot


def fit_at(rig, models, sev: float, n_avg: int, cfg0: PipelineConfig, amplitude_a: float = 0.25):
    """Classifiers at severity ``sev`` and ``n_avg`` (models given), on monitoring records
    with a multisine of ``amplitude_a`` [A]; held-out accuracy.

    Returns the extractor, the test records, the accuracies of :func:`accuracy` and the
    multi-model accuracy with the classifier on the ``log`` std per model and axis
    (``mm_features="log"``, the design before the residual-power features).
    """
    cfg = PipelineConfig(**{**cfg0.__dict__, "n_avg": n_avg})
    train = simulate_monitoring(rig, severity=sev, n_blocks=20 if n_avg <= 4 else 40,
                                seeds=TRAIN_SEEDS, amplitude_a=amplitude_a)
    ex = FeatureExtractor.fit({}, train, cfg, models=models)
    test = simulate_monitoring(rig, severity=sev, n_blocks=40, seeds=TEST_SEEDS, amplitude_a=amplitude_a)
    ex_log = FeatureExtractor.fit({}, train, dataclasses.replace(cfg, mm_features="log"),
                                  models=models)
    return ex, test, accuracy(ex, test, n_avg), accuracy(ex_log, test, n_avg)[0]


def snr_db(rig, amplitude_a: float = 0.25) -> tuple[float, np.ndarray, np.ndarray]:
    """Test-response power over disturbance power at the sensors [dB], multisine of
    ``amplitude_a`` [A].

    Returns the broadband value and, per DFT bin of one block (axis x1), the ratio of the
    test-response power to the disturbance power: ``(snr, f, snr_per_bin)``.
    """
    u, y, _ = switching_run(rig, [("reference", 40)], seed=1, amplitude_a=amplitude_a)
    _, y0, _ = switching_run(rig, [("reference", 40)], seed=1, disturbances=DisturbanceConfig.none(),
                             amplitude_a=amplitude_a)
    sl = slice(4 * N, None)
    total = float(10 * np.log10(np.mean(y0[sl] ** 2) / np.mean((y[sl] - y0[sl]) ** 2)))
    yb0, nb = y0[sl, 0].reshape(-1, N), (y[sl, 0] - y0[sl, 0]).reshape(-1, N)
    s = np.mean(np.abs(np.fft.rfft(yb0, axis=1)) ** 2, axis=0)
    n = np.mean(np.abs(np.fft.rfft(nb, axis=1)) ** 2, axis=0)
    return total, np.fft.rfftfreq(N, 1e-4), 10 * np.log10(s / n)


def fig10_candidates(rig, n: int = 4) -> list[tuple[str, float, int]]:
    """(state, tone [Hz], axis) for Fig. 10: the largest |ΔH_aa| against the reference.

    Grid tones 160–1000 Hz (away from the speed harmonics); the absolute change in m/A
    counts, since the disturbances at the sensors are about the same for all tones:
    tones next to a mode that the fault moves (rig A: the 636/641 Hz pair, loose nut).
    """
    tones = np.arange(160.0, 1001.0, 20.0)
    Href = build_model(rig, "reference", 1.0).frequency_response(tones)[:, :4, :4]
    best: dict[tuple[str, float], tuple[float, int]] = {}
    for st in STATES[1:]:
        H = build_model(rig, st, 1.0).frequency_response(tones)[:, :4, :4]
        d = np.abs(np.diagonal(H - Href, axis1=1, axis2=2))  # (n_f, 4)
        for i, f in enumerate(tones):
            a = int(np.argmax(d[i]))
            best[(st, float(f))] = (float(d[i, a]), a)
    top = sorted(best, key=lambda k: -best[k][0])[:n]
    return [(st, f, best[(st, f)][1]) for st, f in top]


def lms_vs_goertzel(rig, state: str, f: float, ax: int, n_seeds: int = 16,
                    mu: float = 0.005) -> dict:
    """Sudden change reference → ``state`` at a block boundary (paper Fig. 10).

    Test signal: one sine at ``f`` (0.25 A; a 50-tone multisine leaves 30–60 %
    block-to-block noise per tone, see the note). ``n_seeds`` runs (own unbalance phase
    and noise); the settling times are those of the ensemble mean, which is what
    "settling" of a noisy estimator means (its mean error); the noise ratio is pooled over
    the runs' steady states (blocks 20.. after the change).
    """
    sched = [("reference", 20), (state, 60)]
    c = 20 * N
    events = (FaultEvent(state, 1.0, c / 1e4),)
    ts = make_test_signal(f"sine:{f:g}", amplitude_a=0.25, seed=0)
    seeds = list(range(200, 200 + n_seeds))
    n = N * sum(b for _, b in sched)
    u, y = simulate_runs(rig, ts, [Scenario(events=events)] * n_seeds, seeds, n)
    g = np.stack([goertzel_hold_trace(u[i], y[i], f)[:, ax] for i in range(n_seeds)])
    lms = np.stack([lms_transfer_trace(u[i], y[i], LmsConfig(f, mu=mu))[:, ax]
                    for i in range(n_seeds)])
    gb = g[:, c + N - 1 :: N][:, :-1]  # one estimate per block after the change
    final = complex(np.mean(gb[:, 20:]))
    before = complex(np.mean(g[:, 5 * N - 1 : c : N]))
    gm, lm = g.mean(axis=0), lms.mean(axis=0)
    tail = slice(c + 20 * N, None)
    lms_sd = np.sqrt(np.mean(np.abs(lms[:, tail] - lms[:, tail].mean(axis=1, keepdims=True)) ** 2))
    g_sd = np.sqrt(np.mean(np.abs(gb[:, 20:] - gb[:, 20:].mean(axis=1, keepdims=True)) ** 2))
    first = int(np.flatnonzero(np.isfinite(gm[c:]) & (np.arange(len(gm) - c) >= N - 1))[0] + 1)
    g_set = settling_samples(np.where(np.arange(len(gm) - c) >= N - 1, gm[c:], np.nan), final)
    return {
        "goertzel_first_estimate_samples": first,
        "goertzel_settling_samples": g_set,
        "goertzel_first_block_rel_error": float(abs(gb[:, 0].mean() - final) / abs(final)),
        "lms_settling_samples": settling_samples(lm[c:], final),
        "lms_to_goertzel_std_ratio": float(lms_sd / g_sd),
        "goertzel_block_noise_rel": float(g_sd / abs(final)),
        "fig10_change_rel": float(abs(final - before) / abs(before)),
        "fig10_state": state, "fig10_frequency_hz": f, "fig10_axis": ax,
        "fig10_n_seeds": n_seeds, "lms_mu": mu,
        "_traces": (g[0], lms[0], gm, lm, c, final),
    }


def plots(outdir: Path, ex: FeatureExtractor, rig, fig9, fig10, f: float) -> None:
    """Figs. 7, 9 and 10 as PNG files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir.mkdir(parents=True, exist_ok=True)
    fr = np.linspace(10, 1200, 1200)
    fig, ax = plt.subplots(figsize=(7, 4))
    for s, col in (("reference", "C0"), ("loose_nut", "C1")):
        ax.semilogy(fr, np.abs(ex.models[s].frequency_response(fr)[:, 0, 0]) * 1e6, col,
                    label=f"{s} identified")
        ax.semilogy(fr, np.abs(build_model(rig, s, 1.0).frequency_response(fr)[:, 0, 0]) * 1e6,
                    col + ":", label=f"{s} true")
    for fk in ex.freqs:
        ax.axvline(fk, color="k", ls="--", lw=0.8)
    ax.set(xlabel="f [Hz]", ylabel="|x1/u1| [µm/A]", title="Fig. 7 analogue")
    ax.legend(fontsize=8)
    atomic_savefig(fig, outdir / "fig7_frf.png", "png", dpi=90)
    mm, labels = fig9
    fig, ax = plt.subplots(figsize=(8, 4))
    per_model = mm.reshape(len(mm), -1, 4).mean(axis=2)
    for i, s in enumerate(ex.states):
        ax.plot(np.exp(per_model[:, i]) * 1e6, label=f"model {s}")
    for b in range(1, len(labels)):
        if labels[b] != labels[b - 1]:
            ax.axvline(b, color="k", lw=0.8)
            ax.text(b, ax.get_ylim()[1], labels[b], fontsize=8, va="top")
    ax.set(xlabel="block (after averaging start)", ylabel="balanced residual std [µm]",
           title="Fig. 9: symptom run (SynchronousBank, n_avg = 4, balancing filter)")
    ax.legend()
    atomic_savefig(fig, outdir / "fig9_multimodel.png", "png", dpi=80)
    g, lms, gm, lm, c, final = fig10
    k = np.arange(len(g)) - c
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(k, np.abs(lms) * 1e6, "C0", lw=0.5, alpha=0.5, label="LMS, one run")
    ax.plot(k, np.abs(g) * 1e6, "C1", lw=0.8, alpha=0.6, label="Goertzel, one run")
    ax.plot(k, np.abs(lm) * 1e6, "C0", lw=1.8, label="LMS, mean of runs")
    ax.plot(k, np.abs(gm) * 1e6, "C1", lw=1.8, label="Goertzel (500-sample blocks), mean")
    ax.axhline(abs(final) * 1e6, color="k", ls=":")
    ax.axvline(0, color="k", lw=0.8)
    win = (k > -2000) & (k < 5000)
    ax.set_ylim(0, 1.3 * np.nanmax(np.abs(np.r_[g[win], lms[win]])) * 1e6)
    ax.set(xlim=(-2000, 5000), xlabel="samples after change",
           ylabel=f"|T({f:.0f} Hz)| [µm/A]", title="Fig. 10: Goertzel vs LMS after a sudden change")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, outdir / "fig10_goertzel_lms.png", "png", dpi=100)


def frf_errors(ex: FeatureExtractor, rig) -> tuple[dict, dict]:
    """Relative H∞ error 20–1000 Hz, and worst per-tone relative error, per state."""
    fe = np.linspace(20, 1000, 981)
    tones = np.arange(20, 1001, 20.0)
    hinf, tone = {}, {}
    for s, m in ex.models.items():
        Ht = build_model(rig, s, 1.0).frequency_response(fe)[:, :4, :4]
        e = np.linalg.norm(m.frequency_response(fe) - Ht, 2, axis=(1, 2))
        hinf[s] = float(e.max() / np.linalg.norm(Ht, 2, axis=(1, 2)).max())
        Ht = build_model(rig, s, 1.0).frequency_response(tones)[:, :4, :4]
        e = np.linalg.norm(m.frequency_response(tones) - Ht, 2, axis=(1, 2))
        tone[s] = float(np.max(e / np.linalg.norm(Ht, 2, axis=(1, 2))))
    return hinf, tone


def n4sid_crosscheck(rig, ident, models, km) -> dict:
    """Independent N4SID (order 40, 20 block rows, first 4000 decimated samples) per state.

    Returns the worst relative pole error against the true modes below 1 kHz, the worst
    relative N4SID–SIPCA pole difference, and the N4SID H∞ error 20–1000 Hz per state.
    """
    fe = np.linspace(20, 1000, 491)
    err, diff, hinf = [], [], {}
    for s, (u, y) in ident.items():
        m4 = n4sid_identify(u, y, 1e4, 2500.0, 40, block_rows=20, n_samples=4000)
        f4, _ = m4.poles_hz()
        fi, _ = models[s].poles_hz()
        for ft in km[s]:
            a, b = f4[np.argmin(np.abs(f4 - ft))], fi[np.argmin(np.abs(fi - ft))]
            err.append(abs(a - ft) / ft)
            diff.append(abs(a - b) / ft)
        Ht = build_model(rig, s, 1.0).frequency_response(fe)[:, :4, :4]
        e = np.linalg.norm(m4.frequency_response(fe) - Ht, 2, axis=(1, 2))
        hinf[s] = float(e.max() / np.linalg.norm(Ht, 2, axis=(1, 2)).max())
    return {"n4sid_pole_error": float(max(err)), "n4sid_vs_sipca_pole_diff": float(max(diff)),
            "n4sid_frf_hinf_rel_error": hinf}


def run(args: argparse.Namespace) -> dict:
    """Run everything; the JSON result."""
    t0 = time.perf_counter()
    rig = get_rig(args.rig)
    cfg = pipeline_config(rig)  # blade-pass order and mains lines removed with the speed harmonics
    amp = PAPER_AMPLITUDE_A[args.rig] if args.test_amplitude is None else args.test_amplitude
    out: dict = {"rig": args.rig, "test_amplitude_a": amp}
    _log("identification experiments ...")
    ident = simulate_identification(rig)
    ex0 = FeatureExtractor.fit(ident, simulate_monitoring(rig, n_blocks=20, seeds=TRAIN_SEEDS, amplitude_a=amp),
                               cfg)
    models = ex0.models
    hinf, tone = frf_errors(ex0, rig)
    out["identified_frf_hinf_rel_error"] = hinf
    out["identified_frf_worst_tone_rel_error"] = tone
    km = known_modes(rig)
    errs = []
    for s, m in models.items():
        fn, _ = m.poles_hz()
        errs += [float(np.min(np.abs(fn - ft)) / ft) for ft in km[s]]
    out["sysid_pole_error"] = max(errs)
    _log("N4SID cross-check ...")
    out.update(n4sid_crosscheck(rig, ident, models, km))
    for sev, tag in ((1.0, ""), (0.25, "_s025")):
        for n_avg in (4, 12):
            _log(f"classifiers: severity {sev}, n_avg {n_avg} ...")
            ex, test, (a_mm, a_tf, a_res), a_log = fit_at(rig, models, sev, n_avg, cfg, amp)
            sfx = tag + ("" if n_avg == 4 else "_navg12")
            out[f"multimodel_block_accuracy{sfx}"] = a_mm
            out[f"multimodel_block_accuracy_logstd{sfx}"] = a_log
            out[f"multimodel_block_accuracy_resolved{sfx}"] = a_res
            out[f"goertzel_block_accuracy{sfx}"] = a_tf
            if not sfx:
                out["multimodel_window_blocks"] = n_avg
            if sev == 1.0 and n_avg == 4:
                ex1, test1 = ex, test
    ex = ex1
    out["significant_frequencies_hz"] = list(ex.freqs)
    _log("balancing filter separation ...")
    feats = {s: np.concatenate([ex.block_features(u, y)[0] for u, y in r]) for s, r in test1.items()}
    feats_nf = {s: np.concatenate([ex.block_features(u, y, balancing=None)[0] for u, y in r])
                for s, r in test1.items()}
    # on the classifier's input (residual power per model), and on the log std per axis
    sw, sn = (separation({s: ex.mm_classifier_features(v) for s, v in f.items()})
              for f in (feats, feats_nf))
    out["balancing_separation_with"] = sw.worst
    out["balancing_separation_without"] = sn.worst
    out["balancing_separation_gain"] = sw.worst / sn.worst
    out["balancing_worst_pair"] = [list(sw.worst_pair), list(sn.worst_pair)]
    out["balancing_separation_gain_logstd"] = separation(feats).worst / separation(feats_nf).worst
    _log("Goertzel vs LMS ...")
    total, fb, snr_bin = snr_db(rig, amp)
    out["snr_db_at_significant_x1_per_block"] = {
        f"{f:g}": float(np.interp(f, fb, snr_bin)) for f in ex.freqs}
    out["snr_db"] = total
    runs = [lms_vs_goertzel(rig, *cand) for cand in fig10_candidates(rig)]
    # LMS mean settles inside the record, Goertzel settled soonest, then the smallest
    # first-block (transient) error
    lg = min(runs, key=lambda d: (d["lms_settling_samples"] > 20 * N,
                                  d["goertzel_settling_samples"],
                                  d["goertzel_first_block_rel_error"]))
    fig10 = lg.pop("_traces")
    fl = lg["fig10_frequency_hz"]
    out.update(lg)
    if args.plots is not None:
        _log("plots ...")
        u, y, labels = switching_run(rig, [(s, 40) for s in STATES], seed=3, amplitude_a=amp)
        mm, _ = ex.block_features(u, y, skip=0)
        plots(args.plots, ex, rig, (mm, labels[ex.config.n_avg - 1 :]), fig10, fl)
    out["runtime_s"] = time.perf_counter() - t0
    return out


@main_guard
def main(argv: list[str] | None = None) -> int:
    """Entry point: run everything and print the JSON result; returns the exit status."""
    args = parse_args(argv)
    out = run(args)
    print(json.dumps(out, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
