"""First-order operating-point models over the fleet world's operating box.

Flow and water temperature enter the mechanics only through six impeller coefficients
(:func:`~amb_env.model.plant.impeller_coefficients`); :mod:`amb_env.model.op_linear`
builds the first-order model of one plant variant about one anchor point. This module
covers the operating box (0.5-1.3 x nominal flow, 10-60 degC) with such models:

* one model anchored at the box's centre, checked at the box's four corners against the
  unreduced loop on **every channel block** (test signal, impeller force and sensor noise
  into displacements and coil currents, 1 Hz-1 kHz, :func:`corner_errors`);
* a box whose check fails is split (:data:`SPLITS`) and each half gets its own model,
  down to the last split, after which a failing part is ``exact_only`` and callers build
  its models exactly;
* pieces are cached in memory and on disk beside the models.

The check compares the *change* the first-order model predicts from its anchor with the
change of the unreduced loop, so the base model's own reduction error (largest in the
noise -> current block above 1 kHz, outside the band the reduction weighs) does not count
against the first order.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from functools import lru_cache
from typing import Any

import numpy as np

from amb_env._io import atomic_write, cache_dir, cache_key
from amb_env.model.closed_loop import closed_loop_direct
from amb_env.model.loop_frf import state_space_frf
from amb_env.model.modal import DiscreteModalModel
from amb_env.model.op_linear import REL_STEP, OperatingSensitivity, linearize
from amb_env.model.plant import impeller_coefficients, ritz_basis
from amb_env.model.rigs import OperatingPoint, RigParams

__all__ = ["ACCEPT_ABS", "ACCEPT_REL", "BOX_CORNERS", "CHECK_BLOCKS", "OperatingSensitivity", "PiecewiseSensitivity",
           "REL_STEP",
           "corner_errors",
           "first_order_error", "linearize", "variant_sensitivity"]

#: A variant's first order is accepted when, at every corner of the operating box and in every
#: channel block (CHECK_BLOCKS), its error is at most the block's bound (ACCEPT_ABS of the
#: peak response on test -> displacement) or ACCEPT_REL x the operating point's effect.
ACCEPT_ABS, ACCEPT_REL = 2e-3, 0.3
#: Frequencies of that check [Hz]: the band the reduction weighs (amb_env.model.reduction.BAND_HZ).
CHECK_F_HZ = np.geomspace(1.0, 1000.0, 48)
#: Absolute error bound of the blocks other than test -> displacement, relative to the
#: block's peak [-]. Test -> displacement is what the fault features measure and keeps
#: ACCEPT_ABS. The other blocks carry disturbances (unbalance, blade pass, runout, sensor
#: noise) whose own amplitudes the tolerance table spreads by 30 % and more, and coil
#: currents judged against the actuator range: an error of 1 % of a block's peak is far
#: below both.
ACCEPT_ABS_OTHER = 1e-2
#: Channel blocks of the check: (name, output rows, input columns, absolute bound).
CHECK_BLOCKS: tuple[tuple[str, slice, slice, float], ...] = (
    ("test->displacement", slice(0, 4), slice(0, 4), ACCEPT_ABS),
    ("test->current", slice(4, 8), slice(0, 4), ACCEPT_ABS_OTHER),
    ("force->displacement", slice(0, 4), slice(4, 6), ACCEPT_ABS_OTHER),
    ("force->current", slice(4, 8), slice(4, 6), ACCEPT_ABS_OTHER),
    ("noise->displacement", slice(0, 4), slice(6, 10), ACCEPT_ABS_OTHER),
    ("noise->current", slice(4, 8), slice(6, 10), ACCEPT_ABS_OTHER))


def _load_sensitivity(path, base: DiscreteModalModel) -> OperatingSensitivity | None:
    try:
        with np.load(path) as z:
            return OperatingSensitivity.from_arrays(base, {k: z[k] for k in z.files})
    except (OSError, ValueError, KeyError):
        path.unlink(missing_ok=True)
        return None


#: The fleet world's operating box: flow / nominal flow [-] and water temperature [degC].
FLOW_BOX_REL, TEMPERATURE_BOX_C = (0.5, 1.3), (10.0, 60.0)
#: Refinements of a failing box: split in flow, flow, then temperature, then flow again.
SPLITS = ("flow", "flow", "temperature", "flow")

Box = tuple[float, float, float, float]  # flow_lo, flow_hi [-], temperature_lo, temperature_hi [degC]


def _halves(box: Box, depth: int) -> tuple[Box, Box]:
    """The two halves of ``box`` at refinement level ``depth`` (:data:`SPLITS`)."""
    q0, q1, t0, t1 = box
    if SPLITS[depth] == "flow":
        qm = round(0.5 * (q0 + q1), 6)
        return (q0, qm, t0, t1), (qm, q1, t0, t1)
    tm = round(0.5 * (t0 + t1), 6)
    return (q0, q1, t0, tm), (q0, q1, tm, t1)


class PiecewiseSensitivity:
    """A variant's first-order models over the operating box, refined where one is not enough.

    Each box gets a model anchored at its centre and checked at its corners; a box that
    fails is split (:data:`SPLITS`), down to the last split, after which a failing box is
    ``exact_only`` (built exactly). The tree is resolved lazily: :meth:`piece` builds only
    the boxes on the path to the operating point asked for (a new unit's first episode pays
    for its own operating points only), :attr:`pieces` the whole tiling. Every box's model
    depends on the box alone, so the order of requests never changes a result.

    Parameters
    ----------
    build : callable
        ``build(box) -> OperatingSensitivity``, the anchored, checked model of one box.
    """

    def __init__(self, build: Callable[[Box], OperatingSensitivity]) -> None:
        self._build = build
        self._nodes: dict[Box, OperatingSensitivity] = {}

    def _node(self, box: Box) -> OperatingSensitivity:
        got = self._nodes.get(box)
        if got is None:
            got = self._nodes[box] = self._build(box)
        return got

    def piece(self, flow_rel: float, temperature_c: float) -> OperatingSensitivity:
        """The piece whose box holds the operating point (outside the range: the nearest)."""
        box: Box = (*FLOW_BOX_REL, *TEMPERATURE_BOX_C)
        q = min(max(flow_rel, box[0]), box[1])
        t = min(max(temperature_c, box[2]), box[3])
        for depth in range(len(SPLITS) + 1):
            sens = self._node(box)
            if not sens.exact_only or depth == len(SPLITS):
                return sens
            lo, hi = _halves(box, depth)
            box = lo if (q <= lo[1] if SPLITS[depth] == "flow" else t <= lo[3]) else hi
        raise AssertionError("unreachable")

    @property
    def pieces(self) -> tuple[tuple[Box, OperatingSensitivity], ...]:
        """Every leaf ``(box, sensitivity)``, tiling the operating box (builds all of them)."""
        def leaves(box: Box, depth: int) -> list[tuple[Box, OperatingSensitivity]]:
            sens = self._node(box)
            if not sens.exact_only or depth == len(SPLITS):
                return [(box, sens)]
            lo, hi = _halves(box, depth)
            return leaves(lo, depth + 1) + leaves(hi, depth + 1)

        return tuple(leaves((*FLOW_BOX_REL, *TEMPERATURE_BOX_C), 0))

    @property
    def exact_share(self) -> float:
        """Fraction of the box's area built exactly [-]."""
        pieces = self.pieces
        area = [(b[1] - b[0]) * (b[3] - b[2]) for b, _ in pieces]
        return sum(a for a, (_, s) in zip(area, pieces, strict=True) if s.exact_only) / sum(area)


