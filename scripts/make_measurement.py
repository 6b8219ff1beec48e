"""Simulate one rig measurement record and write it with its ground-truth sidecar.

Usage::

    .venv/bin/python scripts/make_measurement.py --rig A --duration 5 --seed 1 \\
        --fault wear:0.6@2.0 --test-signal multisine --out run.npz

``--fault NAME:SEVERITY[@ONSET_S[+RAMP_S]]`` is repeatable (faults in sequence, each
replacing the previous one). ``--effect NAME[:k=v,...]`` (repeatable) adds hidden effects
to the truth plant through :func:`amb_env.model.effects.apply_effects`; they are recorded only
in the truth sidecar (``extra["effects"]``). The record's metadata names neither faults
nor effects. Progress and a summary go to stderr.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from amb_env.model.rigs import RIGS, RigParams, rig
from amb_env.records import truth_path_for, write_record, write_truth
from amb_env.sim.disturbances import DisturbanceConfig
from amb_env.sim.rig_simulator import simulate_record
from amb_env.sim.scenario import Scenario, parse_fault
from amb_env.sim.signals import DEFAULT_AMPLITUDE_A, make_test_signal


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rig", choices=RIGS, default="A")
    p.add_argument("--duration", type=float, default=2.0, help="record length [s]")
    p.add_argument("--seed", type=int, default=0, help="seed of disturbances, test signal, effects")
    p.add_argument("--speed-rpm", type=float, default=None, help="shaft speed [rpm] (1500..3000)")
    p.add_argument("--flow-m3h", type=float, default=None, help="flow [m^3/h] (default nominal)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME:SEVERITY[@ONSET_S]",
                   help="fault event, repeatable; NAME:SEV@ONSET+RAMP for incipient")
    p.add_argument("--test-signal", default="multisine", help="multisine | prbs | chirp | sine:F1,F2")
    p.add_argument("--amplitude-a", type=float, default=DEFAULT_AMPLITUDE_A,
                   help="test signal amplitude per axis [A]")
    p.add_argument("--no-disturbances", action="store_true", help="noise-free record")
    p.add_argument("--effect", action="append", default=[], metavar="NAME[:k=v,...]",
                   help="hidden effect on the truth plant, repeatable")
    p.add_argument("--out", required=True, type=Path, help="FILE.npz | FILE.mat | FILE.csv")
    p.add_argument("--truth-out", type=Path, default=None, help="default: <out>.truth.json")
    return p.parse_args(argv)


def _truth_plant(args: argparse.Namespace) -> tuple[RigParams, list[dict]]:
    """Rig parameters with the requested hidden effects, and their description."""
    params = rig(args.rig)
    if not args.effect:
        return params, []
    from amb_env.model.effects import apply_effects  # noqa: PLC0415 (optional module)

    rng = np.random.default_rng(np.random.SeedSequence([args.seed, 0xEFF]))
    return apply_effects(params, list(args.effect), rng)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = parse_args(argv)
    try:
        events = tuple(parse_fault(f) for f in args.fault)
        scenario = Scenario(tuple(sorted(events, key=lambda e: e.onset_s)),
                            speed_rpm=2500.0 if args.speed_rpm is None else args.speed_rpm,
                            flow_m3h=args.flow_m3h)
        signal = make_test_signal(args.test_signal, amplitude_a=args.amplitude_a, seed=args.seed)
        params, effects = _truth_plant(args)
        dist = DisturbanceConfig.none() if args.no_disturbances else DisturbanceConfig()
        record, truth = simulate_record(params, scenario, args.duration, signal, seed=args.seed,
                                        disturbances=dist)
    except ValueError as exc:
        print(f"make_measurement: error: {exc}", file=sys.stderr)
        return 2
    extra = dict(truth.extra, rig=args.rig, test_signal=args.test_signal, effects=effects)
    truth = type(truth)(truth.n_samples, truth.segments, extra)
    out = write_record(args.out, record)
    truth_out = write_truth(args.truth_out or truth_path_for(args.out), truth)
    print(f"wrote {out} ({record.n_samples} samples, {record.n_samples / record.fs:g} s, "
          f"rig {args.rig}, {record.speed_rpm:g} rpm) and truth {truth_out} "
          f"({len(truth.segments)} segments)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
