"""Build (and cache) the reduced discrete closed-loop model of a rig variant.

``build_model("A", "wear", 0.5, speed_rpm=2000)`` returns a
:class:`~amb_env.model.modal.DiscreteModalModel`. Models are cached twice: in memory, keyed
on the frozen parameters, and on disk (``$AMB_ENV_CACHE``, default
``~/.cache/amb_fault_gym``) as ``.npz`` files, keyed on a hash of the parameters and
of the package version, so a second process or a second run starts warm.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from amb_env._io import atomic_write, cache_dir, cache_key
from amb_env.model.closed_loop import closed_loop
from amb_env.model.faults import apply_fault, check_fault
from amb_env.model.modal import DiscreteModalModel
from amb_env.model.plant import ritz_basis
from amb_env.model.reduction import reduce_to_tolerance
from amb_env.model.rigs import OperatingPoint, RigParams, rig

#: Fewest modal states kept (the paper keeps 44). With 52, every channel of both as-built
#: rigs (not only test signal -> displacement) is within the 0.5 % tolerance of
#: :func:`~amb_env.model.reduction.reduce_to_tolerance`, which adds states for effects that
#: add dynamics; the errors measured at 44-52 states are in ``docs/benchmarks.md``.
N_STATES = 52


def _key(params: RigParams, op: OperatingPoint, n_states: int) -> str:
    return cache_key("model", params, op, n_states)


def resolve(rig_or_params: str | RigParams) -> RigParams:
    return rig(rig_or_params) if isinstance(rig_or_params, str) else rig_or_params


def operating_point(params: RigParams, speed_rpm: float | None, flow_m3h: float | None) -> OperatingPoint:
    return OperatingPoint(
        params.nominal.speed_rpm if speed_rpm is None else float(speed_rpm),
        params.nominal.flow_m3h if flow_m3h is None else float(flow_m3h),
    )


def build_model(rig_or_params: str | RigParams = "A", state: str = "reference", severity: float = 1.0, *,
                speed_rpm: float | None = None, flow_m3h: float | None = None,
                n_states: int = N_STATES, use_disk_cache: bool = True) -> DiscreteModalModel:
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
    n_states : int
        Fewest modal states to keep (more if needed for 0.5 % accuracy on every channel).
    """
    check_fault(state, severity)
    base = resolve(rig_or_params)
    op = operating_point(base, speed_rpm, flow_m3h)
    sev = 0.0 if state == "reference" else float(severity)
    return _build_cached(base, state, sev, op, n_states, use_disk_cache)


@lru_cache(maxsize=512)
def _build_cached(base: RigParams, state: str, sev: float, op: OperatingPoint, n_states: int,
                  use_disk: bool) -> DiscreteModalModel:
    params = apply_fault(base, state, sev) if state != "reference" else base
    meta = dict(rig=base.name, state=state, severity=sev, speed_rpm=op.speed_rpm, flow_m3h=op.flow_m3h)
    path = cache_dir() / f"model_{_key(params, op, n_states)}_{_key(base, op, 0)[:8]}.npz"
    if use_disk and path.exists():
        try:
            return _load(path, meta)
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)
    loop = closed_loop(params, op, basis=ritz_basis(base))
    model = reduce_to_tolerance(loop.A, loop.B, loop.C, loop.D, loop.dt, n_min=n_states, meta=meta)
    if use_disk:
        _save(path, model)
    return model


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

