"""The calibration as the workflow reports it: the ``calibrated`` rows and the determined combinations."""

from __future__ import annotations

import numpy as np

from amb_env.discrepancy.calibrate import Calibration


def report_rows(cal: Calibration) -> list[dict]:
    """``[{parameter, nominal, estimate, ci95, prior_spread, identifiable, ...}]``.

    ``nominal`` is the prior mean, ``estimate`` the MAP value, ``ci95`` the Laplace 95 %
    interval, ``prior_spread`` the prior standard deviation, all in ``unit``;
    ``prior_band`` the table's band at scale 1 and ``outside_prior`` whether the estimate
    lies beyond it; ``identifiable`` False means prior only. The delay row comes last.
    """
    sd = np.sqrt(np.clip(np.diag(cal.cov), 0, None))
    ident = cal.identifiable()
    rows = []
    for i, p in enumerate(cal.problem.pars):
        est = p.value(float(cal.t[i]))
        lo, hi = sorted((p.value(float(cal.t[i] - 1.96 * sd[i])), p.value(float(cal.t[i] + 1.96 * sd[i]))))
        rows.append({"parameter": p.name, "unit": p.unit, "nominal": p.nominal, "estimate": est,
                     "ci95": [lo, hi], "prior_spread": p.prior_spread(), "prior_band": list(p.band),
                     "posterior_sd_ratio": float(sd[i]), "identifiable": bool(ident[i]),
                     "outside_prior": bool(not p.band[0] <= est <= p.band[1])})
    d = cal.problem.delay_samples
    nominal_delay = float(cal.problem.base.controller.delay_samples)
    rows.append({"parameter": "controller.delay_samples", "unit": "samples", "nominal": nominal_delay,
                 "estimate": float(d), "ci95": [float(d), float(d)], "prior_spread": None,
                 "prior_band": [1.0, 2.0], "posterior_sd_ratio": None,
                 "identifiable": bool(cal.delay_margin > 10.0), "outside_prior": False})
    return rows


def combinations(cal: Calibration, top: int = 3) -> list[dict]:
    """The determined directions: eigenvalue and the parameters that load them most."""
    out = []
    names = [p.name for p in cal.problem.pars]
    for k in range(cal.n_determined):
        v = cal.directions[:, k]
        idx = np.argsort(np.abs(v))[::-1][:top]
        out.append({"fisher_eigenvalue": float(cal.fisher_eig[k]),
                    "loadings": {names[i]: float(v[i]) for i in idx}})
    return out