def variant_sensitivity(unit_params: RigParams, state: str, severity: float, speed_rpm: float,
                        use_disk_cache: bool = True) -> PiecewiseSensitivity:
    """The first-order operating-point models of one variant of a unit at one speed.

    One model anchored at the centre of the operating box (:data:`FLOW_BOX_REL` x
    :data:`TEMPERATURE_BOX_C`), checked at the box's corners; a box that fails is split
    (:data:`SPLITS`) and each half gets its own anchored, checked model, down to the last
    split, after which a failing box is ``exact_only``; resolved lazily (only the boxes an
    operating point asked for needs are built). Cached in memory
    (:func:`functools.lru_cache` of 4096 variants) and each piece on disk (``opsens_*.npz``
    beside the models, keyed like them and on the box).
    """
    return _variant_sensitivity(unit_params, state, float(severity), float(speed_rpm), bool(use_disk_cache))


@lru_cache(maxsize=4096)
def _variant_sensitivity(unit_params: RigParams, state: str, severity: float, speed_rpm: float,
                         use_disk: bool) -> PiecewiseSensitivity:
    return PiecewiseSensitivity(lambda box: _piece(unit_params, state, severity, speed_rpm, box, use_disk))


def _piece(unit_params: RigParams, state: str, severity: float, speed_rpm: float, box: Box,
           use_disk: bool) -> OperatingSensitivity:
    """One anchored, checked first-order model of ``box`` (disk cached)."""
    from amb_env.constants import CACHE_VERSIONS
    from amb_env.model.build import build_model
    from amb_env.model.faults import apply_fault

    q_n = unit_params.nominal.flow_m3h
    op0 = OperatingPoint(speed_rpm, round(0.5 * (box[0] + box[1]) * q_n, 9), 0.5 * (box[2] + box[3]))
    base = build_model(unit_params, state, severity, speed_rpm=speed_rpm, flow_m3h=op0.flow_m3h,
                       temperature_c=op0.temperature_c, use_disk_cache=use_disk)
    params = apply_fault(unit_params, state, severity) if state != "reference" else unit_params
    # the model schema is part of the key: a model-building change invalidates these too
    key = cache_key("opsens", params, op0, box, base.lam.size, CACHE_VERSIONS["model"])
    path = cache_dir() / f"opsens_{key}.npz"
    if use_disk and path.exists():
        got = _load_sensitivity(path, base)
        if got is not None:
            return got
    from threadpoolctl import threadpool_limits

    corners = tuple((q, t) for q in box[:2] for t in box[2:])
    theta0 = impeller_coefficients(params, op0)
    dtheta = np.max([np.abs(impeller_coefficients(params, OperatingPoint(speed_rpm, q * q_n, t)) - theta0)
                     for q, t in corners], axis=0)
    with threadpool_limits(1, user_api="blas"):  # small matrices: see amb_env.model.build._build_direct
        sens = linearize(params, op0, base, ritz_basis(unit_params),
                         h_scale=impeller_coefficients(unit_params, op0), dtheta=dtheta)
        # a failing box is split: its other corners need no check (its check_error is then the
        # first failing corner's, a lower bound of the largest)
        rows = corner_errors(sens, params, ritz_basis(unit_params), CHECK_F_HZ, corners, stop_at_failure=True)
        sens = replace(sens, check_error=max((r["error"] for r in rows), default=0.0),
                       exact_only=not all(r["passed"] for r in rows))
    if use_disk:
        try:
            arrays: dict[str, Any] = sens.arrays()
            atomic_write(path, lambda fh: np.savez(fh, **arrays))
        except OSError:
            pass  # a read-only cache only costs speed
    return sens


