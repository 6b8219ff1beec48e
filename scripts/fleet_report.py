"""Fleet report of a rig: how much units and operating conditions move the response, vs the faults.

Usage::

    python scripts/fleet_report.py --rig A --units 50 --json [--plots DIR] [--tolerance-scale 1.0]

Prints one JSON object (``--json``) or a short table:

* ``tolerances``: the rig's tolerance table (:mod:`amb_env.model.tolerances`);
* ``fleet_frf_spread_db``: over 20..1000 Hz and the four diagonal axes, the median of the
  standard deviation over units ``1..N`` of the test signal -> displacement response
  ``20 log10 |H|`` [dB] (reference state, nominal operating point);
* ``fault_to_fleet_ratio``: per fault and severity (0.2, 0.5, 1.0), the median over
  frequency and diagonal axes of the fault-induced change ``|dB(fault) - dB(reference)|``
  of the nominal unit, divided by ``fleet_frf_spread_db`` (< 1: a fault moves the response
  less than the unit-to-unit scatter does);
* ``tolerance_sensitivity_db``: per model row of the table, the median |dB change| of the
  nominal response with that parameter alone one standard deviation up (which tolerances
  make the spread);
* ``operating_spread_db``: the same spread as the fleet's, for unit 0 over flow
  0.5..1.3 Q_n and water temperature 10..60 degC;
* ``first_order_check``: the fleet world's first-order operating-point models
  (:mod:`amb_env.model.op_sensitivity`), units 1-4 x 4 states x 3 speeds: pieces per
  variant after refinement, the share of the operating box built exactly, and against the
  unreduced loop at the box's corners and three inner points the largest error and the
  largest operating-point effect from the anchors, each relative to the peak test ->
  displacement response;
* ``new_unit_first_episode_s``: wall time to draw an uncached unit and build what its
  first episode needs in the fleet world (reference + one fault at one severity, at a
  corner of the operating box: the exact models and their first-order derivatives on the
  path to that point) with an empty temporary
  ``AMB_ENV_CACHE`` (``..._cpu_s``: its CPU time, which a loaded machine does not
  inflate); ``..._exact_s`` the exact models alone (direct assembly), ``..._interconnect_s``
  the same with the interconnect assembly and no cached controller, in the same run.

``--plots DIR`` writes ``fleet_band_rig{A,B}.png``: the fleet's 5..95 % band of the
reference response per axis, the nominal response and each fault (severity 1) on top.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import finite_float, int_range, main_guard, parser, precheck, writable_dir  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options (checked before the heavy imports below)."""
    ap = parser(__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rig", choices=["A", "B"], default="A")
    ap.add_argument("--units", type=int_range(1), default=50, help="fleet size: units 1..N (default 50)")
    ap.add_argument("--tolerance-scale", type=finite_float(0.0), default=1.0,
                    help="factor on every spread (0 = nominal, 1 = the table; default 1)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--plots", type=writable_dir, help="directory for the fleet-band plot")
    return ap.parse_args(argv)


if __name__ == "__main__":
    precheck(parse_args)

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from amb_env.channels import AXES, FAULT_STATES  # noqa: E402
from amb_env.model.build import build_model  # noqa: E402
from amb_env.model.fleet import unit  # noqa: E402
from amb_env.model.op_sensitivity import CHECK_F_HZ, first_order_error, variant_sensitivity  # noqa: E402
from amb_env.model.rigs import rig  # noqa: E402
from amb_env.model.tolerances import tolerance_table  # noqa: E402

F_HZ = np.geomspace(20.0, 1000.0, 120)
SEVERITIES = (0.2, 0.5, 1.0)
FLOWS_REL = (0.5, 0.7, 0.9, 1.1, 1.3)
TEMPERATURES_C = (10.0, 25.0, 40.0, 60.0)
FIRST_EPISODE = (("reference", 1.0), ("wear", 0.5))
#: The first episode's operating point (flow / nominal flow [-], temperature [degC]): a corner
#: of the operating box, where the refinement of the first-order models goes deepest.
FIRST_EPISODE_POINT = (0.5, 10.0)
TIMING_UNIT_BASE = 900_000  # unit ids used for the cold-build timing (never built by the report itself)


def response_db(params, state: str = "reference", severity: float = 1.0, **op) -> np.ndarray:
    """Diagonal test signal -> displacement response [dB re 1 m/A], shape (n_f, 4)."""
    m = build_model(params, state, severity, **op)
    H = m.frequency_response(F_HZ)[:, :4, :4]
    return 20 * np.log10(np.abs(np.diagonal(H, axis1=1, axis2=2)))


def spread_db(responses: np.ndarray) -> float:
    """Median over frequency and axes of the std over the first axis [dB]."""
    return float(np.median(np.std(responses, axis=0)))


def fleet_responses(name: str, n_units: int, scale: float) -> np.ndarray:
    """Reference responses of units ``1..n_units``, shape (n_units, n_f, 4)."""
    bar = tqdm(range(1, n_units + 1), desc=f"fleet {name}", unit="unit", file=sys.stderr, leave=False)
    return np.array([response_db(unit(name, i, scale).params) for i in bar])


def fault_ratios(name: str, spread: float) -> tuple[dict, dict]:
    """``{fault: {severity: ratio}}`` and the severity-1 responses of unit 0 (for the plots)."""
    ref = response_db(name)
    ratios: dict[str, dict[str, float]] = {}
    curves: dict[str, np.ndarray] = {}
    for st in FAULT_STATES[1:]:
        ratios[st] = {}
        for sev in SEVERITIES:
            resp = response_db(name, st, sev)
            ratios[st][str(sev)] = float(np.median(np.abs(resp - ref)) / spread)
            if sev == 1.0:
                curves[st] = resp
    return ratios, curves


def operating_responses(name: str) -> np.ndarray:
    """Unit 0's reference responses over the flow x temperature grid, shape (n_op, n_f, 4)."""
    q_n = rig(name).nominal.flow_m3h
    grid = [(q, t) for q in FLOWS_REL for t in TEMPERATURES_C]
    bar = tqdm(grid, desc=f"operating points {name}", unit="op", file=sys.stderr, leave=False)
    return np.array([response_db(name, flow_m3h=q * q_n, temperature_c=t) for q, t in bar])


#: Variants of the first-order check in the report: units x states (severity) x speeds [rpm].
CHECK_UNITS, CHECK_SPEEDS_RPM = (1, 2, 3, 4), (2000.0, 2500.0, 3000.0)
CHECK_STATES = (("reference", 1.0), ("dry_run", 0.5), ("wear", 1.0), ("loose_nut", 1.0))


#: Operating points of the report's check: the box's corners and three inside it.
CHECK_POINTS = ((0.5, 10.0), (0.5, 60.0), (1.3, 10.0), (1.3, 60.0), (0.7, 30.0), (1.0, 20.0), (1.2, 50.0))


def first_order_check(name: str) -> dict:
    """The fleet world's first-order models (:mod:`amb_env.model.op_sensitivity`) over
    :data:`CHECK_UNITS` x :data:`CHECK_STATES` x :data:`CHECK_SPEEDS_RPM`: the pieces the
    refinement needed, the share of the operating box built exactly, and at
    :data:`CHECK_POINTS` the largest error of the first-order models and of the operating
    point's effect from their anchors (each relative to the peak test -> displacement
    response)."""
    pieces, exact, err, eff = [], [], [0.0], [0.0]
    for uid in CHECK_UNITS:
        params = unit(name, uid).params
        for st, sev in CHECK_STATES:
            for speed in CHECK_SPEEDS_RPM:
                pw = variant_sensitivity(params, st, sev, speed)
                pieces.append(len(pw.pieces))
                exact.append(pw.exact_share)
                rows = [r for r in first_order_error(params, st, sev, speed, CHECK_F_HZ, CHECK_POINTS)
                        if not r["exact"]]
                err += [r["error"] for r in rows]
                eff += [r["effect"] for r in rows]
    return {"variants": len(pieces), "pieces_median": float(np.median(pieces)), "pieces_max": int(max(pieces)),
            "exact_share": float(np.mean(exact)), "max_error": max(err), "max_effect_from_anchor": max(eff)}


def one_sigma_value(t) -> float:
    """A row's value one standard deviation above nominal (discrete: the other value)."""
    if t.distribution == "normal":
        return t.nominal * (1 + t.spread)
    if t.distribution == "lognormal":
        return t.nominal * float(np.exp(t.spread))
    if t.distribution == "uniform":
        return t.nominal + (t.spread[1] - t.spread[0]) / np.sqrt(12)
    return float(next(v for v, _ in t.spread if v != t.nominal))


def tolerance_sensitivity(name: str) -> dict[str, float]:
    """Median |dB change| of the nominal response for each model row at +1 sigma, largest first."""
    from amb_env.model.tolerances import apply_values

    ref = response_db(name)
    rows = [t for t in tolerance_table(name) if not t.parameter.startswith("disturbance.")]
    out = {}
    for t in tqdm(rows, desc=f"one-at-a-time {name}", unit="row", file=sys.stderr, leave=False):
        params, _ = apply_values(rig(name), {t.parameter: one_sigma_value(t)})
        out[t.parameter] = float(np.median(np.abs(response_db(params) - ref)))
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _clear_memory_caches(controller: bool) -> None:
    from amb_env.model import build, op_sensitivity, plant
    from amb_env.model import controller as ctrl

    build._build_cached.cache_clear()
    op_sensitivity._variant_sensitivity.cache_clear()
    plant.ritz_basis.cache_clear()
    plant._first_bending_hz.cache_clear()
    plant._rotor_matrices.cache_clear()
    if controller:
        ctrl.controller_block.cache_clear()
        ctrl.delay_block.cache_clear()


def first_episode_s(name: str, unit_id: int, method: str) -> tuple[float, float]:
    """Wall and CPU time [s] to draw unit ``unit_id`` and build its first episode's models, cold
    (empty disk cache, empty model caches; the process has built the nominal model and loaded
    its numba kernels before, as an environment has)."""
    from amb_env.model.loop_frf import state_space_frf

    state_space_frf(np.eye(2) * 0.5, np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)), np.ones(1, complex))
    old = os.environ.get("AMB_ENV_CACHE")
    with tempfile.TemporaryDirectory(prefix="amb_fleet_cache_") as tmp:
        os.environ["AMB_ENV_CACHE"] = tmp
        _clear_memory_caches(controller=method == "interconnect")
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            params = unit(name, unit_id).params
            for state, sev in FIRST_EPISODE:
                if method == "first_order":  # the fleet world's path: exact model + its derivatives,
                    # the boxes on the path to the episode's operating point (FIRST_EPISODE_POINT)
                    variant_sensitivity(params, state, sev, params.nominal.speed_rpm).piece(*FIRST_EPISODE_POINT)
                else:
                    build_model(params, state, sev, method=method)
            return time.perf_counter() - t0, time.process_time() - c0
        finally:
            if old is None:
                os.environ.pop("AMB_ENV_CACHE", None)
            else:
                os.environ["AMB_ENV_CACHE"] = old


