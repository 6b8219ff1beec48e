"""Tolerance table: rows, nominal values from the rig, draw statistics, application, docs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from amb_env.model.rigs import rig
from amb_env.model.tolerances import (
    Tolerance,
    apply_values,
    docs_markdown,
    draw_values,
    nominal_values,
    tolerance_table,
)

REQUIRED = ("bearing1.g0", "bearing1.i0", "bearing1.pole_area", "sensor.gain", "amplifier.bandwidth_hz",
            "controller.delay_samples", "seal.clearance", "seal.length", "shaft.E", "shaft.rho",
            "disk.impeller.mass", "fluid_added_mass", "housing.f0_hz", "housing.damping", "housing.modal_mass",
            "disturbance.balance_grade_mm_s", "disturbance.unbalance_phase_rad", "disturbance.runout_m",
            "disturbance.runout_phase_1x_plane1")
N_DRAWS = 2000


@pytest.mark.parametrize("name", ["A", "B"])
def test_table_has_every_required_row_with_the_rigs_nominal(name):
    table = {t.parameter: t for t in tolerance_table(name)}
    assert set(REQUIRED) <= set(table)
    p = rig(name)
    assert table["bearing1.g0"].nominal == p.bearing1.g0
    assert table["seal.clearance"].nominal == p.seal.clearance
    assert table["housing.f0_hz"].nominal == p.housing.f0_hz
    assert table["disk.impeller.mass"].nominal == next(d.mass for d in p.disks if d.name == "impeller")
    assert all(t.source and t.unit for t in table.values())


@pytest.fixture(scope="module")
def draws():
    """``N_DRAWS`` draws of rig A at scale 1, as {parameter: array}."""
    rng = np.random.default_rng(123)
    rows = [draw_values("A", rng) for _ in range(N_DRAWS)]
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def test_draws_follow_their_distributions(draws):
    for t in tolerance_table("A"):
        x = draws[t.parameter]
        lo, hi = t.bounds()
        assert np.all((x >= lo - 1e-15 * abs(lo)) & (x <= hi + 1e-15 * abs(hi))), t.parameter
        if t.distribution == "normal":
            rel = x / t.nominal - 1
            # clipped at 3 sigma: std 0.9866 sigma; sampling error of the std ~ 1.6 % at 2000 draws
            assert abs(rel.std() / t.spread - 0.987) < 0.06, t.parameter
            assert abs(rel.mean()) < 4 * t.spread / math.sqrt(N_DRAWS), t.parameter
        elif t.distribution == "lognormal":
            assert abs(np.log(x / t.nominal).std() / t.spread - 0.987) < 0.06, t.parameter
        elif t.distribution == "uniform":
            a, b = t.spread
            assert abs(x.mean() - (a + b) / 2) < 4 * (b - a) / math.sqrt(12 * N_DRAWS), t.parameter
            assert x.min() < a + 0.01 * (b - a) and x.max() > b - 0.01 * (b - a), t.parameter
        else:
            frac = {v: np.mean(x == v) for v, _ in t.spread}
            for v, p in t.spread:
                assert abs(frac[v] - p) < 4 * math.sqrt(p * (1 - p) / N_DRAWS), (t.parameter, v)


def test_scale_zero_is_nominal_and_scale_shrinks_spread():
    assert draw_values("A", np.random.default_rng(5), 0.0) == nominal_values("A")
    full = draw_values("A", np.random.default_rng(5), 1.0)
    half = draw_values("A", np.random.default_rng(5), 0.5)
    nom = nominal_values("A")
    for t in tolerance_table("A"):
        k = t.parameter
        if t.scaled and t.distribution in ("normal", "uniform"):
            assert half[k] - nom[k] == pytest.approx(0.5 * (full[k] - nom[k]), rel=1e-9, abs=1e-300)
        if not t.scaled:
            assert half[k] == full[k]  # phases are not scaled
    with pytest.raises(ValueError, match="tolerance_scale"):
        draw_values("A", np.random.default_rng(5), -1.0)


def test_apply_values_changes_the_named_fields_only():
    p = rig("B")
    vals = {"bearing2.g0": p.bearing2.g0 * 1.03, "shaft.E": p.elements[0].E * 0.98,
            "disk.impeller.mass": 8.2, "controller.delay_samples": 2.0, "disturbance.runout_m": 5e-6}
    q, dist = apply_values(p, vals)
    assert q.bearing2.g0 == vals["bearing2.g0"] and q.bearing1 == p.bearing1
    assert all(e.E == pytest.approx(0.98 * 2.1e11) and e.G == pytest.approx(0.98 * 8.1e10) for e in q.elements)
    imp, imp0 = (next(d for d in x.disks if d.name == "impeller") for x in (q, p))
    assert imp.mass == 8.2 and imp.Id == pytest.approx(imp0.Id * 8.2 / 8.0)
    assert q.controller.delay_samples == 2 and q.seal == p.seal and q.housing == p.housing
    assert dist.runout_m == 5e-6 and dist.unbalance_phase_rad is None and dist.runout_phase_rad is None
    with pytest.raises(KeyError, match="bearing3.g0"):
        apply_values(p, {"bearing3.g0": 1e-3})


def test_bad_rows_are_refused():
    with pytest.raises(ValueError, match="distribution"):
        Tolerance("x", 1.0, "gauss", 0.1, "-", "none")
    with pytest.raises(ValueError, match="sum to 1"):
        Tolerance("x", 1.0, "discrete", ((1.0, 0.5), (2.0, 0.2)), "-", "none")


def test_docs_table_is_generated_from_the_code():
    path = Path(__file__).resolve().parents[1] / "docs" / "tolerances.md"
    assert path.read_text(encoding="utf-8") == docs_markdown(), (
        "docs/tolerances.md is stale: run `python -m amb_env.model.tolerances > docs/tolerances.md`")
    for t in tolerance_table("B"):
        assert f"`{t.parameter}`" in docs_markdown()
