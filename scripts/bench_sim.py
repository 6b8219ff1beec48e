"""Benchmark :class:`amb_env.sim.simulator.BlockSimulator` against dlsim and forced_response.

Usage::

    .venv/bin/python scripts/bench_sim.py [--json] [--model A|B|random]

All ratios are measured in the same process on the same model and input. Progress goes
to stderr; with ``--json`` stdout carries exactly one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import main_guard, parser, precheck  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options (checked before the heavy imports below)."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="only one JSON object on stdout")
    p.add_argument("--model", default="A", choices=("A", "B", "random"), help="A | B | random")
    return p.parse_args(argv)


if __name__ == "__main__":
    precheck(parse_args)

import numpy as np  # noqa: E402
import scipy.signal  # noqa: E402

from amb_env.model.modal import DiscreteModalModel  # noqa: E402
from amb_env.sim.simulator import BlockSimulator  # noqa: E402
from amb_env.testing import random_modal_model, simulate_dlsim  # noqa: E402

BLOCK = 500
N_SAMPLES = 50_000
N_BATCH = 64
REPEATS = 7


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _load_model(name: str) -> DiscreteModalModel:
    """Model to benchmark: a rig's reference closed loop (``A``, ``B``) or ``random``.

    ``random`` is a random 44-state system (22 pairs), the size of the paper's reduced model.
    """
    if name == "random":
        _log("model: random_modal_model(seed 0, 22 pairs, 10 in, 8 out)")
        return random_modal_model(np.random.default_rng(0), n_pairs=22, n_real=0)
    from amb_env.model.build import build_model  # noqa: PLC0415

    _log(f"model: rig {name}, reference state, nominal point, via amb_env.model.build.build_model")
    return build_model(name)


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn()`` [s] over ``repeats`` calls."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _run_blocks(sim: BlockSimulator, u: np.ndarray) -> np.ndarray:
    """Reset ``sim`` and push ``u`` (runs, N, n_in) through it block by block."""
    sim.reset()
    return np.concatenate(
        [sim.step(u[:, k : k + BLOCK]) for k in range(0, u.shape[1], BLOCK)], axis=1
    )


def _blas_gflops(n: int = 1000, repeats: int = 5) -> float:
    """Best measured complex matmul (zgemm) rate [GFLOP/s], ``8 n^3`` flops per product.

    The best of ``repeats`` (not the median) since it estimates an upper bound.
    """
    rng = np.random.default_rng(1)
    a = rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))
    a @ a
    return 8.0 * n**3 / min(_median_time(lambda: a @ a, 1) for _ in range(repeats)) / 1e9


def _blas_info() -> dict[str, Any]:
    """BLAS library, core type and threads (threadpoolctl), plus the 1-thread zgemm rate."""
    try:
        from threadpoolctl import threadpool_info, threadpool_limits  # noqa: PLC0415
    except ImportError:
        return {}
    blas = [i for i in threadpool_info() if i.get("user_api") == "blas"][:1]
    info: dict[str, Any] = {k: blas[0].get(k) for k in ("internal_api", "architecture", "num_threads")}
    with threadpool_limits(1, user_api="blas"):
        info["gflops_1thread"] = _blas_gflops()
    return info


def _flops_per_sample(model: DiscreteModalModel) -> int:
    """Floating-point operations per sample and run as executed (split real layout)."""
    n, n_in, n_out = model.lam.size, model.Bm.shape[1], model.Cm.shape[0]
    width = 2 * n + n_in  # work buffer [Re xi, Im xi, u]; u is copied by an identity block
    return 2 * n_in * width + 8 * n + 2 * width * n_out


def _stage_times(sim: BlockSimulator, u: np.ndarray) -> dict[str, float]:
    """Median time per single-run block of each hot-path stage [us]."""
    from amb_env.sim._kernels import modal_scan_inplace  # noqa: PLC0415

    u2 = np.ascontiguousarray(u[0, :BLOCK])
    Bs, Cs = sim._Bs[0], sim._Cs[0]
    w = np.empty((BLOCK, Bs.shape[1]))
    y = np.empty((BLOCK, sim.n_out))
    xr, xi = np.zeros((1, sim.n_modes)), np.zeros((1, sim.n_modes))
    args = (sim._lam_re[:1], sim._lam_im[:1], sim._n_act[:1], xr, xi)
    stages = {
        "input_gemm": lambda: np.matmul(u2, Bs, out=w),
        "scan": lambda: modal_scan_inplace(w.reshape(1, BLOCK, -1), *args),
        "output_gemm": lambda: np.matmul(w, Cs, out=y),
        "step_total": lambda: sim.step(u[:, :BLOCK]),
    }
    return {k: 1e6 * _median_time(f, 200) for k, f in stages.items()}


def _interleaved_rates(sim: BlockSimulator, model: DiscreteModalModel, u: np.ndarray) -> dict:
    """Samples/s of the simulator, dlsim and forced_response, timed in alternation.

    Alternating the three methods within each repeat makes the ratios robust against
    load from other processes on this shared machine; each rate is a median.
    """
    import control  # noqa: PLC0415

    A, B, C, D = model.to_real_ss()
    t = np.arange(u.shape[1]) * model.dt
    sys_ct = control.ss(A, B, C, D, model.dt)
    fns = {
        "sim": lambda: _run_blocks(sim, u),
        "dlsim": lambda: scipy.signal.dlsim((A, B, C, D, model.dt), u[0]),
        "forced_response": lambda: control.forced_response(sys_ct, T=t, U=u[0].T),
    }
    times: dict[str, list[float]] = {k: [] for k in fns}
    for i in range(REPEATS):
        _log(f"repeat {i + 1}/{REPEATS}: simulator, dlsim, forced_response")
        for key, fn in fns.items():  # the simulator is cheap: median of 5 warm calls
            times[key].append(_median_time(fn, 5 if key == "sim" else 1))
    return {k: u.shape[1] / float(np.median(v)) for k, v in times.items()}


def _normal_rates(n: int = 400_000, repeats: int = REPEATS) -> dict[str, float]:
    """ns per standard normal: the inlined PCG64 ziggurat of the disturbance kernel
    (:mod:`amb_env.sim._pcg64`) against numba's ``Generator.standard_normal()`` in a loop and
    numpy's bulk ``standard_normal``, interleaved; the three streams are the same."""
    import numba  # noqa: PLC0415

    from amb_env.sim._pcg64 import fill_standard_normal, get_state  # noqa: PLC0415

    @numba.njit
    def numba_loop(rng, out):
        for k in range(out.size):
            out[k] = rng.standard_normal()

    out, g = np.empty(n), np.random.default_rng(5)
    state = get_state(g)
    fill_standard_normal(state, out)
    numba_loop(g, out)  # compile
    times: dict[str, list[float]] = {"inlined_pcg64": [], "numba_generator": [], "numpy_bulk": []}
    for _ in range(repeats):
        for name, fn in (("inlined_pcg64", lambda: fill_standard_normal(state, out)),
                         ("numba_generator", lambda: numba_loop(g, out)),
                         ("numpy_bulk", lambda: g.standard_normal(out=out))):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    ns = {k: float(np.median(v)) / n * 1e9 for k, v in times.items()}
    return {**ns, "ratio_vs_numba_generator": ns["numba_generator"] / ns["inlined_pcg64"],
            "ratio_vs_numpy_bulk": ns["numpy_bulk"] / ns["inlined_pcg64"]}


