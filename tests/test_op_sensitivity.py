"""First-order operating-point models (amb_env.model.op_sensitivity) against exact builds.

The reference for every comparison is the *unreduced* discrete loop at the operating point
(:func:`closed_loop_direct`), so the figures measure the first-order error plus the
reduction error of the base model (about 1e-4 of the peak on test -> displacement).
"""

from __future__ import annotations

import numpy as np
import pytest

from amb_env.envs.world import variant_model
from amb_env.model.closed_loop import closed_loop_direct
from amb_env.model.faults import apply_fault
from amb_env.model.fleet import unit
from amb_env.model.op_sensitivity import (
    ACCEPT_ABS,
    ACCEPT_REL,
    CHECK_BLOCKS,
    OperatingSensitivity,
    first_order_error,
    variant_sensitivity,
)
from amb_env.model.plant import impeller_coefficients, ritz_basis
from amb_env.model.rigs import OperatingPoint

F_HZ = np.geomspace(1.0, 1000.0, 61)
SPEED = 3000.0


def _full_frf(params, op, basis) -> np.ndarray:
    """Test -> displacement response of the unreduced loop at ``op``, shape (f, 4, 4)."""
    lp = closed_loop_direct(params, op, basis=basis, check=False)
    A, B, C, D = (np.asarray(m) for m in (lp.A, lp.B, lp.C, lp.D))
    n = A.shape[0]
    return np.array([(C @ np.linalg.solve(np.exp(2j * np.pi * f * lp.dt) * np.eye(n) - A, B) + D)[:4, :4]
                     for f in F_HZ])


def _case(rig: str, uid: int, state: str, sev: float):
    u = unit(rig, uid, 1.0)
    params = apply_fault(u.params, state, sev) if state != "reference" else u.params
    sens = variant_sensitivity(u.params, state, sev, SPEED, use_disk_cache=False)
    return u.params, params, sens


def test_anchor_returns_the_exact_model_itself():
    base, params, pw = _case("A", 3, "wear", 0.6)
    for box, sens in pw.pieces:
        m = sens.base.meta
        op0 = OperatingPoint(SPEED, m["flow_m3h"], m.get("temperature_c", 20.0))
        assert box[0] * base.nominal.flow_m3h <= op0.flow_m3h <= box[1] * base.nominal.flow_m3h
        assert sens.at(impeller_coefficients(params, op0)) is sens.base


def test_derivative_is_the_derivative():
    """A 2 % seal-stiffness step: the first-order change must match the exact change to
    second order (a wrong sign or a missing eigenvector term leaves an O(1) ratio)."""
    base, params, pw = _case("A", 3, "reference", 1.0)
    sens = pw.pieces[0][1]
    m = sens.base.meta
    op0 = OperatingPoint(SPEED, m["flow_m3h"], m.get("temperature_c", 20.0))
    basis = ritz_basis(base)
    th = sens.theta0.copy()
    th[0] *= 1.02
    lp = closed_loop_direct(params, op0, basis=basis, check=False, theta=th)
    A, B, C, D = (np.asarray(m) for m in (lp.A, lp.B, lp.C, lp.D))
    n = A.shape[0]
    exact = np.array([(C @ np.linalg.solve(np.exp(2j * np.pi * f * lp.dt) * np.eye(n) - A, B) + D)[:4, :4]
                      for f in F_HZ])
    F0 = _full_frf(params, op0, basis)
    lin = sens.at(th).frequency_response(F_HZ)[:, :4, :4]
    H0 = sens.base.frequency_response(F_HZ)[:, :4, :4]
    change = np.abs(exact - F0).max()
    assert change > 1e-4 * np.abs(F0).max()  # the step does something
    # the first-order change equals the exact one up to the base's reduction error
    err = np.abs((lin - H0) - (exact - F0)).max()
    assert err < 0.05 * change


# The check at the corners of the operating box (0.5-1.3 x nominal flow, 10-60 degC) decides,
# per variant, between the first order and exact builds (rates per rig: fleet_report.py,
# key first_order_check). Whatever it decides must hold: an accepted variant meets the bound
# on a finer frequency grid than the check's, a flagged one is built exactly.
@pytest.mark.parametrize("rig,uid,state,sev,speed", [
    ("A", 3, "wear", 0.6, 3000.0),
    ("A", 2, "loose_nut", 1.0, 3000.0),
    ("A", 3, "reference", 1.0, 2500.0),
    ("B", 4, "reference", 1.0, 3000.0),
])
def test_first_order_check_over_the_operating_box(rig, uid, state, sev, speed):
    base = unit(rig, uid, 1.0).params
    pw = variant_sensitivity(base, state, sev, speed, use_disk_cache=False)
    for box, _ in pw.pieces:  # every piece's box is inside the operating box; they tile it
        assert 0.5 <= box[0] < box[1] <= 1.3 and 10.0 <= box[2] < box[3] <= 60.0
    assert abs(sum((b[1] - b[0]) * (b[3] - b[2]) for b, _ in pw.pieces) - 0.8 * 50.0) < 1e-9
    points = ((0.5, 10.0), (0.5, 60.0), (1.3, 10.0), (1.3, 60.0), (0.75, 35.0), (1.05, 22.0))
    for c in first_order_error(base, state, sev, speed, F_HZ, points):
        sens = pw.piece(c["flow_rel"], c["temperature_c"])
        op = OperatingPoint(speed, c["flow_rel"] * base.nominal.flow_m3h, c["temperature_c"])
        model = variant_model(base, (state, sev), op)
        if sens.exact_only:
            assert c["exact"] and "operating_model" not in model.meta  # built exactly
        else:  # on a finer grid than the check's, an accepted piece holds its bound in every block
            bound = dict((name, b) for name, _, _, b in CHECK_BLOCKS)[c["block"]] if c["block"] else ACCEPT_ABS
            assert c["error"] <= max(bound, ACCEPT_REL * c["effect"]) * 1.5, c
            assert model.meta["operating_model"] == "first_order"


