"""Model report of a rig: bending modes, reduction error, sensitivity, stability, fault FRFs.

``linear_range`` gives per fault state (s = 1, nominal point, default disturbances,
seed 0) the largest multisine amplitude [A] that keeps the coils and amplifiers in range
(:func:`amb_env.sim.linear_range.linear_range`).

Usage::

    python scripts/model_report.py --rig A [--json] [--geometry] [--plots DIR]

Without ``--json`` it prints a readable table. ``--plots DIR`` writes the Campbell
diagram, the Fig. 7-style process sensitivity of every fault state, and the sensitivity
functions with the ISO 14839-3 zone limits.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import main_guard, parser, precheck, writable_dir  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options (checked before the heavy imports below)."""
    ap = parser(__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rig", choices=["A", "B"], default="A")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--geometry", action="store_true", help="add the element and disk tables")
    ap.add_argument("--plots", type=writable_dir, help="directory for the plots")
    return ap.parse_args(argv)


if __name__ == "__main__":
    precheck(parse_args)

import numpy as np  # noqa: E402

from amb_env.channels import AXES, FAULT_STATES  # noqa: E402
from amb_env.model.analysis import (  # noqa: E402
    ISO_14839_ZONES,
    campbell,
    iso_zone,
    modes,
    process_sensitivity,
    sensitivity,
    stable_on_grid,
)
from amb_env.model.build import build_model, full_loop  # noqa: E402
from amb_env.model.fault_report import (  # noqa: E402
    fault_reduction_errors,
    loose_nut_unbalance_change,
    mode_shifts,
)
from amb_env.model.reduction import hinf_rel_error  # noqa: E402
from amb_env.model.rigs import rig  # noqa: E402
from amb_env.model.rotor import free_free_bending_hz  # noqa: E402
from amb_env.sim.linear_range import linear_range  # noqa: E402

F_BAND = np.geomspace(1.0, 1000.0, 200)
F_PLOT = np.geomspace(10.0, 3000.0, 500)


def fault_differences(name: str, f_hz: np.ndarray) -> dict[str, float]:
    """Largest relative process-sensitivity change of each fault vs reference, 100-1000 Hz."""
    sel = (f_hz >= 100) & (f_hz <= 1000)
    ref = process_sensitivity(full_loop(name), f_hz[sel])
    out = {}
    for st in FAULT_STATES[1:]:
        H = process_sensitivity(full_loop(name, st, 1.0), f_hz[sel])
        num = np.abs(np.diagonal(H - ref, axis1=1, axis2=2))
        den = np.abs(np.diagonal(ref, axis1=1, axis2=2))
        out[st] = float(np.max(num / den))
    return out


def unbalance_change(name: str, seed: int) -> dict:
    """:func:`~amb_env.model.fault_report.loose_nut_unbalance_change` with the residual
    unbalance (G2.5) and the fit shift's phase of disturbance run ``seed``."""
    from amb_env.sim.disturbances import DisturbanceConfig, DisturbanceGenerator
    from amb_env.sim.fit_shift import loose_fit_phase

    p = rig(name)
    f0 = complex(DisturbanceGenerator(p, p.nominal, DisturbanceConfig(), seed).coef1[0])
    return dict(seed=seed, **loose_nut_unbalance_change(name, f0, loose_fit_phase(seed)))


def report(name: str, geometry: bool) -> dict:
    p = rig(name)
    full = full_loop(name, ritz=False)
    red = build_model(name)
    err = hinf_rel_error((full.A, full.B, full.C, full.D), red, F_BAND)
    sens = sensitivity(full_loop(name), F_PLOT).max()
    stable, failures = stable_on_grid(name)
    out = {
        "rig": name,
        "free_free_bending_hz": free_free_bending_hz(p.elements, p.disks).tolist(),
        "paper_bending_hz": {"A": [285, 640, 1015], "B": [301, 759, 1223]}[name],
        "n_dof": 4 * p.n_nodes,
        "n_states_full": int(full.nstates),
        "n_states_ritz": int(full_loop(name).nstates),
        "n_states_reduced": red.n_states,
        "reduction_error": float(err),
        "sensitivity_peak": float(sens),
        "iso_14839_zone": iso_zone(float(sens)),
        "peak_force_n": float(min(p.bearing1.peak_force, p.bearing2.peak_force)),
        "table1_radial_force_n": p.radial_force_n,
        "ki_n_per_a": p.bearing1.ki,
        "ks_n_per_m": p.bearing1.ks,
        "stable_all_states": stable,
        "unstable": failures,
        "states": {st: modes(full_loop(name, st, 1.0)) for st in FAULT_STATES},
        "fault_frf_max_rel_difference_100_1000hz": fault_differences(name, F_PLOT),
        "seal_coefficients": asdict(p.seal.coefficients(p.head_m(p.nominal), p.nominal.speed_rpm)),
        # per state at s = 1, nominal point, default disturbances (seed 0): the largest multisine amplitude
        "linear_range": {st: linear_range(p, st, 1.0, "multisine") for st in FAULT_STATES},
        "actuator": asdict(p.actuator),
        "disturbance_lines_hz": disturbance_lines(p),
        # per fault at s = 1; modes paired by MAC (amb_env.model.fault_report)
        "mode_shifts_hz": {st: mode_shifts(name, st, 1.0) for st in FAULT_STATES[1:]},
        "loose_nut_unbalance_change": unbalance_change(name, seed=0),
        "fault_reduction_error": fault_reduction_errors(name),
    }
    if geometry:
        out["geometry"] = {
            "elements": [asdict(e) for e in p.elements],
            "disks": [asdict(d) for d in p.disks],
            "nodes": dict(p.nodes),
            "dof_order": "per node (x, y, phi_x, phi_y); node k has DOF 4k..4k+3",
        }
    return out


