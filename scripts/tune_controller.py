"""Tune a rig's PID (kp, Td, N) for the lowest peak output sensitivity (Nelder-Mead).

Usage: ``python scripts/tune_controller.py --rig A [--maxfev 70]``. The integrator
(``Ti = 0.05 s``) and low-pass (3 kHz) are held fixed; plane 2 gets 5 % more ``kp`` and
5 % less ``Td`` than plane 1 (the paper: slightly different parameters per plane). It
prints the best parameters, which ``amb_env/model/rigs.py`` then holds (rounded).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from scripts._cli import int_range, main_guard, parser  # noqa: E402


@main_guard
def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--rig", choices=["A", "B"], default="A")
    ap.add_argument("--maxfev", type=int_range(1, 100_000), default=70)
    args = ap.parse_args(argv)
    import numpy as np
    from scipy.optimize import minimize

    from amb_env.model.analysis import sensitivity
    from amb_env.model.build import full_loop
    from amb_env.model.closed_loop import UnstableLoopError
    from amb_env.model.rigs import rig

    p0 = rig(args.rig)
    f = np.geomspace(10, 3000, 250)
    c0 = p0.controller

    def cost(x: np.ndarray) -> float:
        kp, td, n = np.exp(x)
        n = min(n, 20.0)
        ctrl = replace(c0, plane1=replace(c0.plane1, kp=kp, Td=td, N=n),
                       plane2=replace(c0.plane2, kp=1.05 * kp, Td=0.95 * td, N=n))
        try:
            return float(sensitivity(full_loop(replace(p0, controller=ctrl)), f).max())
        except UnstableLoopError:
            return 50.0

    res = minimize(cost, np.log([1.1e4, 1.3e-3, 8.0]), method="Nelder-Mead",
                   options=dict(maxfev=args.maxfev, xatol=1e-3, fatol=1e-3))
    kp, td, n = np.exp(res.x)
    print(f"rig {args.rig}: peak sensitivity {res.fun:.3f} at kp = {kp:.4g} A/m, Td = {td:.4g} s, N = {min(n, 20):.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
