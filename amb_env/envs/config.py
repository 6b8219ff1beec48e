"""Validated configuration of the AMB pump environments (the ``gym.make`` kwargs).

Every kwarg is checked by one entry of :data:`FIELD_CHECKS` (field -> checker): the
checker refuses a wrong type (a bool where a number is expected, a string for a number,
NaN or inf) or a value out of range with a ``ValueError`` naming the kwarg, the value and
what is allowed, and returns the normalised value. Checks across fields (a range must
contain a point of the model grid) follow in :meth:`EnvConfig._check_grids`; ``ideal=True``
then sets the world kwargs to :data:`IDEAL_WORLD`. A new kwarg is a new dataclass field
plus one table entry. ``reset(options=...)`` is checked key by key, before any draw, by
:meth:`EnvConfig.check_options` (the world keys :data:`WORLD_OPTIONS` only in a fleet world).
"""

from __future__ import annotations

import difflib
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any

import numpy as np

from amb_env.channels import ALL_STATES, COMPONENT_FAULTS, FAULT_STATES
from amb_env.envs.costs import CostConfig
from amb_env.model.fleet import SPLITS
from amb_env.model.rigs import REFERENCE_TEMPERATURE_C, RIGS
from amb_env.model.rigs import rig as rig_params
from amb_env.model.variants import FLOW_GRID_REL, SEVERITY_GRID, SPEED_GRID_RPM

FAULTS = FAULT_STATES[1:]
#: Faults an ``unknown_menu`` may hold: the test-only component faults, and menu faults
#: (held out of ``fault_menu`` for a leave-one-out evaluation).
UNKNOWN_FAULTS = (*COMPONENT_FAULTS, *FAULTS)
FEATURES = ("multi_model", "transfer_factor", "raw", "current_factor", "coil_impedance")
#: The paper's periodic multi-model bank needs a test signal periodic in the block.
TEST_SIGNALS = ("multisine",)
RAW_DECIMATIONS = (1, 2, 5, 10, 25, 50)
#: Water temperatures an episode can draw [degC] (the plant is built per level).
TEMPERATURE_GRID_C: tuple[float, ...] = tuple(float(t) for t in range(10, 61, 10))
#: The realistic world of ``AMBPump-v1`` (kwargs on top of the defaults, the ideal world).
FLEET_WORLD: dict[str, Any] = dict(unit="random", flow_range_rel=(0.5, 1.3), temperature_range_c=(10.0, 60.0))
IDEAL_WORLD: dict[str, Any] = dict(unit=None, flow_range_rel=(1.0, 1.0),
                   temperature_range_c=(REFERENCE_TEMPERATURE_C, REFERENCE_TEMPERATURE_C))
#: ``reset(options=...)`` keys of the scenario.
SCENARIO_OPTIONS = ("fault", "severity", "onset_s", "ramp_s", "speed_rpm")
#: ``reset(options=...)`` keys of the world (fleet worlds only: ``unit``, ``flow_range_rel``, ...).
WORLD_OPTIONS = ("unit", "flow_m3h", "temperature_c")
#: ``reset(options=...)`` keys.
OPTION_KEYS = (*SCENARIO_OPTIONS, *WORLD_OPTIONS)


def _bad(name: str, value: object, allowed: str) -> ValueError:
    return ValueError(f"{name} = {value!r}: {allowed}")


def _scalar(value: object) -> object:
    """A 0-d numpy array as its scalar (anything else as it is)."""
    return value[()] if isinstance(value, np.ndarray) and value.shape == () else value