def disturbance_lines(p) -> dict:
    """The tonal lines at the nominal speed [Hz]: blade pass ``z n`` and the mains harmonics
    of the default disturbances (:mod:`amb_env.sim.tones`)."""
    from amb_env.constants import FS_HZ
    from amb_env.sim.disturbances import DisturbanceConfig
    from amb_env.sim.tones import blade_pass_hz, mains_hz

    return {"blade_pass": blade_pass_hz(p, p.nominal.speed_rpm), "blade_count": p.blade_count,
            "mains": mains_hz(DisturbanceConfig(), FS_HZ)}


def plots(name: str, outdir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir.mkdir(parents=True, exist_ok=True)
    written = []
    speeds = np.linspace(0, 3000, 13)
    camp = campbell(name, speeds)
    fig, ax = plt.subplots(figsize=(7, 5))
    for n, ms in zip(speeds, camp, strict=True):
        ax.plot([n] * len(ms), [m["f_hz"] for m in ms], "k.", ms=4)
    ax.plot(speeds, speeds / 60, "r--", label="1x")
    ax.set(xlabel="speed [rpm]", ylabel="closed-loop natural frequency [Hz]", title=f"Campbell diagram, rig {name}")
    ax.legend()
    written.append(_save(fig, outdir / f"campbell_rig{name}.png"))
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for st in FAULT_STATES:
        H = process_sensitivity(full_loop(name, st, 1.0), F_PLOT)[:, 0, 0]
        axes[0].loglog(F_PLOT, np.abs(H), label=st)
        axes[1].semilogx(F_PLOT, np.degrees(np.unwrap(np.angle(H))), label=st)
    axes[0].set(ylabel="|x_x1 / u_test_x1| [m/A]", title=f"Process sensitivity, rig {name}, s = 1 (cf. paper Fig. 7)")
    axes[1].set(xlabel="frequency [Hz]", ylabel="phase [deg]")
    axes[0].legend()
    axes[0].axvspan(100, 1000, color="0.9", zorder=0)
    written.append(_save(fig, outdir / f"process_sensitivity_rig{name}.png"))
    fig, ax = plt.subplots(figsize=(8, 4.5))
    S = sensitivity(full_loop(name), F_PLOT)
    for a, axis in enumerate(AXES):
        ax.semilogx(F_PLOT, S[:, a], label=axis)
    for zone, lim in ISO_14839_ZONES:
        ax.axhline(lim, ls="--", color="0.5")
        ax.text(F_PLOT[0], lim, f" zone {zone} limit", va="bottom", fontsize=8)
    ax.set(xlabel="frequency [Hz]", ylabel="|S| [-]", title=f"Output sensitivity, rig {name}")
    ax.legend()
    written.append(_save(fig, outdir / f"sensitivity_rig{name}.png"))
    return written


def _save(fig, path: Path) -> Path:
    from amb_env._io import atomic_savefig

    atomic_savefig(fig, path, "png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def print_table(r: dict) -> None:
    print(f"Rig {r['rig']}")
    print(f"  free-free bending [Hz]   {', '.join(f'{f:.1f}' for f in r['free_free_bending_hz'])}"
          f"  (paper {r['paper_bending_hz']})")
    print(f"  DOF / states full / Ritz / reduced  {r['n_dof']} / {r['n_states_full']} / {r['n_states_ritz']}"
          f" / {r['n_states_reduced']}")
    print(f"  reduction error (rel. Hinf, 1-1000 Hz)  {r['reduction_error']:.2e}")
    print(f"  sensitivity peak  {r['sensitivity_peak']:.2f}  (ISO 14839-3 zone {r['iso_14839_zone']})")
    print(f"  peak force  {r['peak_force_n']:.0f} N (Table 1: {r['table1_radial_force_n']:.0f} N)")
    print(f"  stable, all states, 0-3000 rpm: {r['stable_all_states']}")
    for st, ms in r["states"].items():
        print(f"  {st:10s} " + "  ".join(f"{m['f_hz']:.0f} Hz/{m['damping']:.3f}" for m in ms))
    for st, d in r["fault_frf_max_rel_difference_100_1000hz"].items():
        print(f"  max |dH|/|H| 100-1000 Hz, {st}: {d:.2f}")
    for st, lr in r["linear_range"].items():
        print(f"  linear up to a multisine of {lr['amplitude_a']:.2f} A, {st} (current {lr['current_limited_a']:.2f} A,"
              f" voltage {lr['voltage_limited_a']:.2f} A)")
    for st, err in r["fault_reduction_error"].items():
        shifts = [m["shift_rel"] for m in r["mode_shifts_hz"][st] if m["shift_rel"] is not None]
        print(f"  {st:10s} reduction error {err:.2e}, largest mode shift below 1.2 kHz "
              f"{100 * max(shifts, key=abs):+.1f} %")
    u = r["loose_nut_unbalance_change"]
    for key in ("s=0.5", "s=1"):
        print(f"  loose_nut 1x change at {key} (seed {u['seed']}): amplitude x {u[key]['amplitude_ratio']:.3f}, "
              f"phase {u[key]['phase_deg']:+.1f} deg")


@main_guard
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    r = report(args.rig, args.geometry)
    if args.plots:
        for path in plots(args.rig, args.plots):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        print(json.dumps(r))
    else:
        print_table(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
