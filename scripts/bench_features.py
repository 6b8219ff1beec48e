"""Per-block feature cost for one run: Goertzel transfer factors and the 4-model bank.

Usage: ``python scripts/bench_features.py [--json] [--repeats R]``. Prints a JSON
object on stdout (only that with ``--json``); progress goes to stderr. Times are the
median over many repeats of one 500-sample block at fs = 10 kHz on a synthetic
12-state, 4-axis system (:mod:`detectors.synthetic`), and on the rig-A pipeline
(:func:`amb_env.envs.extractor.build_default_extractor`): Goertzel at the two significant
frequencies, and one :class:`detectors.synchronous.SynchronousBank` step with the four
identified models (the environment's feature path), for one run and for 64 runs (with
and without the least-squares removal of the speed harmonics).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import int_range, main_guard, parser, precheck  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options (checked before the heavy imports below)."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="only the JSON object on stdout")
    p.add_argument("--repeats", type=int_range(1, 10_000_000), default=2000)
    return p.parse_args(argv)


if __name__ == "__main__":
    precheck(parse_args)

import numpy as np  # noqa: E402

from detectors import (  # noqa: E402
    GoertzelBank,
    ModelBank,
    PeriodicBank,
    design_balancing_filter,
)
from detectors.goertzel import goertzel_reference  # noqa: E402
from detectors.synthetic import fault_family  # noqa: E402

N, FS = 500, 10_000.0


def _median_us(fn: Callable[[], object], repeats: int) -> float:
    fn()
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return float(np.median(t) * 1e6)


@main_guard
def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the JSON result; returns the exit status."""
    args = parse_args(argv)
    rng = np.random.default_rng(0)
    fam = fault_family()
    u, y = rng.standard_normal((N, 4)), rng.standard_normal((N, 4)) * 1e-6
    gb = GoertzelBank((240.0, 620.0), FS, N)
    fd = np.linspace(5.0, 2000.0, 800)
    W = design_balancing_filter(fam["reference"].frequency_response(fd), fd, FS)
    bank, bank_w = ModelBank(fam), ModelBank(fam, W)
    fast = PeriodicBank(fam, u, W)
    r = args.repeats
    print("timing Goertzel ...", file=sys.stderr)
    out = {
        "goertzel_us_per_block": _median_us(lambda: gb.transfer_factors(u, y), r),
        "python_goertzel_us_per_block": _median_us(
            lambda: [
                goertzel_reference(x[:, a], f, FS)
                for x in (u, y)
                for a in range(4)
                for f in gb.freqs
            ],
            max(r // 50, 20),
        ),
    }
    print("timing model bank ...", file=sys.stderr)

    def bank_block(b: ModelBank) -> object:
        b.step(u, y)
        return b.features()

    out["bank_us_per_block"] = _median_us(lambda: bank_block(bank), r)
    out["bank_balanced_us_per_block"] = _median_us(lambda: bank_block(bank_w), r)
    out["bank_periodic_balanced_us_per_block"] = _median_us(lambda: fast.features(y), r)
    print("timing real-rig pipeline (rig A) ...", file=sys.stderr)
    from amb_env.envs.extractor import build_default_extractor
    from amb_env.model.rigs import rig
    from detectors.synchronous import SynchronousBank

    ex = build_default_extractor(rig("A"))
    yb = rng.standard_normal((1, N, 4)) * 1e-6
    gbank = GoertzelBank(ex.freqs, FS, N)
    out["pipeline_goertzel_us_per_block"] = _median_us(
        lambda: gbank.transfer_factors(ex.u_period, yb[0]), r)
    sb = SynchronousBank(list(ex.models.values()), ex.balancing, ex.u_period, ex.freqs,
                         n_runs=1, n_avg=ex.config.n_avg)
    out["pipeline_bank_us_per_block"] = _median_us(lambda: sb.step(yb), r)
    # the environment's call: 64 runs per step, grid speeds 2000-3000 rpm; with the
    # harmonic least squares (default) and without (plain average, guard band)
    y64 = rng.standard_normal((64, N, 4)) * 1e-6
    sp64 = np.resize([2000.0, 2250.0, 2500.0, 2750.0, 3000.0], 64)
    for key, ls in (("pipeline_bank_64runs_us_per_step", True),
                    ("pipeline_bank_64runs_plain_us_per_step", False)):
        b64 = SynchronousBank(list(ex.models.values()), ex.balancing, ex.u_period, ex.freqs,
                              n_runs=64, n_avg=ex.config.n_avg, remove_harmonics=ls)
        b64.set_speed(np.arange(64), sp64)
        out[key] = _median_us(partial(b64.step, y64), max(r // 10, 50))
    out["ratio_bank_64runs_ls_to_plain"] = (out["pipeline_bank_64runs_us_per_step"]
                                            / out["pipeline_bank_64runs_plain_us_per_step"])
    out["ratio_python_to_goertzel"] = (
        out["python_goertzel_us_per_block"] / out["goertzel_us_per_block"]
    )
    out["ratio_bank_to_goertzel"] = out["bank_balanced_us_per_block"] / out["goertzel_us_per_block"]
    out["n_freqs"], out["n_channels"], out["n_models"] = 2, 8, 4
    out["goertzel_within_100us"] = float(out["pipeline_goertzel_us_per_block"] <= 100.0)
    out["bank_within_1ms"] = float(out["pipeline_bank_us_per_block"] <= 1000.0)
    print(json.dumps(out, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
