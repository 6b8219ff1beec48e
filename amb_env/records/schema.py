"""The record schema: :class:`MeasurementRecord`, its field checks and :class:`RecordError`.

See :mod:`amb_env.records` for the schema table.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from amb_env.channels import AXES, N_AXES

SCHEMA = "amb-record/1"
TRUTH_SCHEMA = "amb-truth/1"
MIN_SAMPLES = 2
GROUPS: tuple[str, ...] = ("test_signal", "displacement", "current")
PREFIX = {"test_signal": "u", "displacement": "x", "current": "i"}
UNITS: dict[str, str] = {"test_signal": "A", "displacement": "m", "current": "A",
                         "fs": "Hz", "speed": "rpm"}
#: Factors to the canonical unit, used only with ``read_record(..., convert_units=True)``.
UNIT_FACTORS: dict[str, dict[str, float]] = {
    "test_signal": {"A": 1.0, "mA": 1e-3}, "current": {"A": 1.0, "mA": 1e-3},
    "displacement": {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "nm": 1e-9},
    "fs": {"Hz": 1.0, "kHz": 1e3}, "speed": {"rpm": 1.0, "Hz": 60.0, "rad/s": 30.0 / math.pi},
}
EXTENSIONS = (".npz", ".mat", ".csv")
_REQUIRED = ("fs", *GROUPS, "speed_rpm", "units")
#: Every field a record file may hold (others are ignored with a :class:`RecordWarning`).
KNOWN_FIELDS: tuple[str, ...] = ("schema", *_REQUIRED, "channels", "metadata")
#: Default cap on the bytes a record file may declare (array sizes, decompressed) [bytes].
MAX_BYTES = 2 * 1024**3


class RecordError(ValueError):
    """A record or truth file (or object) violates the schema.

    Attributes ``source`` (file name or ``<MeasurementRecord>``) and ``field``.
    """

    def __init__(self, source: object, field_name: str, found: object, fix: str) -> None:
        self.source, self.field = str(source), field_name
        super().__init__(f"{source}: field '{field_name}': found {found}; {fix}")


class RecordWarning(UserWarning):
    """A record file holds something the schema ignores (e.g. a misspelt optional field)."""


def _default_channels() -> dict[str, tuple[str, ...]]:
    return {g: tuple(AXES) for g in GROUPS}


def _short(value: object, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _unit_factors(src: str, units: object, convert: bool) -> dict[str, float]:
    if not isinstance(units, Mapping):
        raise RecordError(src, "units", _short(units), f"expected a dict like {UNITS}")
    extra = sorted(set(units) - set(UNITS))
    if extra:
        raise RecordError(src, f"units.{extra[0]}", _short(units[extra[0]]),
                          f"unknown key; allowed keys: {', '.join(UNITS)}")
    factors = {}
    for key, expected in UNITS.items():
        found = units.get(key)
        if found == expected:
            factors[key] = 1.0
        elif convert and found in UNIT_FACTORS[key]:
            factors[key] = UNIT_FACTORS[key][found]
        else:
            hint = (f"convert to {expected!r} or read with convert_units=True (known: "
                    f"{', '.join(UNIT_FACTORS[key])})") if found in UNIT_FACTORS[key] else \
                f"the only accepted unit is {expected!r}"
            raise RecordError(src, f"units.{key}", _short(found), f"expected {expected!r}; "
                              f"fix: {hint}")
    return factors


def _check_channels(src: str, channels: object) -> dict[str, tuple[str, ...]]:
    if channels is None:
        return _default_channels()
    if not isinstance(channels, Mapping) or set(channels) != set(GROUPS):
        raise RecordError(src, "channels", _short(channels),
                          f"expected a dict with exactly the keys {', '.join(GROUPS)}")
    out = {}
    for g in GROUPS:
        names = tuple(channels[g]) if isinstance(channels[g], list | tuple | np.ndarray) else ()
        ok = all(isinstance(n, str) and n and "," not in n for n in names)
        if len(names) != N_AXES or not ok or len(set(names)) != N_AXES:
            raise RecordError(src, f"channels.{g}", _short(channels[g]),
                              f"expected {N_AXES} distinct non-empty names without commas, "
                              f"one per axis, e.g. {list(AXES)}")
        out[g] = names
    return out


def _check_array(src: str, name: str, value: object, factor: float) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf":
        raise RecordError(src, name, f"dtype {arr.dtype}", "expected real numbers (float64)")
    if arr.ndim != 2 or arr.shape[1] != N_AXES:
        raise RecordError(src, name, f"shape {arr.shape}",
                          f"expected shape (N, {N_AXES}): one row per sample, one column per axis")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise RecordError(src, name, f"{arr[tuple(bad)]} at sample {bad[0]}, column {bad[1]}",
                          "all values must be finite; remove or repair the sample")
    return arr * factor if factor != 1.0 else arr


def _check_scalar(src: str, name: str, value: object, rule: str) -> float:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf" or arr.size != 1:
        raise RecordError(src, name, _short(value), f"expected one real number; {rule}")
    return float(arr.reshape(()))


def _check_speed(src: str, value: object, n: int, factor: float) -> float | np.ndarray:
    arr = np.asarray(value)
    rule = f"expected a finite speed >= 0 [rpm], a scalar or {n} values (one per sample)"
    if arr.dtype.kind not in "iuf" or not (arr.size == 1 or arr.shape == (n,)):
        found = _short(value) if arr.size == 1 else f"dtype {arr.dtype}, shape {arr.shape}"
        raise RecordError(src, "speed_rpm", found, rule)
    arr = arr.astype(np.float64) * factor
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        bad = arr[~(np.isfinite(arr) & (arr >= 0))].flat[0]
        raise RecordError(src, "speed_rpm", bad, rule)
    return float(arr.reshape(())) if arr.size == 1 and arr.ndim == 0 else arr


def _check_metadata(src: str, metadata: object) -> dict[str, Any]:
    """``metadata`` (``None``: empty) as a JSON-serialisable dict, else ``RecordError``
    (a real check, not an ``assert``: it holds under ``python -O`` too)."""
    fix = "expected a JSON-serialisable dict (str keys, finite numbers), e.g. {'operator': 'me'}"
    if metadata is None:
        return {}
    if not isinstance(metadata, dict):
        raise RecordError(src, "metadata", f"{type(metadata).__name__} {_short(metadata)}", fix)
    try:
        json.dumps(metadata, allow_nan=False)
    except (TypeError, ValueError):
        raise RecordError(src, "metadata", _short(metadata), fix) from None
    return metadata


def _normalise(raw: Mapping[str, Any], src: str, convert: bool = False) -> dict[str, Any]:
    """Validate raw fields (from a file or the constructor); return canonical kwargs."""
    for key in _REQUIRED:
        if key not in raw or raw[key] is None:
            raise RecordError(src, key, "nothing (missing)", f"the schema requires {_REQUIRED}")
    factors = _unit_factors(src, raw["units"], convert)
    fs = _check_scalar(src, "fs", raw["fs"], "sample rate in Hz") * factors["fs"]
    if not (math.isfinite(fs) and fs > 0):
        raise RecordError(src, "fs", fs, "expected a finite sample rate > 0 [Hz]")
    channels = _check_channels(src, raw.get("channels"))
    arrays = {g: _check_array(src, g, raw[g], factors[g]) for g in GROUPS}
    n = arrays["test_signal"].shape[0]
    for g in GROUPS[1:]:
        if arrays[g].shape[0] != n:
            raise RecordError(src, g, f"{arrays[g].shape[0]} samples", f"expected {n} samples "
                              "like test_signal: all arrays must have the same length")
    if n < MIN_SAMPLES:
        raise RecordError(src, "test_signal", f"{n} samples", f"expected >= {MIN_SAMPLES}")
    metadata = _check_metadata(src, raw.get("metadata"))
    speed = _check_speed(src, raw["speed_rpm"], n, factors["speed"])
    return {"fs": fs, **arrays, "speed_rpm": speed, "channels": channels,
            "units": dict(UNITS), "metadata": metadata}


@dataclass(frozen=True, eq=False)
class MeasurementRecord:
    """One recording of a rig, in SI units (see the module docstring for the schema).

    Parameters
    ----------
    fs : float
        Sample rate [Hz].
    test_signal, displacement, current : ndarray, shape (N, 4)
        Excitation [A], displacement [m] and control current [A] per axis.
    speed_rpm : float or ndarray, shape (N,)
        Shaft speed [rpm], constant or per sample.
    channels : dict of str to tuple of str
        Axis names per group (keys ``test_signal``, ``displacement``, ``current``).
    units : dict of str to str
        Must equal :data:`UNITS`.
    metadata : dict
        Free, JSON-serialisable description.
    """

    fs: float
    test_signal: np.ndarray
    displacement: np.ndarray
    current: np.ndarray
    speed_rpm: float | np.ndarray
    channels: dict[str, tuple[str, ...]] = field(default_factory=_default_channels)
    units: dict[str, str] = field(default_factory=lambda: dict(UNITS))
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        raw = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for key, value in _normalise(raw, "<MeasurementRecord>").items():
            object.__setattr__(self, key, value)

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.test_signal.shape[0])

    @property
    def time_s(self) -> np.ndarray:
        """Sample times ``n / fs`` [s], shape (N,)."""
        return np.arange(self.n_samples) / self.fs