def test_sensitivity_arrays_round_trip_and_shape_check():
    sens = _case("A", 5, "dry_run", 0.4)[2].pieces[0][1]
    back = OperatingSensitivity.from_arrays(sens.base, sens.arrays())
    th = sens.theta0 * 1.05
    a, b = sens.at(th), back.at(th)
    for name in ("lam", "Bm", "Cm", "D"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert (back.exact_only, back.check_error) == (sens.exact_only, sens.check_error)
    bad = dict(sens.arrays(), dBm=sens.dBm[:, :-1])
    with pytest.raises(ValueError, match="sensitivity array 'dBm' has shape"):
        OperatingSensitivity.from_arrays(sens.base, bad)


def test_variant_model_first_order_and_exact_paths():
    base = unit("A", 6, 1.0).params
    op = OperatingPoint(2500.0, 0.7 * base.nominal.flow_m3h, 50.0)
    lin = variant_model(base, ("wear", 0.5), op, first_order=True)
    ex = variant_model(base, ("wear", 0.5), op, first_order=False)
    assert lin.meta["operating_model"] == "first_order" and "operating_model" not in ex.meta
    H_lin, H_ex = lin.frequency_response(F_HZ)[:, :4, :4], ex.frequency_response(F_HZ)[:, :4, :4]
    # both within their errors of the same loop: first order (<= 2e-3 on rig A) + reduction (5e-3 tolerance)
    assert np.abs(H_lin - H_ex).max() <= 6e-3 * np.abs(H_ex).max()


def test_clusters_are_exact_blocks_at_the_anchor():
    """A near-degenerate cluster (:mod:`amb_env.model.op_clusters`) re-diagonalised at zero
    change gives back the kept modes it replaces: the same eigenvalues and the same
    input-output contribution, although in another eigenvector basis (rounding: the
    cluster's eigenvectors are ill-conditioned, hence 1e-6 of the contribution's peak)."""
    from dataclasses import replace

    sens = _case("A", 3, "reference", 1.0)[2].pieces[0][1]
    assert sens.clusters, "rig A's closed loop has near-degenerate controller modes"
    (c,), (pos,) = sens.clusters, sens.cluster_pos
    lam, Bm, Cm, Vm, Wm = c.at(np.zeros(len(sens.theta0)))
    b = sens.base
    assert np.allclose(np.sort_complex(lam), np.sort_complex(b.lam[pos]), atol=1e-7)
    zero_d = np.zeros_like(b.D)
    part = replace(b, lam=b.lam[pos], Bm=b.Bm[pos], Cm=b.Cm[:, pos], Vm=b.Vm[:, pos], Wm=b.Wm[pos], D=zero_d)
    again = replace(b, lam=lam, Bm=Bm, Cm=Cm, Vm=Vm, Wm=Wm, D=zero_d)
    ref, got = part.frequency_response(F_HZ[::4]), again.frequency_response(F_HZ[::4])
    assert np.abs(got - ref).max() <= 1e-6 * np.abs(ref).max()


def test_first_order_checks_every_channel_block():
    """The check covers the coil currents, not only test -> displacement (the seventh session's
    check, which passed first-order models whose currents were wrong by several times their
    peak): a model whose current outputs alone move three times too fast with the operating
    point fails the check, and the failing block is a current block."""
    from dataclasses import replace

    from amb_env.model.op_sensitivity import corner_errors

    names = [name for name, *_ in CHECK_BLOCKS]
    assert names[0] == "test->displacement" and {"noise->current", "force->current"} <= set(names)
    base, params, pw = _case("A", 2, "wear", 1.0)
    sens = pw.piece(0.9, 35.0)
    corners = ((0.5, 10.0), (1.3, 60.0))
    good = corner_errors(sens, params, ritz_basis(base), F_HZ[::3], corners)
    assert all(r["passed"] for r in good), good
    dCm = sens.dCm.copy()
    dCm[:, 4:8] *= 3.0  # the current rows (amb_env.channels.IDX_CURR)
    bad = corner_errors(replace(sens, dCm=dCm), params, ritz_basis(base), F_HZ[::3], corners)
    assert not all(r["passed"] for r in bad)
    assert all(r["block"].endswith("->current") for r in bad if not r["passed"]), bad


@pytest.mark.numerics
def test_compiled_assembly_is_the_numpy_path():
    """``OperatingSensitivity.at`` assembles the model in one compiled call
    (:mod:`amb_env.model.op_kernel`); the numpy path (``_modes``, kept for pieces with several
    clusters) is the reference: the same kept modes in the same order and the same values, to
    rounding of the same operations (only the BLAS products may round differently)."""
    base, params, pw = _case("A", 3, "wear", 0.6)
    sens = pw.pieces[0][1]
    assert len(sens.clusters) == 1
    op = OperatingPoint(SPEED, 0.8 * base.nominal.flow_m3h, 45.0)
    theta = impeller_coefficients(params, op)
    got = sens.at(theta)
    d = theta - sens.theta0
    ref = sens._modes(d, d @ sens._fused)
    for name, want in zip(("lam", "Bm", "Cm", "Vm", "Wm"), ref, strict=True):
        have = getattr(got, name)
        assert have.shape == want.shape, name
        assert np.abs(have - want).max() <= 1e-13 * np.abs(want).max(), name
    assert np.array_equal(got.lam.imag == 0, ref[0].imag == 0)  # real modes stay exactly real
