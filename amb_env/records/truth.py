"""Ground-truth sidecar of a record: :class:`RecordTruth` (``<name>.truth.json``, ``amb-truth/1``)."""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from amb_env._io import atomic_write_text
from amb_env.channels import ALL_STATES
from amb_env.records.schema import MAX_BYTES, TRUTH_SCHEMA, RecordError, RecordWarning, _short


@dataclass(frozen=True)
class TruthSegment:
    """Samples ``start_sample .. stop_sample - 1`` in one fault ``state``.

    Severity (dimensionless, >= 0) ramps linearly from ``severity_start`` at
    ``start_sample`` to ``severity_end`` at ``stop_sample - 1``.
    """

    start_sample: int
    stop_sample: int
    state: str
    severity_start: float = 0.0
    severity_end: float = 0.0


@dataclass(frozen=True)
class RecordTruth:
    """Ground-truth labels of a record, stored as contiguous segments.

    Parameters
    ----------
    n_samples : int
        Length N of the labelled record [samples].
    segments : tuple of TruthSegment
        Contiguous, sorted, covering ``0 .. n_samples``.
    extra : dict
        Free JSON-serialisable data (hidden effects and parameters, seed, ...).
    """

    n_samples: int
    segments: tuple[TruthSegment, ...]
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_truth(self, "<RecordTruth>")

    def state_index(self) -> np.ndarray:
        """Index into :data:`amb_env.channels.ALL_STATES` per sample, int64 (N,)."""
        out = np.empty(self.n_samples, np.int64)
        for s in self.segments:
            out[s.start_sample:s.stop_sample] = ALL_STATES.index(s.state)
        return out

    def severity(self) -> np.ndarray:
        """Severity per sample (dimensionless), float64 (N,)."""
        out = np.empty(self.n_samples)
        for s in self.segments:
            length = s.stop_sample - s.start_sample
            ramp = np.arange(length) / max(length - 1, 1)
            out[s.start_sample:s.stop_sample] = s.severity_start + (
                s.severity_end - s.severity_start) * ramp
        return out

    @classmethod
    def from_labels(cls, state_index: np.ndarray, severity: np.ndarray,
                    extra: dict[str, Any] | None = None, tol: float = 1e-12) -> RecordTruth:
        """Compress per-sample labels into constant or linear-ramp segments."""
        states, sev = np.asarray(state_index), np.asarray(severity, dtype=float)
        segments, i, n = [], 0, len(states)
        while i < n:
            j = i + 1
            slope = sev[i + 1] - sev[i] if i + 1 < n and states[i + 1] == states[i] else 0.0
            while j < n and states[j] == states[i] and abs(
                    sev[j] - (sev[i] + slope * (j - i))) <= tol * max(1.0, abs(sev[j])):
                j += 1
            segments.append(TruthSegment(i, j, ALL_STATES[int(states[i])],
                                         float(sev[i]), float(sev[j - 1])))
            i = j
        return cls(n, tuple(segments), dict(extra or {}))


def _check_truth(truth: RecordTruth, src: str) -> None:
    if isinstance(truth.n_samples, bool) or not isinstance(truth.n_samples, int) \
            or truth.n_samples < 1:
        raise RecordError(src, "n_samples", _short(truth.n_samples), "expected an integer >= 1")
    pos = 0
    for k, s in enumerate(truth.segments):
        name = f"segments[{k}]"
        if not isinstance(s, TruthSegment) or s.start_sample != pos or s.stop_sample <= pos:
            raise RecordError(src, name, _short(s), f"expected a segment starting at sample "
                              f"{pos} with stop_sample > start_sample (contiguous, sorted)")
        if s.state not in ALL_STATES:
            raise RecordError(src, f"{name}.state", repr(s.state), f"allowed: {ALL_STATES}")
        for sev in (s.severity_start, s.severity_end):
            if not (isinstance(sev, int | float) and math.isfinite(sev) and sev >= 0):
                raise RecordError(src, f"{name}.severity", _short(sev), "expected finite >= 0")
        pos = s.stop_sample
    if pos != truth.n_samples:
        raise RecordError(src, "segments", f"coverage up to sample {pos}",
                          f"segments must cover 0 .. n_samples = {truth.n_samples}")
    try:
        json.dumps(truth.extra, allow_nan=False)
    except (TypeError, ValueError):
        raise RecordError(src, "extra", _short(truth.extra), "expected JSON-serialisable") from None


