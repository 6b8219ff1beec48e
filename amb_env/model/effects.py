"""Effect catalog: physical effects that can be switched on (or off) a rig model.

Each :class:`Effect` only transforms a :class:`~amb_env.model.rigs.RigParams`, so every model
builder (:func:`amb_env.model.build.build_model`, :func:`amb_env.model.build.full_loop`) and the
simulator accept effects without further hooks; users extend the catalog with
:func:`register_effect`. A *nominal model* is a parameter set with some effects removed
(:func:`without_effects`); a *truth plant* is one with effects the nominal lacks
(:func:`apply_effects`).

Built-in effects and their frequency-response signatures (closed-loop responses
test signal -> displacement / current):

``housing_mode``
    Substructure mode of eq. (4)-(5): a lightly damped resonance/anti-resonance pair near
    ``f0_hz`` on the channels of the housing's bearing plane, strongest along
    ``direction_deg``, depth growing with ``coupling``.
``computation_delay``
    Extra controller delay: phase lag linear in frequency (``-360 f tau`` deg), magnitude
    change only near the crossover where the sensitivity peak rises.
``amplifier_bandwidth``
    First-order current amplifier: lag ``-atan(f / f_c)`` on every channel, a sensitivity
    peak that rises and moves down with ``f_c``.
``eddy_current_lag``
    Force lag ``1 / (1 + sqrt(s / w_e))``: phase lag growing like ``sqrt(f)`` from low
    frequency on (unlike the delay, whose lag grows like ``f``).
``seal_cross_coupling``
    Lomakin seal forces with cross-coupled stiffness/damping: x-y coupling between the
    axes of the impeller-side plane, shifted and split rigid-body/bending resonances.
``sensor_noncollocation``
    Sensor planes away from the actuator planes: changed mode-shape weights, most visible
    near the first bending mode (a zero moving past the pole).
``gyroscopic``
    Speed-dependent gyroscopic terms: forward/backward whirl splitting of the conical
    and bending modes, x-y coupling growing with speed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from amb_env.model.rigs import RigParams

Values = dict[str, float]


@dataclass(frozen=True)
class EffectParameter:
    """One parameter of an effect.

    Parameters
    ----------
    name : str
        Keyword used in :meth:`Effect.apply` and in specs ``"effect:name=value"``.
    unit : str
        Physical unit, e.g. ``"Hz"``, ``"s"``, ``"kg^-1/2"``, ``"-"``.
    lo, hi : float
        Default range for random draws (and bounds of the fit).
    doc : str
        One-line description.
    log : bool
        Draw (and fit) log-uniformly in ``[lo, hi]``.
    fitted : bool
        ``False`` for parameters fixed by the operating point (not fitted).
    bounds : (float, float)
        Physical range ``[min, max]`` a given value must lie in (wider than ``[lo, hi]``);
        checked by :meth:`Effect.check_values` before any matrix is built, so a value such
        as a one-second delay (30 000 delay states) is refused instead of allocated.
    """

    name: str
    unit: str
    lo: float
    hi: float
    doc: str
    log: bool = False
    fitted: bool = True
    bounds: tuple[float, float] = (-math.inf, math.inf)

    def draw(self, rng: np.random.Generator) -> float:
        """A random value from the default range [unit of the parameter]."""
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.lo), math.log(self.hi))))
        return float(rng.uniform(self.lo, self.hi))


@dataclass(frozen=True)
class Effect:
    """A physical effect that can be switched on and off a parameter set.

    Parameters
    ----------
    name : str
        Registry key.
    summary : str
        One-line description.
    signature : str
        Frequency-response signature (what the effect does to the closed-loop FRFs).
    parameters : tuple of EffectParameter
        Documented parameters with units and default ranges.
    apply_fn : callable
        ``apply_fn(params, values) -> RigParams``; ``values`` holds every parameter.
    remove_fn : callable
        ``remove_fn(params) -> RigParams``: the effect switched off.
    snap_fn : callable, optional
        ``snap_fn(params, values) -> values``: the value actually realised (e.g. a sensor
        offset rounded to a shaft node); identity by default.
    read_fn : callable, optional
        ``read_fn(params) -> values or None``: the effect's current parameter values in
        ``params`` (``None`` when it is off or its values cannot be read). Fits of an
        effect the nominal already has start there, so a *moved* effect is found.
    """

    name: str
    summary: str
    signature: str
    parameters: tuple[EffectParameter, ...]
    apply_fn: Callable[[RigParams, Values], RigParams]
    remove_fn: Callable[[RigParams], RigParams]
    snap_fn: Callable[[RigParams, Values], Values] | None = field(default=None)
    read_fn: Callable[[RigParams], Values | None] | None = field(default=None)

    def current(self, params: RigParams) -> Values | None:
        """The effect's parameter values in ``params``, or ``None`` if off/unknown."""
        return self.read_fn(params) if self.read_fn is not None else None

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def parameter(self, name: str) -> EffectParameter:
        """The :class:`EffectParameter` called ``name`` (``KeyError`` lists allowed names)."""
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(f"effect {self.name!r} has no parameter {name!r}; allowed: "
                       f"{', '.join(self.parameter_names) or '(none)'}")

    def complete(self, params: RigParams, values: Mapping[str, float] | None = None,
                 rng: np.random.Generator | None = None) -> Values:
        """Check ``values``, draw the missing ones from the default ranges, snap them."""
        values = dict(values or {})
        unknown = sorted(set(values) - set(self.parameter_names))
        if unknown:
            raise ValueError(f"effect {self.name!r}: unknown parameter {unknown[0]!r}; "
                             f"allowed: {', '.join(self.parameter_names) or '(none)'}")
        rng = rng if rng is not None else np.random.default_rng(0)
        out = {p.name: float(values[p.name]) if p.name in values else p.draw(rng)
               for p in self.parameters}
        self.check_values(out)
        return self.snap_fn(params, out) if self.snap_fn else out

    def check_values(self, values: Mapping[str, float]) -> None:
        """Check given values against each parameter's physical ``bounds``.

        Raises
        ------
        ValueError
            Naming the effect, parameter, value and allowed range (in the parameter's unit).
        """
        for k, v in values.items():
            p = self.parameter(k)
            lo, hi = p.bounds
            if not math.isfinite(v):
                raise ValueError(f"effect {self.name!r}: parameter {k!r} = {v!r} is not finite; "
                                 f"give a value in [{lo:g}, {hi:g}] {p.unit}")
            if not lo <= v <= hi:
                raise ValueError(f"effect {self.name!r}: parameter {k!r} = {v:g} {p.unit} is outside "
                                 f"its physical range [{lo:g}, {hi:g}] {p.unit}; give a value inside it")

    def apply(self, params: RigParams, **values: float) -> RigParams:
        """Switch the effect on ``params`` with the given parameter values.

        Missing parameters take the middle of their default range.
        """
        mid = {p.name: (math.sqrt(p.lo * p.hi) if p.log else 0.5 * (p.lo + p.hi))
               for p in self.parameters}
        full = self.complete(params, {**mid, **values})
        return self.apply_fn(params, full)

    def remove(self, params: RigParams) -> RigParams:
        """``params`` with the effect switched off (for the nominal model)."""
        return self.remove_fn(params)