def plots(name: str, fleet: np.ndarray, nominal: np.ndarray, curves: dict, outdir: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from amb_env._io import atomic_write

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    lo, hi = np.percentile(fleet, [5, 95], axis=0)
    for a, ax in enumerate(axes.ravel()):
        ax.fill_between(F_HZ, lo[:, a], hi[:, a], color="0.8", label=f"fleet 5-95 % ({len(fleet)} units)")
        ax.semilogx(F_HZ, nominal[:, a], "k", lw=1.5, label="nominal, reference")
        for st, resp in curves.items():
            ax.semilogx(F_HZ, resp[:, a], lw=1, label=f"nominal, {st} s=1")
        ax.set(title=f"x_{AXES[a]} / u_test_{AXES[a]}", ylabel="|H| [dB re 1 m/A]")
    for ax in axes[1]:
        ax.set_xlabel("frequency [Hz]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Rig {name}: fleet spread of the process sensitivity vs the faults")
    path = outdir / f"fleet_band_rig{name}.png"
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=100, bbox_inches="tight", format="png"))
    plt.close(fig)
    return path


def report(name: str, n_units: int, scale: float, plot_dir: Path | None) -> dict:
    """The report's JSON object (see the module docstring)."""
    build_model(name)  # warm: imports and the nominal model, as in an environment
    timing = {m: first_episode_s(name, TIMING_UNIT_BASE + k, m)
              for k, m in enumerate(("interconnect", "direct", "first_order"))}
    fleet = fleet_responses(name, n_units, scale)
    spread = spread_db(fleet)
    ratios, curves = fault_ratios(name, spread)
    out = {
        "rig": name,
        "units": n_units,
        "tolerance_scale": scale,
        "band_hz": [float(F_HZ[0]), float(F_HZ[-1])],
        "tolerances": [t.as_dict() for t in tolerance_table(name)],
        "fleet_frf_spread_db": spread,
        "fleet_frf_spread_db_per_axis": dict(zip(AXES, np.median(np.std(fleet, axis=0), axis=0).tolist(),
                                                 strict=True)),
        "fault_to_fleet_ratio": ratios,
        "tolerance_sensitivity_db": tolerance_sensitivity(name),
        "operating_spread_db": spread_db(operating_responses(name)),
        "first_order_check": first_order_check(name),
        "operating_grid": {"flow_rel": list(FLOWS_REL), "temperature_c": list(TEMPERATURES_C)},
        "new_unit_first_episode_s": timing["first_order"][0],
        "new_unit_first_episode_cpu_s": timing["first_order"][1],
        "new_unit_first_episode_exact_s": timing["direct"][0],
        "new_unit_first_episode_exact_cpu_s": timing["direct"][1],
        "new_unit_first_episode_interconnect_s": timing["interconnect"][0],
        "new_unit_first_episode_interconnect_cpu_s": timing["interconnect"][1],
        "first_episode_models": [list(k) for k in FIRST_EPISODE],
    }
    if plot_dir is not None:
        out["plots"] = [str(plots(name, fleet, response_db(name), curves, plot_dir))]
    return out


