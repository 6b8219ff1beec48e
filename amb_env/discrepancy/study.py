"""Blind study of the discrepancy workflow: hidden effects drawn by seed, named blind.

The study's nominal model is rig A with every removable catalog effect switched off
(:data:`STUDY_OFF`; the sensors stay at their as-built, non-collocated planes, since
collocated sensors destabilise the loop). A truth plant is the nominal plus hidden
effects drawn from their documented ranges. Records are simulated exactly as
``scripts/make_measurement.py`` does (:func:`amb_env.sim.rig_simulator.simulate_record`,
default disturbances: unbalance, hydraulic force, sensor noise, runout; multisine test
signal). The workflow is told only the nominal, never the hidden effects, and searches
the built-in catalog (:data:`CATALOG`).

Case kinds: ``single`` (one catalog effect, cycling through the catalog), ``none``,
``pair`` (two distinct catalog effects), ``outside`` (a housing mode on bearing plane 2,
registered as the user effect ``housing_mode_plane2`` and *not* in the searched catalog).

With tolerances (``tolerance_scale > 0``, issue 18) the truth is first a unit drawn from
the tolerance table (every row the study nominal has; :func:`truth_unit`), run at a random
speed and flow of the variant grid; the record's metadata holds the flow (the workflow
reads it), not the water temperature (the workflow calibrates it; the simulator runs at
the reference 20 degC). Each case reports the calibration against the truth:
``coverage`` (the 95 % interval holds the truth) and ``error_over_spread``
(``|estimate - truth| / prior sd``) of every identifiable parameter.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from amb_env.model.effects import BUILTIN, EFFECTS, Effect, apply_effects, register_effect
from amb_env.model.effects import without_effects as _without
from amb_env.model.rigs import RigParams, rig

CATALOG: tuple[str, ...] = tuple(e.name for e in BUILTIN)
STUDY_OFF: tuple[str, ...] = tuple(n for n in CATALOG if n != "sensor_noncollocation")
KINDS = ("single", "none", "pair", "outside")


def _plane2_apply(p: RigParams, v: dict[str, float]) -> RigParams:
    h = replace(p.housing, enabled=True, plane=2, f0_hz=v["f0_hz"], damping=v["damping"],
                modal_mass=1.0 / v["coupling"] ** 2, direction_deg=v["direction_deg"])
    return replace(p, housing=h)


def outside_effect() -> Effect:
    """The out-of-catalog perturbation (registered on first use)."""
    if "housing_mode_plane2" not in EFFECTS:
        src = EFFECTS["housing_mode"]
        register_effect(Effect(
            "housing_mode_plane2", "housing mode on bearing plane 2 (not in the catalog)",
            "resonance/anti-resonance on the plane-2 channels", src.parameters,
            _plane2_apply, src.remove_fn))
    return EFFECTS["housing_mode_plane2"]


def nominal(rig_name: str = "A") -> RigParams:
    """The study's nominal parameter set."""
    return _without(rig(rig_name), list(STUDY_OFF))


def draw_case(kind: str, index: int, seed: int, tolerance_scale: float = 0.0) -> dict:
    """Case ``index`` of ``kind``: hidden effect names, a record seed and (with tolerances)
    the operating point (deterministic)."""
    rng = np.random.default_rng([seed, KINDS.index(kind), index])
    op = {}
    if tolerance_scale > 0:
        from amb_env.model.variants import FLOW_GRID_REL, SPEED_GRID_RPM

        op = {"speed_rpm": float(rng.choice(SPEED_GRID_RPM)), "flow_rel": float(rng.choice(FLOW_GRID_REL)),
              "tolerance_scale": float(tolerance_scale)}
    if kind == "single":
        names = [CATALOG[index % len(CATALOG)]]
    elif kind == "none":
        names = []
    elif kind == "pair":
        names = [CATALOG[i] for i in sorted(rng.choice(len(CATALOG), 2, replace=False))]
    elif kind == "outside":
        names = [outside_effect().name]
    else:
        raise ValueError(f"kind = {kind!r}; allowed: {', '.join(KINDS)}")
    return {"kind": kind, "index": index, "effects": names,
            "seed": int(rng.integers(2**31 - 1)), **op}


def truth_unit(case: dict, base: RigParams) -> tuple[RigParams, dict[str, float]]:
    """The case's unit: ``base`` with a draw of its active tolerance rows (seeded by the case)."""
    from amb_env.discrepancy.calibrate import _active
    from amb_env.model.tolerances import apply_values, draw_values

    scale = float(case.get("tolerance_scale", 0.0))
    if scale <= 0:
        return base, {}
    values = draw_values(base.name, np.random.default_rng([case["seed"], 18]), scale)
    values = {k: v for k, v in values.items() if _active(k, base) or k == "controller.delay_samples"}
    return apply_values(base, values)[0], values


def calibration_scores(truth: dict[str, float], calibrated: list[dict]) -> dict:
    """Per identifiable parameter: interval covers the truth, ``|error| / prior sd``; and
    ``calibration``: ``{parameter: [truth, estimate, ci95 low, ci95 high, identifiable]}`` of
    every calibrated row with a truth (the per-parameter coverage table is made from it)."""
    cover, err, rows = {}, {}, {}
    for r in calibrated:
        name = r["parameter"]
        if name in truth and r["prior_spread"]:
            rows[name] = [truth[name], r["estimate"], *r["ci95"], bool(r["identifiable"])]
        if name in truth and r["identifiable"] and r["prior_spread"]:
            cover[name] = bool(r["ci95"][0] <= truth[name] <= r["ci95"][1])
            err[name] = abs(r["estimate"] - truth[name]) / r["prior_spread"]
    return {"coverage": cover, "error_over_spread": err, "calibration": rows}