#: Corners of the fleet world's operating box (flow / nominal flow [-], temperature [degC]).
BOX_CORNERS: tuple[tuple[float, float], ...] = ((0.5, 10.0), (0.5, 60.0), (1.3, 10.0), (1.3, 60.0))


def _loop_frf(params: RigParams, op: OperatingPoint, basis: np.ndarray, f_hz: np.ndarray) -> np.ndarray:
    """Response of the unreduced loop at ``op``, all channels, shape (n_f, n_out, n_in)."""
    lp = closed_loop_direct(params, op, basis=basis, check=False)
    return state_space_frf(lp.A, lp.B, lp.C, lp.D, np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) * lp.dt))


def corner_errors(sens: OperatingSensitivity, params: RigParams, basis: np.ndarray, f_hz: np.ndarray,
                  corners: tuple[tuple[float, float], ...] = BOX_CORNERS, stop_at_failure: bool = False) -> list[dict]:
    """First-order model ``sens`` of ``params`` against the unreduced loop at each of ``corners``.

    For every channel block of :data:`CHECK_BLOCKS`, ``error`` is the largest difference over
    ``f_hz`` between the change the first-order model predicts from its anchor ``op0`` and the
    unreduced loop's change, ``|(H_fo(op) - H_fo(op0)) - (H_loop(op) - H_loop(op0))|``, and
    ``effect`` the loop's change ``|H_loop(op) - H_loop(op0)|``, both divided by the block's
    peak ``|H_loop(op)|`` [-]. Returned per corner: the block with the largest ratio of
    ``error`` to its bound ``max(bound, ACCEPT_REL x effect)`` (``block``, ``error``,
    ``effect``) and ``passed``, whether every block is within its bound. ``stop_at_failure``:
    return after the first corner that fails (the box is split anyway; the refinement's use).
    """
    meta = sens.base.meta
    speed, qn = float(meta.get("speed_rpm", params.nominal.speed_rpm)), params.nominal.flow_m3h
    op0 = OperatingPoint(speed, float(meta.get("flow_m3h", qn)), float(meta.get("temperature_c", 20.0)))
    ref, h_base = _loop_frf(params, op0, basis, f_hz), sens.base.diagonal_response(f_hz)
    out = []
    for q, t in corners:
        op = OperatingPoint(speed, q * qn, t)
        theta = impeller_coefficients(params, op)
        if not np.any(theta != sens.theta0):
            out.append(dict(flow_rel=q, temperature_c=t, block="", error=0.0, effect=0.0, passed=True))
            continue
        exact = _loop_frf(params, op, basis, f_hz)
        try:
            change = sens.at(theta).diagonal_response(f_hz) - h_base
        except ValueError:  # a first-order pole on the unit circle
            change = np.full_like(exact, np.inf)
        worst = None
        for name, o, i, bound in CHECK_BLOCKS:
            peak = float(np.abs(exact[:, o, i]).max())
            err = float(np.abs(change[:, o, i] - (exact - ref)[:, o, i]).max()) / peak
            eff = float(np.abs((exact - ref)[:, o, i]).max()) / peak
            ratio = err / max(bound, ACCEPT_REL * eff)
            if worst is None or ratio > worst[0]:
                worst = (ratio, name, err, eff)
        assert worst is not None
        out.append(dict(flow_rel=q, temperature_c=t, block=worst[1], error=worst[2], effect=worst[3],
                        passed=bool(worst[0] <= 1.0)))
        if stop_at_failure and not out[-1]["passed"]:
            break
    return out


def first_order_error(unit_params: RigParams, state: str, severity: float, speed_rpm: float,
                      f_hz: np.ndarray, corners: tuple[tuple[float, float], ...] = BOX_CORNERS) -> list[dict]:
    """:func:`corner_errors` of the variant's first-order models (:func:`variant_sensitivity`)
    at each operating point of ``corners``, each from the piece that holds it (``exact``: the
    piece is built exactly, its error is the reduction error only and is not evaluated)."""
    from amb_env.model.faults import apply_fault

    params = apply_fault(unit_params, state, severity) if state != "reference" else unit_params
    pw = variant_sensitivity(unit_params, state, severity, speed_rpm)
    out = []
    for q, t in corners:
        sens = pw.piece(q, t)
        if sens.exact_only:
            out.append(dict(flow_rel=q, temperature_c=t, block="", error=0.0, effect=0.0, passed=True, exact=True))
        else:
            out += [dict(r, exact=False) for r in corner_errors(sens, params, ritz_basis(unit_params), f_hz, ((q, t),))]
    return out