@main_guard
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    r = report(args.rig, args.units, args.tolerance_scale, args.plots)
    if args.json:
        print(json.dumps(r))
        return 0
    print(f"Rig {r['rig']}, {r['units']} units, tolerance scale {r['tolerance_scale']}")
    print(f"  fleet FRF spread (median std, 20-1000 Hz)   {r['fleet_frf_spread_db']:.2f} dB")
    print(f"  operating spread (flow x temperature)       {r['operating_spread_db']:.2f} dB")
    for st, by_sev in r["fault_to_fleet_ratio"].items():
        print(f"  fault/fleet {st:10s} " + "  ".join(f"s={s}: {v:.2f}" for s, v in by_sev.items()))
    fo = r["first_order_check"]
    print(f"  first-order operating-point models: {fo['pieces_median']:.0f} piece(s) per variant (max "
          f"{fo['pieces_max']}), {100 * fo['exact_share']:.1f} % of the box exact, error <= {fo['max_error']:.1e} "
          f"of the peak")
    print(f"  new unit, first episode: {r['new_unit_first_episode_s']:.2f} s wall, "
          f"{r['new_unit_first_episode_cpu_s']:.2f} s CPU (exact models only "
          f"{r['new_unit_first_episode_exact_s']:.2f} s; interconnect path "
          f"{r['new_unit_first_episode_interconnect_s']:.2f} s, "
          f"{r['new_unit_first_episode_interconnect_cpu_s']:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