def param_error(effect: str, true: dict[str, float], fit: dict[str, float]) -> float:
    """Mean relative parameter error [-]; directions relative to 180 deg, wrapped."""
    errs = []
    for k, v in true.items():
        if k not in fit:
            continue
        if k == "direction_deg":
            d = abs((fit[k] - v + 90.0) % 180.0 - 90.0)
            errs.append(d / 180.0)
        else:
            errs.append(abs(fit[k] - v) / max(abs(v), 1e-12))
    return float(np.mean(errs)) if errs else 0.0


def run_case(case: dict, duration_s: float = 20.0, signal_spec: str = "multisine") -> dict:
    """Simulate a case's record and run the workflow blind on it; summary dict.

    ``signal_spec``: ``"multisine"`` (monitoring) or ``"zippered"`` (identification)."""
    import time

    from amb_env.discrepancy.workflow import run_workflow
    from amb_env.sim.disturbances import DisturbanceConfig
    from amb_env.sim.rig_simulator import simulate_record
    from amb_env.sim.scenario import Scenario
    from amb_env.sim.signals import make_test_signal

    if case["kind"] == "outside":
        outside_effect()
    base = nominal()
    unit_params, unit_values = truth_unit(case, base)
    truth, applied = apply_effects(unit_params, case["effects"], np.random.default_rng(case["seed"]))
    signal = make_test_signal(signal_spec, seed=case["seed"] % 1000)
    flow = case["flow_rel"] * base.nominal.flow_m3h if "flow_rel" in case else None
    rec, _ = simulate_record(truth, Scenario((), speed_rpm=case.get("speed_rpm", 2500.0), flow_m3h=flow),
                             duration_s, signal, seed=case["seed"], disturbances=DisturbanceConfig(),
                             progress=False)
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_workflow(rec, "A", list(STUDY_OFF), candidates=list(CATALOG),
                       calibrate=case.get("calibrate", True))
    seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
    named = [e["name"] for e in res["named_effects"]]
    out = {**case, "truth": applied, "named": named, "seconds": seconds, "cpu_seconds": cpu_seconds,
           "named_effects": res["named_effects"], "unexplained": res["unexplained"],
           "gap_before": res["gap_before"], "gap_after": res["gap_after"],
           "gap_reduction": res["gap_reduction"], "residual_shape": res["residual_shape"],
           "gap_after_calibration": res["gap_after_calibration"], "n_evals": res["n_model_evaluations"],
           **calibration_scores(unit_values, res["calibrated"])}
    if case["kind"] == "single" and named and named[0] == applied[0]["name"]:
        out["param_error"] = param_error(named[0], applied[0]["parameters"],
                                         res["named_effects"][0]["parameters"])
    return out


def summarise(rows: list[dict]) -> dict:
    """Study metrics and the confusion matrix (true effect -> top-1 named, single draws)."""
    by = {k: [r for r in rows if r["kind"] == k] for k in KINDS}
    single = by["single"]
    conf: dict[str, dict[str, int]] = {}
    for r in single:
        named = r["named"][0] if r["named"] else "(none)"
        row = conf.setdefault(r["effects"][0], {})
        row[named] = row.get(named, 0) + 1
    frac = lambda xs: float(np.mean(xs)) if xs else math.nan  # noqa: E731
    med = lambda xs: float(np.median(xs)) if xs else math.nan  # noqa: E731
    return {
        "n": {k: len(v) for k, v in by.items()},
        "single_top1": frac([r["named"][:1] == r["effects"] for r in single]),
        "single_median_param_error": med([r.get("param_error", math.inf) for r in single]),
        "single_median_gap_reduction": med([r["gap_reduction"] for r in single]),
        "none_named_rate": frac([bool(r["named"]) for r in by["none"]]),
        "pair_both_named": frac([set(r["effects"]) <= set(r["named"]) for r in by["pair"]]),
        "outside_unexplained": frac([r["unexplained"] for r in by["outside"]]),
        "outside_unexplained_no_name": frac([r["unexplained"] and not r["named"] for r in by["outside"]]),
        "none_gap_after_le_1_5": frac([r["gap_after"] <= 1.5 for r in by["none"]]),
        "coverage_identifiable": frac([c for r in rows for c in r.get("coverage", {}).values()]),
        "median_error_over_spread": med([e for r in rows for e in r.get("error_over_spread", {}).values()]),
        "coverage_identifiable_none": frac([c for r in by["none"] for c in r.get("coverage", {}).values()]),
        "median_seconds": med([r["seconds"] for r in rows]),
        "max_seconds": max((r["seconds"] for r in rows), default=math.nan),
        "median_cpu_seconds": med([r["cpu_seconds"] for r in rows if "cpu_seconds" in r]),
        "max_cpu_seconds": max((r["cpu_seconds"] for r in rows if "cpu_seconds" in r), default=math.nan),
        "coverage_by_parameter": coverage_by_parameter(rows),
        "confusion": conf,
    }


def coverage_by_parameter(rows: list[dict]) -> dict[str, dict[str, float]]:
    """Per calibrated parameter, over the draws where it was identifiable: ``n``, ``covered``
    (the 95 % interval holds the truth), ``coverage`` and ``median_error_over_spread``."""
    out: dict[str, dict[str, float]] = {}
    names = sorted({k for r in rows for k in r.get("coverage", {})})
    for k in names:
        cov = [r["coverage"][k] for r in rows if k in r.get("coverage", {})]
        err = [r["error_over_spread"][k] for r in rows if k in r.get("error_over_spread", {})]
        out[k] = {"n": len(cov), "covered": int(sum(cov)), "coverage": float(np.mean(cov)),
                  "median_error_over_spread": float(np.median(err))}  # same keys as the coverage
    return out
