"""A fleet of pump units: deterministic draws from a rig's tolerance table.

A unit is identified by ``(rig, unit_id, tolerance_scale)``. Its values are drawn from
:func:`~amb_env.model.tolerances.tolerance_table` with the stream
``numpy.random.default_rng(SeedSequence([rig_code, unit_id]))`` (``rig_code`` 1 for A,
2 for B), so the same id always gives the same unit. **Unit 0 is the nominal model**:
its parameter set is the very object ``rig(name)``; so is every unit at
``tolerance_scale = 0``. Its disturbances are the nominal ones (phases drawn per run).

Splits (disjoint, deterministic by id): ``"test"`` = the ids ``5, 10, 15, ...``
(``unit_id % 5 == 0``, unit 0 excluded), ``"train"`` = every other id ``>= 1``. Unit 0,
the nominal model, belongs to neither.

API for the environment::

    from amb_env.model.fleet import Unit, fleet_units, load_unit, unit, unit_params
    u = unit("A", 7)                         # or load_unit("unit_A_7.json")
    model = build_model(u.params, "wear", 0.5, speed_rpm=2500, flow_m3h=18, temperature_c=40)
    cfg = u.disturbances.config(DisturbanceConfig())   # the unit's unbalance and runout
    params = unit_params("A", 7, tolerance_scale=0.5)  # RigParams only

:func:`~amb_env.model.build.build_model` takes a unit's parameters like any
``RigParams``: direct closed-loop assembly on one BLAS thread, the controller
discretised once for all units, the Ritz basis once per unit, memory and disk cache
(kind ``"model"``) keyed on the parameters. A new unit's first episode (reference + one
fault at one severity) builds in ~0.1 s CPU, 0.5-0.8 s wall on the loaded 2-core
machine (``scripts/fleet_report.py``, ``new_unit_first_episode_s``). Operating points
carry the water temperature: pass ``temperature_c`` (``OperatingPoint.temperature_c``)
to ``build_model`` wherever a model is built for one.
Saved units are JSON (:meth:`Unit.save`, :func:`load_unit`): the identity and the drawn
values; the parameters are re-derived from the rig on load. A unit can also carry catalog
effects (:func:`with_effects`, key ``effects``: specs ``"name[:k=v,...]"`` of
:mod:`amb_env.model.effects`, applied on top of the drawn values), e.g. a unit with an
eddy-current lag the nominal model lacks (the transfer benchmark's hidden-effect condition).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from amb_env._io import atomic_write_text
from amb_env.model.rigs import RIGS, RigParams, rig
from amb_env.model.tolerances import UnitDisturbances, apply_values, draw_values, nominal_values, tolerance_table

__all__ = ["SPLITS", "TEST_EVERY", "Unit", "fleet_units", "load_unit", "split_of", "unit", "unit_ids",
           "unit_params", "with_effects"]

SPLITS = ("train", "test")
TEST_EVERY = 5  # test split: unit ids divisible by this (unit 0 excluded)
FORMAT = "amb-fault-gym unit"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Unit:
    """One pump unit of a rig's fleet.

    Parameters
    ----------
    rig : str
        ``"A"`` or ``"B"``.
    unit_id : int
        Identifier ``>= 0`` (0: the nominal model).
    tolerance_scale : float
        Factor on every spread of the table (0: nominal, 1: the table).
    values : tuple of (str, float)
        The drawn value of every tolerance row, in table order [row's unit].
    params : RigParams
        The unit's parameter set.
    disturbances : UnitDisturbances
        The unit's unbalance and runout.
    effects : tuple of str
        Catalog effect specs applied on top of the drawn values (:func:`with_effects`;
        empty for a plain fleet unit).
    """

    rig: str
    unit_id: int
    tolerance_scale: float
    values: tuple[tuple[str, float], ...]
    params: RigParams
    disturbances: UnitDisturbances
    effects: tuple[str, ...] = ()

    @property
    def deviations(self) -> dict[str, float]:
        """Relative deviation ``value / nominal - 1`` per row [-] (rows with nominal 0,
        the phases: the value itself [rad])."""
        nom = nominal_values(self.rig)
        return {k: (v / nom[k] - 1.0 if nom[k] != 0 else v) for k, v in self.values}

    @property
    def split(self) -> str | None:
        """``"train"``, ``"test"`` or ``None`` (unit 0)."""
        return split_of(self.unit_id)

    def to_json(self) -> str:
        """The unit as a JSON document (identity and drawn values)."""
        doc = dict(format=FORMAT, version=FORMAT_VERSION, rig=self.rig, unit_id=self.unit_id,
                   tolerance_scale=self.tolerance_scale, values=dict(self.values))
        if self.effects:
            doc["effects"] = list(self.effects)
        return json.dumps(doc, indent=1, allow_nan=False) + "\n"

    def save(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_json` to ``path`` atomically; returns the path."""
        return atomic_write_text(path, self.to_json())


def _check_id(unit_id: object) -> int:
    if isinstance(unit_id, bool) or not isinstance(unit_id, (int, np.integer)) or unit_id < 0:
        raise ValueError(f"unit_id = {unit_id!r}: must be an integer >= 0 (0 = the nominal model)")
    return int(unit_id)


def _check_rig(name: object) -> str:
    if name not in RIGS:
        raise ValueError(f"rig = {name!r}: unknown rig; allowed values are {RIGS}")
    return str(name)


def _make(rig_name: str, unit_id: int, scale: float, values: dict[str, float]) -> Unit:
    nominal = rig(rig_name)
    if unit_id == 0 or scale == 0:
        nom = nominal_values(rig_name)
        return Unit(rig_name, unit_id, scale, tuple(nom.items()), nominal, UnitDisturbances())
    params, dist = apply_values(nominal, values)
    return Unit(rig_name, unit_id, scale, tuple(values.items()), params, dist)


@lru_cache(maxsize=1024)
def unit(rig_name: str, unit_id: int, tolerance_scale: float = 1.0) -> Unit:
    """Unit ``unit_id`` of rig ``rig_name``'s fleet (deterministic; unit 0 = nominal).

    Raises
    ------
    ValueError
        Unknown rig, a negative or non-integer id, a negative or non-finite scale.
    """
    rig_name, unit_id = _check_rig(rig_name), _check_id(unit_id)
    scale = float(tolerance_scale)
    rng = np.random.default_rng(np.random.SeedSequence([RIGS.index(rig_name) + 1, unit_id]))
    values = draw_values(rig_name, rng, scale)
    return _make(rig_name, unit_id, scale, values)


def with_effects(u: Unit, specs: tuple[str, ...] | list[str]) -> Unit:
    """``u`` with catalog effects switched on (specs ``"name[:k=v,...]"``; parameters not
    given take the middle of their default range, :meth:`~amb_env.model.effects.Effect.apply`).

    Raises
    ------
    ValueError
        An unknown effect or parameter, or a value outside the parameter's physical range.
    """
    from amb_env.model.effects import get_effect, parse_effect_spec

    params = u.params
    for spec in specs:
        name, given = parse_effect_spec(spec)
        params = get_effect(name).apply(params, **given)
    return Unit(u.rig, u.unit_id, u.tolerance_scale, u.values, params, u.disturbances, u.effects + tuple(specs))


def unit_params(rig_name: str, unit_id: int, tolerance_scale: float = 1.0) -> RigParams:
    """The :class:`RigParams` of :func:`unit` (``rig(rig_name)`` itself for unit 0)."""
    return unit(rig_name, unit_id, tolerance_scale).params


def split_of(unit_id: int) -> str | None:
    """Split of an id: ``"test"`` if divisible by :data:`TEST_EVERY`, else ``"train"``; 0: ``None``."""
    unit_id = _check_id(unit_id)
    if unit_id == 0:
        return None
    return "test" if unit_id % TEST_EVERY == 0 else "train"


def unit_ids(split: str, n: int, start: int = 0) -> list[int]:
    """The first ``n`` ids of ``split`` after skipping ``start`` of them."""
    if split not in SPLITS:
        raise ValueError(f"split = {split!r}: allowed values are {SPLITS}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n = {n!r}: must be an integer >= 0 (number of units)")
    if split == "test":
        return [TEST_EVERY * (k + 1) for k in range(start, start + n)]
    ids: list[int] = []
    k = 1
    while len(ids) < start + n:
        if k % TEST_EVERY:
            ids.append(k)
        k += 1
    return ids[start:]


def fleet_units(rig_name: str, split: str, n: int, tolerance_scale: float = 1.0) -> list[Unit]:
    """The first ``n`` units of a split (see the module docstring)."""
    return [unit(rig_name, i, tolerance_scale) for i in unit_ids(split, n)]


def _unit_error(path: object, key: str, value: object, rule: str) -> ValueError:
    return ValueError(f"unit file {path}: key {key!r} = {value!r}: {rule}. Fix: write the file with Unit.save "
                      "or correct that key")


def _number(doc: dict, key: str, path: object, prefix: str = "") -> float:
    v = doc.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _unit_error(path, prefix + key, v, "expected a finite number")
    return float(v)


def _header(doc: object, path: object) -> tuple[str, int, float]:
    """``(rig, unit_id, tolerance_scale)`` of a unit document, checked."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise _unit_error(path, "format", got, f"expected {FORMAT!r}")
    if doc.get("version") != FORMAT_VERSION:
        raise _unit_error(path, "version", doc.get("version"), f"expected {FORMAT_VERSION}")
    if doc.get("rig") not in RIGS:
        raise _unit_error(path, "rig", doc.get("rig"), f"expected one of {RIGS}")
    uid = doc.get("unit_id")
    if isinstance(uid, bool) or not isinstance(uid, int) or uid < 0:
        raise _unit_error(path, "unit_id", uid, "expected an integer >= 0")
    scale = _number(doc, "tolerance_scale", path)
    if scale < 0:
        raise _unit_error(path, "tolerance_scale", scale, "expected >= 0")
    return doc["rig"], uid, scale


def _values(doc: dict, rig_name: str, uid: int, scale: float, path: object) -> dict[str, float]:
    """The ``values`` object of a unit document: every row of the table, numbers only."""
    raw = doc.get("values")
    if not isinstance(raw, dict):
        raise _unit_error(path, "values", raw, "expected an object {parameter: value}")
    names = [t.parameter for t in tolerance_table(rig_name)]
    for key in raw:
        if key not in names:
            raise _unit_error(path, f"values.{key}", raw[key], f"not a tolerance row of rig {rig_name}")
    missing = [k for k in names if k not in raw]
    if missing:
        raise _unit_error(path, f"values.{missing[0]}", None, f"missing ({len(missing)} rows missing)")
    values = {k: _number(raw, k, path, "values.") for k in names}
    nominal = nominal_values(rig_name)
    if (uid == 0 or scale == 0) and values != nominal:
        bad = next(k for k in names if values[k] != nominal[k])
        raise _unit_error(path, f"values.{bad}", values[bad], "unit 0 and tolerance_scale 0 are the nominal "
                          "model; its values must be the nominal ones")
    return values


def load_unit(path: str | os.PathLike) -> Unit:
    """Read a unit written by :meth:`Unit.save`, or a twin (:mod:`amb_env.model.twin`, unit id -1).

    Raises
    ------
    ValueError
        Not JSON, another format or version, a missing or malformed key, a value row that
        is not in the rig's table or is missing; the message names the file and the key.
    """
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"unit file {path}: cannot read JSON ({exc}). Fix: pass a file written by "
                         "Unit.save") from None
    from amb_env.model.twin import TWIN_UNIT_ID, is_twin, load_twin

    if is_twin(doc):  # a calibrated twin of the discrepancy workflow is a unit too
        tw = load_twin(path)
        return Unit(tw.doc["rig"], TWIN_UNIT_ID, 1.0, tuple(tw.doc["values"].items()), tw.params,
                    UnitDisturbances())
    rig_name, uid, scale = _header(doc, path)
    values = _values(doc, rig_name, uid, scale, path)
    effects = doc.get("effects", [])
    if not isinstance(effects, list) or not all(isinstance(e, str) for e in effects):
        raise _unit_error(path, "effects", effects, 'expected a list of effect specs "name[:k=v,...]"')
    try:
        return with_effects(_make(rig_name, uid, scale, values), effects)
    except ValueError as exc:  # a component refused a value (e.g. a negative gap)
        raise ValueError(f"unit file {path}: {exc}") from None
