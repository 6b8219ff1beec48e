"""Build (and cache) the reduced discrete closed-loop model of a rig variant.

``build_model("A", "wear", 0.5, speed_rpm=2000)`` returns a
:class:`~amb_env.model.modal.DiscreteModalModel`. Models are cached twice: in memory, keyed
on the frozen parameters, and on disk (``$AMB_ENV_CACHE``, default
``~/.cache/amb_fault_gym``) as ``.npz`` files, keyed on a hash of the parameters and
of the package version, so a second process or a second run starts warm.

Two assemblies of the closed loop (:mod:`amb_env.model.closed_loop`): the nominal rigs
(``params == rig(params.name)``, the environment's ideal world) keep the
:func:`control.interconnect` path and so stay bit-identical to earlier versions; every
other parameter set (fleet units, effects) uses the direct matrix assembly, which agrees
to rounding and builds about 10x faster (``method=`` overrides the choice).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from amb_env._io import atomic_write, cache_dir, cache_key
from amb_env.model.closed_loop import closed_loop, closed_loop_direct
from amb_env.model.faults import apply_fault, check_fault
from amb_env.model.modal import DiscreteModalModel
from amb_env.model.plant import ritz_basis
from amb_env.model.reduction import reduce_to_tolerance
from amb_env.model.rigs import REFERENCE_TEMPERATURE_C, RIGS, OperatingPoint, RigParams, rig

#: Fewest modal states kept (the paper keeps 44). With 52, every channel of both as-built
#: rigs (not only test signal -> displacement) is within the 0.5 % tolerance of
#: :func:`~amb_env.model.reduction.reduce_to_tolerance`, which adds states for effects that
#: add dynamics; the errors measured at 44-52 states are in ``docs/benchmarks.md``.
N_STATES = 52


METHODS = ("auto", "interconnect", "direct")


def _key(params: RigParams, op: OperatingPoint, n_states: int, method: str = "interconnect") -> str:
    # the interconnect key is the historical one (existing caches stay valid)
    return cache_key("model", params, op, n_states) if method == "interconnect" else \
        cache_key("model", params, op, n_states, method)


def _method(base: RigParams, method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: unknown; allowed values are {METHODS}")
    if method != "auto":
        return method
    return "interconnect" if base.name in RIGS and base == rig(base.name) else "direct"


def resolve(rig_or_params: str | RigParams) -> RigParams:
    return rig(rig_or_params) if isinstance(rig_or_params, str) else rig_or_params


def operating_point(params: RigParams, speed_rpm: float | None, flow_m3h: float | None,
                    temperature_c: float | None = None) -> OperatingPoint:
    """Operating point from optional values (``None``: the rig's nominal speed and flow,
    the reference water temperature)."""
    return OperatingPoint(
        params.nominal.speed_rpm if speed_rpm is None else float(speed_rpm),
        params.nominal.flow_m3h if flow_m3h is None else float(flow_m3h),
        REFERENCE_TEMPERATURE_C if temperature_c is None else float(temperature_c),
    )


def build_model(rig_or_params: str | RigParams = "A", state: str = "reference", severity: float = 1.0, *,
                speed_rpm: float | None = None, flow_m3h: float | None = None,
                temperature_c: float | None = None, n_states: int = N_STATES, use_disk_cache: bool = True,
                method: str = "auto") -> DiscreteModalModel:
    """Reduced discrete closed loop of one (rig, fault state, severity, operating point).

    Parameters
    ----------
    rig_or_params : str or RigParams
        ``"A"``, ``"B"`` or a full parameter set (e.g. with effects applied).
    state : str
        ``reference``, ``dry_run``, ``wear`` or ``loose_nut``.
    severity : float
        Fault severity in (0, 1] (ignored for ``reference``).
    speed_rpm, flow_m3h : float, optional
        Operating point; default the rig's nominal point.
    temperature_c : float, optional
        Water temperature [degC]; default :data:`~amb_env.model.rigs.REFERENCE_TEMPERATURE_C`.
    n_states : int
        Fewest modal states to keep (more if needed for 0.5 % accuracy on every channel).
    use_disk_cache : bool
        Read and write ``$AMB_ENV_CACHE`` (kind ``"model"``).
    method : str
        ``"auto"`` (interconnect for the nominal rigs, direct otherwise),
        ``"interconnect"`` or ``"direct"`` (see the module docstring).
    """
    check_fault(state, severity)
    base = resolve(rig_or_params)
    op = operating_point(base, speed_rpm, flow_m3h, temperature_c)
    sev = 0.0 if state == "reference" else float(severity)
    return _build_cached(base, state, sev, op, n_states, use_disk_cache, _method(base, method))


@lru_cache(maxsize=512)
def _build_cached(base: RigParams, state: str, sev: float, op: OperatingPoint, n_states: int,
                  use_disk: bool, method: str = "interconnect") -> DiscreteModalModel:
    params = apply_fault(base, state, sev) if state != "reference" else base
    meta = dict(rig=base.name, state=state, severity=sev, speed_rpm=op.speed_rpm, flow_m3h=op.flow_m3h)
    if op.temperature_c != REFERENCE_TEMPERATURE_C:
        meta["temperature_c"] = op.temperature_c
    path = cache_dir() / f"model_{_key(params, op, n_states, method)}_{_key(base, op, 0)[:8]}.npz"
    if use_disk and path.exists():
        try:
            return _load(path, meta)
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)
    if method == "interconnect":
        loop = closed_loop(params, op, basis=ritz_basis(base))
        model = reduce_to_tolerance(loop.A, loop.B, loop.C, loop.D, loop.dt, n_min=n_states, meta=meta)
    else:
        model = _build_direct(base, params, op, n_states, meta)
    if use_disk:
        _save(path, model)
    return model


def _build_direct(base: RigParams, params: RigParams, op: OperatingPoint, n_states: int,
                  meta: dict) -> DiscreteModalModel:
    """The direct path on one BLAS thread: its matrices are small (<= 100 states), where a
    second thread only adds synchronisation (12x faster eigh on a loaded 2-core machine),
    and the result does not depend on the machine's thread count."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1, user_api="blas"):
        loop = closed_loop_direct(params, op, basis=ritz_basis(base))
        return reduce_to_tolerance(loop.A, loop.B, loop.C, loop.D, loop.dt, n_min=n_states, meta=meta)