def is_int(value: object) -> bool:
    """A Python or numpy integer (or 0-d integer array), not a bool."""
    value = _scalar(value)
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def number(name: str, value: Any, lo: float = -math.inf, hi: float = math.inf, *, open_lo: bool = False,
           unit: str = "") -> float:
    """``value`` as a float after checking it is a finite number in ``[lo, hi]`` (``(lo, hi]``)."""
    if hi == math.inf:
        rule = "must be a finite number" + ("" if lo == -math.inf else f" {'>' if open_lo else '>='} {lo:g}{unit}")
    else:
        rule = f"must be a finite number in {'(' if open_lo else '['}{lo:g}, {hi:g}]{unit}"
    numeric = is_int(value) or isinstance(_scalar(value), float | np.floating)
    if not numeric:
        raise _bad(name, value, f"{rule}, not a {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v) or not (lo < v if open_lo else lo <= v) or v > hi:
        raise _bad(name, value, rule)
    return v


def integer(name: str, value: Any, lo: int, hi: float = math.inf) -> int:
    """``value`` as an int after checking it is an integer (not a bool) in ``[lo, hi]``."""
    rule = f"must be an integer >= {lo}" if hi == math.inf else f"must be an integer in [{lo}, {hi:g}]"
    if not is_int(value):
        raise _bad(name, value, f"{rule}, not a {type(value).__name__}")
    if not lo <= int(value) <= hi:
        raise _bad(name, value, rule)
    return int(value)


def _pair(lo: float, hi: float, unit: str = "") -> Callable[[str, object], tuple[float, float]]:
    def check(name: str, value: Any) -> tuple[float, float]:
        rule = f"must be a (low, high) pair of finite numbers with {lo:g} <= low <= high <= {hi:g}{unit}"
        if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != 2:
            raise _bad(name, value, rule)
        a, b = (number(f"{name}[{k}]", v, lo, hi, unit=unit) for k, v in enumerate(value))
        if a > b:
            raise _bad(name, value, rule)
        return a, b
    return check


def _choice(allowed: tuple) -> Callable[[str, object], Any]:
    def check(name: str, value: object) -> Any:
        if not isinstance(value, type(allowed[0])) or isinstance(value, bool) or value not in allowed:
            raise _bad(name, value, f"allowed values are {allowed}")
        return value
    return check


def _subset(allowed: tuple[str, ...], what: str) -> Callable[[str, object], tuple[str, ...]]:
    def check(name: str, value: object) -> tuple[str, ...]:
        items = (value,) if isinstance(value, str) else value
        if not isinstance(items, tuple | list) or not items or any(
                not isinstance(v, str) or v not in allowed for v in items) or (
                what == "distinct" and len(set(items)) != len(items)):
            raise _bad(name, value, f"must be a non-empty{' distinct' if what == 'distinct' else ''} "
                       f"subset of {allowed} (a str or a tuple of str)")
        return tuple(items)
    return check


def _unknown_menu(name: str, value: object) -> tuple[str, ...]:
    if value is None or (isinstance(value, tuple | list) and not value):
        return ()
    return _subset(UNKNOWN_FAULTS, "distinct")(name, value)


def _flag(name: str, value: object) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise _bad(name, value, "must be True or False")
    return bool(value)


def _model(name: str, value: object) -> str | None:
    if value is None or value == "nominal":
        return None
    if not isinstance(value, str | os.PathLike):
        raise _bad(name, value, "must be None or 'nominal' (detectors on the nominal model), or the path (str) "
                   "of an augmented model JSON or a unit JSON")
    path = os.fspath(value)
    if not os.path.isfile(path):
        raise _bad(name, value, "no such file; pass the twin.json or augmented_model.json written by "
                   "scripts/discrepancy.py --out DIR, or a unit JSON written by Unit.save")
    return path


def _blas(name: str, value: object) -> int | None:
    return None if value is None else integer(name, value, 1)


def _unit(name: str, value: object, *, random_ok: bool = True) -> int | str | None:
    """A ``unit`` kwarg (or reset option): None, an id >= 0, ``"random"`` or a unit file."""
    rule = ("must be None (the nominal model), a unit id >= 0, " + ("'random' (a unit per episode from "
            "fleet_split) " if random_ok else "") + "or the path of a unit JSON written by Unit.save")
    value = _scalar(value)
    if value is None or (random_ok and value == "random"):
        return None if value is None else "random"
    if is_int(value):
        return integer(name, value, 0)
    if not isinstance(value, str | os.PathLike) or os.fspath(value) in ("", "random"):
        raise _bad(name, value, f"{rule}, not a {type(value).__name__}" if not isinstance(value, str) else rule)
    path = os.fspath(value)
    if not os.path.isfile(path):
        raise _bad(name, value, f"no such file; {rule}")
    return path


#: How a fleet world's plant follows flow and temperature: ``"first_order"`` (the default: exact
#: models per unit, variant, speed and part of the operating box, then their first-order
#: operating-point models, :mod:`amb_env.model.op_sensitivity`, checked on every channel block
#: against the unreduced loop; parts that fail are built exactly) or ``"exact"`` (an exact build
#: per operating point, 60-90 ms each; the reference for tests and comparisons).
OPERATING_MODELS = ("first_order", "exact")

#: One checker per kwarg: ``check(name, value) -> normalised value`` (raises ValueError).
FIELD_CHECKS: dict[str, Callable[[str, Any], Any]] = {
    "rig": _choice(RIGS),
    "episode_blocks": lambda n, v: integer(n, v, 1),
    "fault_menu": _subset(FAULTS, "any"),
    "unknown_menu": _unknown_menu,
    "unknown_action": _flag,
    "p_no_fault": lambda n, v: number(n, v, 0.0, 1.0),
    "severity_range": _pair(0.0, 1.0),
    "speed_range_rpm": _pair(SPEED_GRID_RPM[0], SPEED_GRID_RPM[-1], " rpm"),
    "onset_range_s": _pair(0.0, 1e6, " s"),
    "p_incipient": lambda n, v: number(n, v, 0.0, 1.0),
    "ramp_range_s": _pair(0.0, 1e6, " s"),
    "test_signal": _choice(TEST_SIGNALS),
    "test_amplitude_a": lambda n, v: number(n, v, 0.0, open_lo=True, unit=" A"),
    "test_seed": lambda n, v: integer(n, v, 0),
    "noise_scale": lambda n, v: number(n, v, 0.0),
    "features": _subset(FEATURES, "distinct"),
    "flatten": _flag,
    "tf_format": _choice(("re_im", "mag_phase")),
    "raw_decimation": lambda n, v: _choice(RAW_DECIMATIONS)(n, integer(n, v, 1)),
    "average_blocks": lambda n, v: integer(n, v, 1, 100),
    "costs": lambda n, v: CostConfig.from_kwarg(v),
    "model": _model,
    "unit": _unit,
    "fleet_split": _choice(SPLITS),
    "fleet_size": lambda n, v: integer(n, v, 1),
    "tolerance_scale": lambda n, v: number(n, v, 0.0),
    "flow_range_rel": _pair(FLOW_GRID_REL[0], FLOW_GRID_REL[-1], " x nominal flow"),
    "temperature_range_c": _pair(TEMPERATURE_GRID_C[0], TEMPERATURE_GRID_C[-1], " degC"),
    "ideal": _flag,
    "operating_model": _choice(OPERATING_MODELS),
    "blas_threads": _blas,
    "malloc_tuning": _flag,
}


@dataclass(frozen=True)
class EnvConfig:
    """Everything an episode depends on. See :class:`amb_env.envs.AMBPumpEnv` for meanings."""

    rig: str = "A"
    episode_blocks: int = 60
    fault_menu: tuple[str, ...] = FAULTS
    unknown_menu: tuple[str, ...] = ()
    unknown_action: bool = False
    p_no_fault: float = 0.25
    severity_range: tuple[float, float] = (0.2, 1.0)
    speed_range_rpm: tuple[float, float] = (2000.0, 3000.0)
    onset_range_s: tuple[float, float] = (0.25, 1.5)
    p_incipient: float = 0.3
    ramp_range_s: tuple[float, float] = (0.25, 1.0)
    test_signal: str = "multisine"
    test_amplitude_a: float = 0.25
    test_seed: int = 0
    noise_scale: float = 1.0
    features: tuple[str, ...] = ("multi_model", "transfer_factor")
    flatten: bool = False
    tf_format: str = "re_im"
    raw_decimation: int = 10
    average_blocks: int = 4
    costs: CostConfig = field(default_factory=CostConfig)
    model: str | None = None
    unit: int | str | None = None
    fleet_split: str = "train"
    fleet_size: int = 8
    tolerance_scale: float = 1.0
    flow_range_rel: tuple[float, float] = IDEAL_WORLD["flow_range_rel"]
    temperature_range_c: tuple[float, float] = IDEAL_WORLD["temperature_range_c"]
    ideal: bool = False
    operating_model: str = "first_order"
    blas_threads: int | None = 1
    malloc_tuning: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, FIELD_CHECKS[f.name](f.name, getattr(self, f.name)))
        self._check_menus()
        self._check_grids()
        if self.ideal:  # the nominal plant at the nominal point, whatever the fleet kwargs say
            for name, value in IDEAL_WORLD.items():
                object.__setattr__(self, name, value)

    @classmethod
    def from_kwargs(cls, kwargs: Mapping[str, Any]) -> EnvConfig:
        """The config of ``gym.make`` kwargs: lists (JSON, YAML) become tuples; an unknown
        kwarg raises ``TypeError`` naming it, the closest known one and all of them."""
        known = [f.name for f in fields(cls)]
        for k in kwargs:
            if k not in known:
                close = difflib.get_close_matches(k, known, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise TypeError(f"unknown environment kwarg {k!r}{hint}; known kwargs: {', '.join(known)}")
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}
        return cls(**values)

    def _check_menus(self) -> None:
        both = sorted(set(self.fault_menu) & set(self.unknown_menu))
        if both:
            raise _bad("unknown_menu", self.unknown_menu, f"shares {both} with fault_menu = {self.fault_menu}; "
                       "a fault is either in the training menu or held out, not both")

    @property
    def episode_menu(self) -> tuple[str, ...]:
        """Faults an episode draws: ``fault_menu``, then ``unknown_menu`` (test-only)."""
        return (*self.fault_menu, *self.unknown_menu)

    @property
    def novel_states(self) -> tuple[int, ...]:
        """Indices into :data:`~amb_env.channels.ALL_STATES` outside the detectors' menu:
        the component faults and ``unknown_menu`` (scored right only as ``unknown``)."""
        menu = ("reference", *self.fault_menu)
        return tuple(k for k, s in enumerate(ALL_STATES) if s not in menu and (
            s in COMPONENT_FAULTS or s in self.unknown_menu))

    def _check_grids(self) -> None:
        if self.severity_range[0] <= 0:
            raise _bad("severity_range", self.severity_range, "severities must be in (0, 1]")
        if not self.severity_levels:
            raise _bad("severity_range", self.severity_range, f"contains no level of the severity grid "
                       f"{SEVERITY_GRID} (faults are simulated on it); widen the range to include one")
        if not self.speeds_rpm:
            lo, hi = self.speed_range_rpm
            below = max(s for s in SPEED_GRID_RPM if s < lo)
            above = min(s for s in SPEED_GRID_RPM if s > hi)
            raise _bad("speed_range_rpm", self.speed_range_rpm, f"contains no speed of the model grid "
                       f"{SPEED_GRID_RPM} rpm (steps of {SPEED_GRID_RPM[1] - SPEED_GRID_RPM[0]:g} rpm); "
                       f"use e.g. ({below:g}, {above:g}), ({below:g}, {below:g}) or ({above:g}, {above:g})")
        for name, grid, what in (("flow_range_rel", self.flows_rel, f"{FLOW_GRID_REL} x nominal flow"),
                                 ("temperature_range_c", self.temperatures_c, f"{TEMPERATURE_GRID_C} degC")):
            if not grid:
                raise _bad(name, getattr(self, name), f"contains no level of the grid {what} (the plant is "
                           "built on it); widen the range to include one")

    @property
    def fleet(self) -> bool:
        """True when episodes leave the ideal world (a unit, another flow or temperature):
        the plant variants are then built per episode (:class:`~amb_env.envs.core.PumpBatch`)."""
        return not (self.unit is None and self.flows_rel == (1.0,)
                    and self.temperatures_c == (REFERENCE_TEMPERATURE_C,))

    @property
    def flows_rel(self) -> tuple[float, ...]:
        """Grid flows an episode can draw, relative to the nominal flow [-]."""
        return grid_in(FLOW_GRID_REL, self.flow_range_rel)

    @property
    def temperatures_c(self) -> tuple[float, ...]:
        """Grid water temperatures an episode can draw [degC]."""
        return grid_in(TEMPERATURE_GRID_C, self.temperature_range_c)

    @staticmethod
    def severity_levels_for(rng: tuple[float, float]) -> tuple[float, ...]:
        return grid_in(SEVERITY_GRID, rng)

    @cached_property
    def severity_levels(self) -> tuple[float, ...]:
        """Grid severities an episode can draw (faults are simulated on this grid)."""
        return self.severity_levels_for(self.severity_range)

    @cached_property
    def speeds_rpm(self) -> tuple[float, ...]:
        """Grid speeds an episode can draw (at least one: checked at construction)."""
        return grid_in(SPEED_GRID_RPM, self.speed_range_rpm)

    @cached_property
    def flows_m3h(self) -> tuple[float, ...]:
        """Grid flows an episode can draw [m^3/h] (:attr:`flows_rel` x the rig's nominal flow)."""
        return flow_grid_m3h(rig_params(self.rig).nominal.flow_m3h, self.flows_rel)

    def check_options(self, options: object) -> dict[str, Any]:
        """``reset(options=...)`` checked key by key; returns the normalised options.

        ``fault`` is ``"reference"`` or a fault of ``fault_menu``; ``severity`` a level of
        :attr:`severity_levels`; ``onset_s``, ``ramp_s`` finite >= 0 [s]; ``speed_rpm`` one
        of :attr:`speeds_rpm` [rpm]. With ``fault="reference"`` the severity, onset and
        ramp are not used. In a fleet world (:attr:`fleet`) also ``unit`` (None, an id
        >= 0 or a unit file), ``flow_m3h`` one of :attr:`flows_m3h` [m^3/h] and
        ``temperature_c`` one of :attr:`temperatures_c` [degC] (returned as the grid value);
        the ideal world refuses them.
        """
        if options is None:
            return {}
        if not isinstance(options, Mapping):
            raise _bad("reset options", options, f"must be a dict with keys from {OPTION_KEYS}, or None")
        unknown = sorted(set(options) - set(OPTION_KEYS), key=str)
        if unknown:
            close = difflib.get_close_matches(str(unknown[0]), OPTION_KEYS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"reset options: unknown key {unknown[0]!r}{hint}; allowed keys are {OPTION_KEYS}")
        out: dict[str, Any] = {}
        for key, value in options.items():
            name = f"reset options: {key}"
            if key in WORLD_OPTIONS:
                out[key] = self._check_world_option(name, key, value)
            elif key == "fault":
                out[key] = _choice(("reference", *self.episode_menu))(name, value)
            elif key in ("severity", "speed_rpm"):
                grid = self.severity_levels if key == "severity" else self.speeds_rpm
                v = number(name, value)
                if not any(abs(v - g) < 1e-9 for g in grid):
                    raise _bad(name, value, f"allowed values are {grid} (the configured grid; see "
                               f"{'severity_range' if key == 'severity' else 'speed_range_rpm'})")
                out[key] = v
            else:
                out[key] = number(name, value, 0.0, unit=" s")
        return out

    def _check_world_option(self, name: str, key: str, value: object) -> Any:
        """One world option (``unit``, ``flow_m3h``, ``temperature_c``), normalised."""
        if not self.fleet:
            raise _bad(name, value, "needs a fleet world; the ideal world (AMBPump-v0, ideal=True) has the "
                       "nominal plant at nominal flow and temperature. Fix: use AMBPump-v1, or pass unit / "
                       "flow_range_rel / temperature_range_c")
        if key == "unit":
            return _unit(name, value, random_ok=False)
        grid, unit_name, kwarg = ((self.flows_m3h, "m^3/h", "flow_range_rel") if key == "flow_m3h"
                                  else (self.temperatures_c, "degC", "temperature_range_c"))
        v = number(name, value, unit=f" {unit_name}")
        for g in grid:
            if abs(v - g) <= 1e-9 * max(1.0, abs(g)):
                return g
        raise _bad(name, value, f"allowed values are {grid} {unit_name} (the configured grid; widen {kwarg} "
                   "to allow more)")


def grid_in(grid: tuple[float, ...], rng: tuple[float, float]) -> tuple[float, ...]:
    """The points of ``grid`` in the closed range ``rng`` = (low, high) (1e-9 slack)."""
    return tuple(g for g in grid if rng[0] - 1e-9 <= g <= rng[1] + 1e-9)


def flow_grid_m3h(q_nominal_m3h: float, flows_rel: tuple[float, ...]) -> tuple[float, ...]:
    """Grid flows [m^3/h]: ``flows_rel`` [-] x the nominal flow ``q_nominal_m3h`` [m^3/h]."""
    return tuple(round(r * q_nominal_m3h, 9) for r in flows_rel)