def truth_path_for(record_path: str | os.PathLike) -> Path:
    """Sidecar path of a record: ``run.npz`` -> ``run.truth.json``."""
    p = Path(record_path)
    return p.with_name(p.stem + ".truth.json")



def truth_text(truth: RecordTruth) -> str:
    """The ground-truth sidecar's JSON text (what :func:`write_truth` writes)."""
    doc = {"schema": TRUTH_SCHEMA, "n_samples": truth.n_samples,
           "segments": [asdict(s) for s in truth.segments], "extra": truth.extra}
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def write_truth(path: str | os.PathLike, truth: RecordTruth) -> Path:
    """Write the ground-truth sidecar (JSON) atomically; returns the path."""
    return atomic_write_text(Path(path), truth_text(truth))


def read_truth(path: str | os.PathLike, n_samples: int | None = None, *,
               max_bytes: int = MAX_BYTES) -> RecordTruth:
    """Read a ``*.truth.json`` sidecar; optionally check it labels ``n_samples`` samples.

    Parameters
    ----------
    path : str or PathLike
        Sidecar file.
    n_samples : int, optional
        Length of the record it labels [samples].
    max_bytes : int
        Cap on the file size [bytes] (default 2 GiB).

    Raises
    ------
    RecordError
        Missing/corrupt/oversized file, missing keys, bad segments or a length mismatch.

    Warns
    -----
    RecordWarning
        Unknown top-level keys (ignored), named with the known ones.
    """
    path, src = Path(path), str(path)
    size = path.stat().st_size if path.is_file() else 0
    if size > max_bytes:
        raise RecordError(src, "file", f"a file size of {size} bytes",
                          f"the cap is {max_bytes} bytes; pass read_truth(..., max_bytes=N) if it is genuine")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise RecordError(src, "file", f"unreadable ({exc})", "expected a JSON truth file") from exc
    keys = ("schema", "n_samples", "segments")
    if not isinstance(doc, dict) or any(k not in doc for k in keys):
        raise RecordError(src, "schema", _short(doc), f"expected a JSON object with {keys}")
    if doc["schema"] != TRUTH_SCHEMA:
        raise RecordError(src, "schema", repr(doc["schema"]), f"expected {TRUTH_SCHEMA!r}")
    unknown = sorted(set(doc) - {*keys, "extra"})
    if unknown:
        warnings.warn(f"{src}: unknown key(s) {', '.join(map(repr, unknown))} ignored; known keys: "
                      f"{', '.join((*keys, 'extra'))}", RecordWarning, stacklevel=2)
    segs = []
    for k, s in enumerate(doc["segments"] if isinstance(doc["segments"], list) else [None]):
        try:
            segs.append(TruthSegment(**s))
        except TypeError:
            raise RecordError(src, f"segments[{k}]", _short(s), "expected keys "
                              f"{list(TruthSegment.__dataclass_fields__)}") from None
    truth = RecordTruth.__new__(RecordTruth)
    for name, value in (("n_samples", doc["n_samples"]), ("segments", tuple(segs)),
                        ("extra", doc.get("extra", {}))):
        object.__setattr__(truth, name, value)
    _check_truth(truth, src)
    if n_samples is not None and truth.n_samples != n_samples:
        raise RecordError(src, "n_samples", truth.n_samples,
                          f"the record has {n_samples} samples; wrong sidecar?")
    return truth