def full_loop(rig_or_params: str | RigParams = "A", state: str = "reference", severity: float = 1.0, *,
              speed_rpm: float | None = None, flow_m3h: float | None = None, check: bool = True,
              ritz: bool = True):
    """The discrete closed loop before modal truncation (python-control ``StateSpace``).

    With ``ritz=False`` the rotor keeps all its FE DOF (no Ritz projection): the model
    the reduction error is measured against.
    """
    check_fault(state, severity)
    base = resolve(rig_or_params)
    op = operating_point(base, speed_rpm, flow_m3h)
    params = apply_fault(base, state, severity) if state != "reference" else base
    basis = ritz_basis(base) if ritz else np.eye(ritz_basis(base).shape[0])
    return closed_loop(params, op, basis=basis, check=check)


def _save(path: Path, m: DiscreteModalModel) -> None:
    def write(fh) -> None:
        np.savez(fh, lam=m.lam, Bm=m.Bm, Cm=m.Cm, D=m.D, Vm=m.Vm, Wm=m.Wm, dt=m.dt,
                 n_states_full=m.meta.get("n_states_full", -1))

    try:
        atomic_write(path, write)
    except OSError:
        pass  # a read-only cache only costs speed


def _load(path: Path, meta: dict) -> DiscreteModalModel:
    with np.load(path) as z:
        meta = dict(meta, n_states_full=int(z["n_states_full"]))
        return DiscreteModalModel(lam=z["lam"], Bm=z["Bm"], Cm=z["Cm"], D=z["D"], Vm=z["Vm"], Wm=z["Wm"],
                                  dt=float(z["dt"]), meta=meta)