def run(model_name: str) -> dict[str, object]:
    """Run all measurements and return the result dictionary."""
    model = _load_model(model_name)
    rng = np.random.default_rng(2)
    u = rng.standard_normal((1, N_SAMPLES, model.Bm.shape[1]))
    sim = BlockSimulator([model], n_runs=1)
    y = _run_blocks(sim, u)  # warm-up: numba compilation / cache load, BLAS threads
    y_dl = simulate_dlsim(model, u[0])
    err = float(np.max(np.abs(y[0] - y_dl)) / np.max(np.abs(y_dl)))
    ref = _interleaved_rates(sim, model, u)
    _log(f"timing BlockSimulator, {N_BATCH} runs ...")
    ub = rng.standard_normal((N_BATCH, 10 * BLOCK, model.Bm.shape[1]))
    batch = BlockSimulator([model], n_runs=N_BATCH)
    _run_blocks(batch, ub)
    t_batch = _median_time(lambda: _run_blocks(batch, ub), REPEATS)
    gflops = _blas_gflops()
    fps = _flops_per_sample(model)
    rate = ref["sim"]
    return {
        "model": model_name,
        "model_states": model.n_states,
        "stored_modes": int(model.lam.size),
        "block": BLOCK,
        "samples": N_SAMPLES,
        "samples_per_s": rate,
        "dlsim_samples_per_s": ref["dlsim"],
        "forced_response_samples_per_s": ref["forced_response"],
        "ratio_vs_dlsim": rate / ref["dlsim"],
        "ratio_vs_forced_response": rate / ref["forced_response"],
        "batched_runs": N_BATCH,
        "batched_samples_per_s": ub.shape[0] * ub.shape[1] / t_batch,
        "max_rel_error_vs_dlsim": err,
        "flops_per_sample": fps,
        "measured_gflops": gflops,
        "ceiling_samples_per_s": gflops * 1e9 / fps,
        "fraction_of_ceiling": rate / (gflops * 1e9 / fps),
        "blas": (blas := _blas_info()),
        "ceiling_samples_per_s_1thread": blas.get("gflops_1thread", np.nan) * 1e9 / fps,
        "stage_us_per_block": _stage_times(sim, u),
        "standard_normal_ns": _normal_rates(),
    }


@main_guard
def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    args = parse_args(argv)
    result = run(args.model)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:32s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
