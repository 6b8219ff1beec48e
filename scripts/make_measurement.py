"""Simulate one rig measurement record and write it with its ground-truth sidecar.

Usage::

    .venv/bin/python scripts/make_measurement.py --rig A --duration 5 --seed 1 \\
        --fault wear:0.6@2.0 --test-signal multisine --out run.npz

``--fault NAME:SEVERITY[@ONSET_S[+RAMP_S]]`` is repeatable (faults in sequence, each
replacing the previous one). ``--effect NAME[:k=v,...]`` (repeatable) adds hidden effects
to the truth plant through :func:`amb_env.model.effects.apply_effects`; they are recorded only
in the truth sidecar (``extra["effects"]``). The record's metadata names neither faults
nor effects; it holds the actuator margins (``coil_current_margin``, ``voltage_margin``,
``actuator_in_range``, :mod:`amb_env.sim.limits`). A record that leaves the coil-current
or voltage range is written, marked ``actuator_in_range = false``, with a warning on
stderr. Progress and a summary go to stderr.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import (  # noqa: E402
    CliError,
    check,
    check_effects,
    file_with,
    finite_float,
    main_guard,
    parser,
    seed_int,
    spec_error,
    writable_file,
)

RECORD_SUFFIXES = (".npz", ".mat", ".csv")
SIGNAL_KINDS = ("multisine", "zippered", "prbs", "chirp", "sine")
FLOW_REL_RANGE = (0.5, 1.3)  # amb_env.model.variants.FLOW_GRID_REL (heavy to import)
MAX_DURATION_S = 600.0  # 6e6 samples of 12 channels: about 0.6 GB in memory


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--rig", choices=("A", "B"), default="A")
    p.add_argument("--duration", type=finite_float(0.0, MAX_DURATION_S, lo_open=True, unit="s"), default=2.0,
                   help=f"record length [s] (0 < d <= {MAX_DURATION_S:g})")
    p.add_argument("--seed", type=seed_int, default=0, help="seed of disturbances, test signal, effects")
    p.add_argument("--speed-rpm", type=finite_float(1500.0, 3000.0, unit="rpm"), default=None,
                   help="shaft speed [rpm] (1500..3000)")
    p.add_argument("--flow-m3h", type=finite_float(0.0, lo_open=True, unit="m^3/h"), default=None,
                   help="flow [m^3/h] (default nominal)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME:SEVERITY[@ONSET_S]",
                   help="fault event, repeatable; NAME:SEV@ONSET+RAMP for incipient")
    p.add_argument("--test-signal", default="multisine",
                   help="multisine | zippered (identification: disjoint lines per axis) | prbs | chirp | sine:F1,F2")
    p.add_argument("--amplitude-a", type=finite_float(0.0, 10.0, lo_open=True, unit="A"), default=None,
                   help="test signal amplitude per axis [A] (default amb_env.sim.signals.DEFAULT_AMPLITUDE_A)")
    p.add_argument("--no-disturbances", action="store_true", help="noise-free record")
    p.add_argument("--effect", action="append", default=[], metavar="NAME[:k=v,...]",
                   help="hidden effect on the truth plant, repeatable")
    p.add_argument("--out", required=True, type=file_with(RECORD_SUFFIXES), help="FILE.npz | FILE.mat | FILE.csv")
    p.add_argument("--truth-out", type=writable_file, default=None, help="default: <out>.truth.json")
    return p.parse_args(argv)


def _faults(args: argparse.Namespace) -> tuple:
    """The ``--fault`` events, each checked and with its onset inside the record."""
    from amb_env.sim.scenario import parse_fault

    events = []
    for spec in args.fault:
        try:
            e = parse_fault(spec)
        except ValueError as exc:
            raise spec_error("--fault", spec, exc) from None
        check(e.onset_s < args.duration, "--fault", spec,
              f"onset {e.onset_s:g} s is not inside the {args.duration:g} s record",
              f"give an onset below --duration {args.duration:g}")
        events.append(e)
    return tuple(sorted(events, key=lambda e: e.onset_s))


def validate(args: argparse.Namespace) -> tuple:
    """Check every option (no model built, nothing simulated); returns the fault events."""
    from amb_env.records import truth_path_for

    truth_out = args.truth_out or truth_path_for(args.out)
    check(Path(truth_out).resolve() != Path(args.out).resolve(), "--truth-out", truth_out,
          "is the record file itself", "give another name (default <out>.truth.json)")
    if args.flow_m3h is not None:
        from amb_env.model.rigs import rig

        q_n = rig(args.rig).nominal.flow_m3h
        lo, hi = FLOW_REL_RANGE
        check(lo * q_n - 1e-9 <= args.flow_m3h <= hi * q_n + 1e-9, "--flow-m3h", args.flow_m3h,
              f"out of rig {args.rig}'s range", f"give {lo * q_n:.4g}..{hi * q_n:.4g} m^3/h "
              f"({lo:g}..{hi:g} x the nominal {q_n:g} m^3/h; amb_env.model.variants.FLOW_GRID_REL)")
    events = _faults(args)
    check_effects(args.effect)
    kind = args.test_signal.partition(":")[0].strip().lower()
    check(kind in SIGNAL_KINDS, "--test-signal", args.test_signal, "unknown test signal",
          "give multisine, prbs, chirp or sine:F1[,F2] (F in Hz)")
    from amb_env.sim.signals import DEFAULT_AMPLITUDE_A, make_test_signal

    if args.amplitude_a is None:
        args.amplitude_a = DEFAULT_AMPLITUDE_A
    try:
        make_test_signal(args.test_signal, amplitude_a=args.amplitude_a, seed=args.seed)
    except ValueError as exc:
        raise CliError("--test-signal", args.test_signal, str(exc)) from None
    return events


def _truth_plant(args: argparse.Namespace) -> tuple:
    """Rig parameters with the requested hidden effects, and their description."""
    import numpy as np

    from amb_env.model.rigs import rig

    params = rig(args.rig)
    if not args.effect:
        return params, []
    from amb_env.model.effects import apply_effects

    rng = np.random.default_rng(np.random.SeedSequence([args.seed, 0xEFF]))
    return apply_effects(params, list(args.effect), rng)


@main_guard
def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = parse_args(argv)
    events = validate(args)
    from amb_env._io import atomic_write_many
    from amb_env.records import truth_path_for
    from amb_env.records.formats import record_writer
    from amb_env.records.truth import truth_text
    from amb_env.sim.disturbances import DisturbanceConfig
    from amb_env.sim.rig_simulator import simulate_record
    from amb_env.sim.scenario import Scenario
    from amb_env.sim.signals import make_test_signal

    try:
        scenario = Scenario(events, speed_rpm=2500.0 if args.speed_rpm is None else args.speed_rpm,
                            flow_m3h=args.flow_m3h)
        signal = make_test_signal(args.test_signal, amplitude_a=args.amplitude_a, seed=args.seed)
        params, effects = _truth_plant(args)
        dist = DisturbanceConfig.none() if args.no_disturbances else DisturbanceConfig()
        record, truth = simulate_record(params, scenario, args.duration, signal, seed=args.seed,
                                        disturbances=dist)
    except ValueError as exc:
        raise CliError("", "options", str(exc), "see --help") from None
    extra = dict(truth.extra, rig=args.rig, test_signal=args.test_signal, effects=effects)
    truth = type(truth)(truth.n_samples, truth.segments, extra)
    out, truth_out = args.out, args.truth_out or truth_path_for(args.out)
    text = truth_text(truth).encode("utf-8")
    # both files' data written before either is renamed: never a new record beside an old truth
    atomic_write_many({out: record_writer(out, record), truth_out: lambda fh: fh.write(text)})
    print(f"wrote {out} ({record.n_samples} samples, {record.n_samples / record.fs:g} s, "
          f"rig {args.rig}, {record.speed_rpm:g} rpm) and truth {truth_out} "
          f"({len(truth.segments)} segments)", file=sys.stderr)
    meta = record.metadata
    print(f"actuator margins: coil current {meta['coil_current_margin']:.3f}, voltage {meta['voltage_margin']:.3f}"
          + ("" if meta["actuator_in_range"] else " -- OUT OF THE LINEAR RANGE (metadata actuator_in_range = "
             "false): lower --amplitude-a"), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
