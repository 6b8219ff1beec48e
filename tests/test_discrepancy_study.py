"""Blind study of the discrepancy workflow (the full small study is slow: run with ``-m slow``)."""

import pytest

from amb_env.discrepancy.study import CATALOG, draw_case, run_case, summarise


def test_draws_cover_catalog_and_are_deterministic():
    cases = [draw_case("single", i, 0) for i in range(len(CATALOG))]
    assert {c["effects"][0] for c in cases} == set(CATALOG)
    assert draw_case("pair", 3, 5) == draw_case("pair", 3, 5)


@pytest.mark.slow
def test_blind_study_small(request):
    if "slow" not in (request.config.getoption("-m") or ""):
        pytest.skip("slow: run with -m slow")
    rows = [run_case(draw_case("single", i, 1), 10.0) for i in range(len(CATALOG))]
    rows += [run_case(draw_case("none", 0, 1), 10.0), run_case(draw_case("outside", 0, 1), 10.0)]
    s = summarise(rows)
    assert s["single_top1"] >= 6 / 7
    assert s["single_median_param_error"] <= 0.1
    assert s["single_median_gap_reduction"] >= 0.9
    assert s["none_named_rate"] == 0.0 and s["outside_unexplained"] == 1.0


def _named_on_dev_unit(index: int, spec: str) -> dict:
    """A tolerance unit of development seed 1001 (never a reported seed) with ``spec`` hidden."""
    case = draw_case("single", index, 1001, 1.0)
    case["effects"] = [spec]
    return run_case(case)


def test_weak_housing_mode_off_the_bin_grid_is_named():
    """The truth of a miss of the seed-4242 study (shallow, damped mode at 529.3 Hz, between
    the 520 and 540 Hz bins), on a development unit: before the bracketing and weak housing
    starts every start scored worse than no effect, nothing was named and the gap stayed at
    74 (measured); now it is named and the gap falls to noise."""
    row = _named_on_dev_unit(0, "housing_mode:f0_hz=529.34,damping=0.04847,coupling=0.15,direction_deg=116.85")
    assert row["named"] == ["housing_mode"], row["named_effects"]
    assert abs(row["named_effects"][0]["parameters"]["f0_hz"] - 529.34) < 5.0
    assert row["gap_after"] < 1.5 < row["gap_after_calibration"]


def test_large_extra_delay_on_a_two_sample_unit_is_named():
    """An extra delay of 1.34 samples on a 2-sample unit (the truth of the other seed-4242
    miss, on a development unit): the calibration absorbs it by running 65 prior sd out,
    and the joint fit from the screen's linearised start stalled (gap 503 of 598 left,
    nothing named, measured); the joint fit from the prior mean names it."""
    row = _named_on_dev_unit(4, "computation_delay:delay_s=0.0001337")
    assert row["named"] == ["computation_delay"], row["named_effects"]
    assert row["gap_after"] < 1.5 < row["gap_after_calibration"]