# ---------------------------------------------------------------- built-in effects
def _housing_apply(p: RigParams, v: Values) -> RigParams:
    h = replace(p.housing, enabled=True, f0_hz=v["f0_hz"], damping=v["damping"],
                modal_mass=1.0 / v["coupling"] ** 2, direction_deg=v["direction_deg"])
    return replace(p, housing=h)


def _housing_read(p: RigParams) -> Values | None:
    h = p.housing
    if not h.enabled or h.plane != 1:
        return None
    return {"f0_hz": float(h.f0_hz), "damping": float(h.damping),
            "coupling": float(1.0 / math.sqrt(h.modal_mass)),
            "direction_deg": float(h.direction_deg) % 180.0}


def _delay_apply(p: RigParams, v: Values) -> RigParams:
    return replace(p, controller=replace(p.controller, extra_delay_s=v["delay_s"]))


def _amp_apply(p: RigParams, v: Values) -> RigParams:
    return replace(p, amplifier=replace(p.amplifier, bandwidth_hz=v["corner_hz"]))


def _eddy_set(p: RigParams, corner: float | None) -> RigParams:
    return replace(p, bearing1=replace(p.bearing1, eddy_corner_hz=corner),
                   bearing2=replace(p.bearing2, eddy_corner_hz=corner))


