"""The twin: a calibrated model of one unit, saved by the discrepancy workflow.

A twin file (JSON, written atomically, no pickle) holds

* ``rig``, ``nominal_without``: the nominal model the workflow started from;
* ``values``: the calibrated value of every tolerance row that acts on the response
  (``{parameter: value}`` in the rows' SI units, :mod:`amb_env.model.tolerances`);
* ``calibrated``: the same rows with nominal, 95 % interval, prior spread and whether
  the record identified them (``identifiable: false`` = prior only);
* ``effects``: the named effects ``[{"name", "parameters"}]`` (applied after ``values``);
* ``operating_point``: speed of the record and the flow / water temperature used;
* ``source``: the record it came from (path, SHA-256) and the gaps before, after
  calibration and after naming; ``arrays``: the name of the sibling ``.npz`` with the
  observation and the calibrated response (optional, plain arrays).

The environment reads it both ways: ``gym.make("amb_env/AMBPump-v1", model=FILE)`` builds
the detectors on :attr:`Twin.params`, ``unit=FILE`` simulates it
(:func:`amb_env.model.fleet.load_unit` reads a twin as a unit of id :data:`TWIN_UNIT_ID`
with the nominal unit disturbances). :func:`load_twin` refuses a
malformed file with a :class:`TwinFileError` naming the file, the key and the fix.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from amb_env._io import atomic_write_text
from amb_env.model.rigs import RIGS, RigParams, rig
from amb_env.model.tolerances import apply_values, tolerance_table

FORMAT = "amb-fault-gym/twin"
VERSION = 1
TWIN_UNIT_ID = -1  # the unit id a twin reports in ``info`` (not a fleet id)
KEYS = ("format", "version", "rig", "nominal_without", "values", "calibrated", "effects", "operating_point",
        "source", "arrays")
_FIX = "write the file with amb_env.model.twin.save_twin (scripts/discrepancy.py --out DIR writes twin.json)"


class TwinFileError(ValueError):
    """A twin file is malformed; names the file, the key and the fix."""

    def __init__(self, path: object, key: str, found: object, rule: str) -> None:
        self.path, self.key = str(path), key
        super().__init__(f"twin file {path}: key {key!r} = {str(found)[:200]}: {rule}. Fix: {_FIX}")


@dataclass(frozen=True)
class Twin:
    """A loaded twin: the document and the calibrated parameter set."""

    path: Path
    doc: dict
    params: RigParams


def save_twin(path: str | os.PathLike, rig_name: str, nominal_without: list[str], values: dict[str, float],
              calibrated: list[dict], effects: list[dict], operating_point: dict, source: dict,
              arrays: str | None = None) -> Path:
    """Write a twin file atomically (see the module docstring for the keys); returns the path."""
    doc = {"format": FORMAT, "version": VERSION, "rig": rig_name, "nominal_without": list(nominal_without),
           "values": {k: float(v) for k, v in values.items()}, "calibrated": calibrated,
           "effects": [{"name": e["name"], "parameters": dict(e["parameters"])} for e in effects],
           "operating_point": operating_point, "source": source, "arrays": arrays}
    return atomic_write_text(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")


def is_twin(doc: object) -> bool:
    """Whether a parsed JSON document claims to be a twin."""
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def _finite(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check(path: Path, doc: object) -> dict:
    if not isinstance(doc, dict):
        raise TwinFileError(path, "(top level)", type(doc).__name__, "expected a JSON object")
    for key, ok, rule in (
            ("format", doc.get("format") == FORMAT, f"expected {FORMAT!r}"),
            ("version", doc.get("version") == VERSION, f"expected {VERSION}"),
            ("rig", doc.get("rig") in RIGS, f"expected one of {RIGS}"),
            ("nominal_without", isinstance(doc.get("nominal_without"), list)
             and all(isinstance(n, str) for n in doc.get("nominal_without", [])), "expected a list of effect names"),
            ("values", isinstance(doc.get("values"), dict), "expected an object {parameter: value}"),
            ("effects", isinstance(doc.get("effects"), list), 'expected a list of {"name", "parameters"} objects')):
        if not ok:
            raise TwinFileError(path, key, repr(doc.get(key, "(missing)")), rule)
    unknown = sorted(set(doc) - set(KEYS))
    if unknown:
        raise TwinFileError(path, unknown[0], repr(doc[unknown[0]]), f"unknown key; allowed keys are {KEYS}")
    rows = {t.parameter for t in tolerance_table(doc["rig"])}
    for k, v in doc["values"].items():
        if k not in rows:
            raise TwinFileError(path, f"values.{k}", v, f"not a tolerance row of rig {doc['rig']}")
        if not _finite(v):
            raise TwinFileError(path, f"values.{k}", repr(v), "expected a finite number (the row's SI unit)")
    return doc


def _params(path: Path, doc: dict) -> RigParams:
    from amb_env.model.effects import EFFECTS, without_effects

    for n in doc["nominal_without"]:
        if n not in EFFECTS:
            raise TwinFileError(path, "nominal_without", n, f"unknown effect; allowed: {tuple(EFFECTS)}")
    params = without_effects(rig(doc["rig"]), doc["nominal_without"])
    try:
        params, _ = apply_values(params, doc["values"])
    except ValueError as exc:
        raise TwinFileError(path, "values", exc, "a value the component refuses") from None
    for k, e in enumerate(doc["effects"]):
        key = f"effects[{k}]"
        if not (isinstance(e, dict) and set(e) == {"name", "parameters"} and isinstance(e["parameters"], dict)):
            raise TwinFileError(path, key, repr(e), 'expected {"name": <effect>, "parameters": {<name>: <number>}}')
        effect = EFFECTS.get(e["name"]) if isinstance(e["name"], str) else None
        if effect is None:
            raise TwinFileError(path, f"{key}.name", repr(e["name"]), f"unknown effect; allowed: {tuple(EFFECTS)}")
        bad = [n for n, v in e["parameters"].items() if not _finite(v)]
        missing = sorted(set(effect.parameter_names) ^ set(e["parameters"]))
        if bad or missing:
            name = (bad or missing)[0]
            raise TwinFileError(path, f"{key}.parameters.{name}", e["parameters"].get(name, "(missing)"),
                                f"effect {effect.name!r} takes exactly {sorted(effect.parameter_names)} "
                                "(finite numbers)")
        try:
            params = effect.apply_fn(params, effect.complete(params, e["parameters"]))
        except ValueError as exc:
            raise TwinFileError(path, f"{key}.parameters", exc, f"not a valid {effect.name!r}") from None
    return params


def load_twin(path: str | os.PathLike) -> Twin:
    """Read and check a twin file.

    Raises
    ------
    TwinFileError
        (a ``ValueError``) unreadable or non-object JSON, another format or version, an
        unknown rig, key, tolerance row or effect, a non-finite value, or values a
        component refuses; the message names the file, the key and the fix.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise TwinFileError(path, "(file)", f"unreadable ({exc})", "expected a JSON twin file") from None
    doc = _check(path, doc)
    return Twin(path, doc, _params(path, doc))