def _seal_apply(p: RigParams, v: Values) -> RigParams:
    s = replace(p.seal, cross_coupling=True, cross_coupling_scale=v["stiffness_scale"],
                damping_scale=v["damping_scale"])
    return replace(p, seal=s)


def _seal_remove(p: RigParams) -> RigParams:
    s = replace(p.seal, cross_coupling=False, cross_coupling_scale=1.0, damping_scale=1.0)
    return replace(p, seal=s)


def _seal_read(p: RigParams) -> Values | None:
    if not p.seal.cross_coupling:
        return None
    return {"stiffness_scale": float(p.seal.cross_coupling_scale),
            "damping_scale": float(p.seal.damping_scale)}


def _axial_positions(p: RigParams) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum([e.length for e in p.elements])])


def sensor_nodes_for_offset(p: RigParams, offset_m: float) -> tuple[int, int]:
    """Shaft nodes nearest to ``offset_m`` [m] outboard of bearing 1 and bearing 2.

    *Outboard* is away from the other bearing. The offset is realised by moving the
    named nodes ``sensor1``/``sensor2`` (the model has sensors only on FE nodes).
    """
    z = _axial_positions(p)
    z1, z2 = z[p.node("bearing1")], z[p.node("bearing2")]
    sign = 1.0 if z2 > z1 else -1.0
    n1 = int(np.argmin(np.abs(z - (z1 - sign * offset_m))))
    n2 = int(np.argmin(np.abs(z - (z2 + sign * offset_m))))
    return n1, n2


def _noncolloc_snap(p: RigParams, v: Values) -> Values:
    """Mean realised offset of the snapped node pair, iterated to a fixed point.

    The mean of two asymmetric node distances can itself snap to another node pair, so
    the value is re-snapped until applying it realises the same nodes (idempotent).
    """
    z = _axial_positions(p)
    off = v["offset_m"]
    nodes = sensor_nodes_for_offset(p, off)
    for _ in range(8):
        d1 = abs(z[nodes[0]] - z[p.node("bearing1")])
        d2 = abs(z[nodes[1]] - z[p.node("bearing2")])
        off = float(0.5 * (d1 + d2))
        again = sensor_nodes_for_offset(p, off)
        if again == nodes:
            break
        nodes = again
    return {"offset_m": off}


def _noncolloc_read(p: RigParams) -> Values | None:
    if p.sensor.collocated:
        return None
    z = _axial_positions(p)
    d1 = abs(z[p.node("sensor1")] - z[p.node("bearing1")])
    d2 = abs(z[p.node("sensor2")] - z[p.node("bearing2")])
    return {"offset_m": float(0.5 * (d1 + d2))}


def _noncolloc_apply(p: RigParams, v: Values) -> RigParams:
    n1, n2 = sensor_nodes_for_offset(p, v["offset_m"])
    nodes = dict(p.nodes)
    nodes.update(sensor1=n1, sensor2=n2)
    return replace(p, nodes=tuple(sorted(nodes.items())),
                   sensor=replace(p.sensor, collocated=False))


BUILTIN: tuple[Effect, ...] = (
    Effect(
        "housing_mode", "substructure (bearing housing) mode of eq. (4)-(5)",
        "resonance/anti-resonance pair near f0_hz on the housing plane's channels",
        (EffectParameter("f0_hz", "Hz", 120.0, 600.0, "housing natural frequency",
                         bounds=(1.0, 5000.0)),
         EffectParameter("damping", "-", 0.01, 0.08, "modal damping ratio D_LG", log=True,
                         bounds=(1e-4, 1.0)),
         EffectParameter("coupling", "kg^-1/2", 0.15, 0.35,
                         "c_sub = 1 / sqrt(modal mass)", bounds=(1e-3, 10.0)),
         EffectParameter("direction_deg", "deg", 0.0, 180.0, "direction of housing motion",
                         bounds=(-360.0, 360.0))),
        _housing_apply, lambda p: replace(p, housing=replace(p.housing, enabled=False)),
        read_fn=_housing_read),
    Effect(
        "computation_delay", "extra controller computation delay",
        "phase lag linear in frequency, -360 f tau deg; crossover peak rises",
        (EffectParameter("delay_s", "s", 20e-6, 150e-6, "extra delay (at most 10 samples at 10 kHz)",
                         bounds=(0.0, 1e-3)),),
        _delay_apply,
        lambda p: replace(p, controller=replace(p.controller, extra_delay_s=0.0)),
        read_fn=lambda p: ({"delay_s": float(p.controller.extra_delay_s)}
                           if p.controller.extra_delay_s > 0 else None)),
    Effect(
        "amplifier_bandwidth", "first-order current amplifier",
        "lag -atan(f/f_c) on every channel; sensitivity peak rises",
        (EffectParameter("corner_hz", "Hz", 600.0, 2500.0, "amplifier corner frequency",
                         log=True, bounds=(10.0, 1e6)),),
        _amp_apply, lambda p: replace(p, amplifier=replace(p.amplifier, bandwidth_hz=None)),
        read_fn=lambda p: ({"corner_hz": float(p.amplifier.bandwidth_hz)}
                           if p.amplifier.bandwidth_hz is not None else None)),
    Effect(
        "eddy_current_lag", "eddy-current force lag 1/(1+sqrt(s/w_e)), rational approx.",
        "phase lag growing like sqrt(f) from low frequencies on",
        (EffectParameter("corner_hz", "Hz", 600.0, 3000.0,
                         "eddy corner frequency (below ~300 Hz rig A's loop is unstable)",
                         log=True, bounds=(10.0, 1e6)),),
        lambda p, v: _eddy_set(p, v["corner_hz"]), lambda p: _eddy_set(p, None),
        read_fn=lambda p: ({"corner_hz": float(p.bearing1.eddy_corner_hz)}
                           if p.bearing1.eddy_corner_hz is not None else None)),
    Effect(
        "seal_cross_coupling", "Lomakin seal forces with cross-coupled stiffness/damping",
        "x-y coupling of the impeller-side axes; shifted, split rotor modes",
        (EffectParameter("stiffness_scale", "-", 0.5, 2.0,
                         "factor on the cross-coupled stiffness k and damping c", log=True,
                         bounds=(0.0, 20.0)),
         EffectParameter("damping_scale", "-", 0.5, 2.0, "factor on the direct damping C",
                         log=True, bounds=(0.0, 20.0))),
        _seal_apply, _seal_remove, read_fn=_seal_read),
    Effect(
        "sensor_noncollocation", "sensor planes apart from the actuator planes",
        "changed mode-shape weights near the bending mode (zero passing a pole)",
        (EffectParameter("offset_m", "m", 0.085, 0.16,
                         "axial sensor offset outboard of each bearing, snapped to a node; "
                         "as built 0.072 m, collocated or 0.034 m destabilise the loop",
                         bounds=(0.0, 0.5)),),
        _noncolloc_apply, lambda p: replace(p, sensor=replace(p.sensor, collocated=True)),
        _noncolloc_snap, _noncolloc_read),
    Effect(
        "gyroscopic", "speed-dependent gyroscopic terms",
        "forward/backward whirl splitting, x-y coupling growing with speed",
        (EffectParameter("speed_rpm", "rpm", 1500.0, 6000.0,
                         "speed the gyroscopic terms are evaluated at (RigParams.gyro_speed_rpm)",
                         bounds=(0.0, 30000.0)),),
        lambda p, v: replace(p, gyroscopic=True, gyro_speed_rpm=v["speed_rpm"]),
        lambda p: replace(p, gyroscopic=False, gyro_speed_rpm=None),
        read_fn=lambda p: ({"speed_rpm": float(p.gyro_speed_rpm)}
                           if p.gyroscopic and p.gyro_speed_rpm is not None else None)),
)

EFFECTS: dict[str, Effect] = {e.name: e for e in BUILTIN}


def register_effect(effect: Effect, *, overwrite: bool = False) -> Effect:
    """Add a user-defined effect to :data:`EFFECTS` (same interface as the built-ins)."""
    if not isinstance(effect, Effect):
        raise TypeError(f"register_effect expects an Effect, got {type(effect).__name__}")
    if effect.name in EFFECTS and not overwrite:
        raise ValueError(f"effect {effect.name!r} is already registered (overwrite=True)")
    EFFECTS[effect.name] = effect
    return effect


def get_effect(name: str) -> Effect:
    """The registered effect ``name``; ``ValueError`` lists the allowed names."""
    try:
        return EFFECTS[name]
    except KeyError:
        raise ValueError(f"unknown effect {name!r}; allowed: {', '.join(EFFECTS)}") from None


def parse_effect_spec(spec: str) -> tuple[str, dict[str, float]]:
    """Parse ``"name"`` or ``"name:k=v,k2=v2"`` into ``(name, {k: v})`` (values in SI units).

    The name and parameter names are checked against the registry.
    """
    name, _, rest = spec.strip().partition(":")
    effect = get_effect(name.strip())
    values: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, val = item.partition("=")
        if not eq:
            raise ValueError(f"effect spec {spec!r}: {item!r} is not k=v")
        if key.strip() not in effect.parameter_names:
            _bad_param(effect, key.strip(), spec)
        try:
            values[key.strip()] = float(val)
        except ValueError:
            raise ValueError(f"effect spec {spec!r}: {key}={val!r} is not a number") from None
    return effect.name, values


def check_effect_values(name: str, values: Mapping[str, float]) -> None:
    """Check given parameter ``values`` of effect ``name`` against their physical bounds.

    The one place the bounds are checked (also called by :meth:`Effect.complete`), so a
    script can refuse an out-of-range ``--effect`` before it builds or simulates anything.
    """
    get_effect(name).check_values(values)


def _bad_param(effect: Effect, key: str, spec: str) -> None:
    raise ValueError(f"effect spec {spec!r}: unknown parameter {key!r} of {effect.name!r}; "
                     f"allowed: {', '.join(effect.parameter_names) or '(none)'}")


def apply_effects(params: RigParams, specs: Sequence[str],
                  rng: np.random.Generator | None = None) -> tuple[RigParams, list[dict]]:
    """Switch on the effects in ``specs`` (``"name[:k=v,...]"``), in order.

    Parameters not given are drawn from the documented default range by ``rng``.

    Returns
    -------
    params : RigParams
        The parameter set with the effects on.
    applied : list of dict
        ``{"name", "parameters"}`` per effect, with the realised values.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    applied = []
    for spec in specs:
        name, given = parse_effect_spec(spec)
        effect = EFFECTS[name]
        values = effect.complete(params, given, rng)
        params = effect.apply_fn(params, values)
        applied.append({"name": name, "parameters": values})
    return params, applied


def without_effects(params: RigParams, names: Sequence[str]) -> RigParams:
    """``params`` with the named effects switched off (a nominal model)."""
    for name in names:
        params = get_effect(name.strip()).remove(params)
    return params
