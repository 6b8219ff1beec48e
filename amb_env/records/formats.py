"""Record files: ``.npz``, ``.mat`` and ``.csv`` readers and writers (see :mod:`amb_env.records`)."""

from __future__ import annotations

import difflib
import io
import json
import os
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from amb_env._io import atomic_write
from amb_env.channels import N_AXES
from amb_env.records.schema import (
    _REQUIRED,
    EXTENSIONS,
    GROUPS,
    KNOWN_FIELDS,
    MAX_BYTES,
    PREFIX,
    SCHEMA,
    MeasurementRecord,
    RecordError,
    RecordWarning,
    _check_channels,
    _normalise,
    _short,
)
from amb_env.records.sizes import check_file_size, check_mat_sizes, check_npz_sizes


def _extension(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in EXTENSIONS:
        raise RecordError(path, "extension", repr(path.suffix), f"use one of {EXTENSIONS}")
    return ext


def _json(src: str, name: str, text: object) -> Any:
    try:
        return json.loads(str(np.asarray(text).reshape(())) if not isinstance(text, str)
                          else text)
    except (ValueError, TypeError):
        raise RecordError(src, name, _short(text), "expected valid JSON text") from None


def _npz_payload(rec: MeasurementRecord) -> dict[str, np.ndarray]:
    text = {k: np.array(json.dumps(getattr(rec, k))) for k in ("channels", "units", "metadata")}
    return {"schema": np.array(SCHEMA), "fs": np.array(rec.fs), **{g: getattr(rec, g) for g in
            GROUPS}, "speed_rpm": np.asarray(rec.speed_rpm), **text}


def _read_npz(path: Path, max_bytes: int) -> dict[str, Any]:
    with path.open("rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":
        raise RecordError(path, "file", f"leading bytes {magic!r}", "expected an .npz (zip) "
                          "archive written by write_record or numpy.savez; re-export it")
    check_npz_sizes(path, max_bytes)
    with np.load(path, allow_pickle=False) as data:
        raw = {k: data[k] for k in data.files}
    for key in ("channels", "units", "metadata"):
        if key in raw:
            raw[key] = _json(str(path), key, raw[key])
    return raw


def _mat_payload(rec: MeasurementRecord) -> dict[str, Any]:
    channels = {g: np.array(rec.channels[g], dtype=object) for g in GROUPS}
    return {"schema": SCHEMA, "fs": rec.fs, **{g: getattr(rec, g) for g in GROUPS},
            "speed_rpm": rec.speed_rpm, "units": dict(rec.units), "channels": channels,
            "metadata_json": json.dumps(rec.metadata)}


def _read_mat(path: Path, max_bytes: int) -> dict[str, Any]:
    import scipy.io  # only for .mat files: scipy.io costs 0.25 s of every script's start

    check_mat_sizes(path, max_bytes)
    raw = {k: v for k, v in scipy.io.loadmat(path, simplify_cells=True).items()
           if not k.startswith("__")}
    for g in GROUPS:  # loadmat squeezes a single sample (1 x 4) to shape (4,)
        if isinstance(raw.get(g), np.ndarray) and raw[g].shape == (N_AXES,):
            raw[g] = raw[g][None, :]
    if isinstance(raw.get("channels"), dict):
        raw["channels"] = {k: list(np.atleast_1d(v)) for k, v in raw["channels"].items()}
    if "metadata_json" in raw:
        raw["metadata"] = _json(str(path), "metadata", raw.pop("metadata_json") or "{}")
    return raw


def _csv_text(rec: MeasurementRecord) -> str:
    per_sample = np.ndim(rec.speed_rpm) == 1
    cols = ["t_s", *(f"{PREFIX[g]}_{c}" for g in GROUPS for c in rec.channels[g])]
    data = [rec.time_s[:, None], *(getattr(rec, g) for g in GROUPS)]
    if per_sample:
        cols.append("speed_rpm")
        data.append(np.asarray(rec.speed_rpm)[:, None])
    head = {"schema": SCHEMA, "n_samples": rec.n_samples, "fs": repr(rec.fs),
            "speed_rpm": "column" if per_sample else repr(rec.speed_rpm),
            "units": json.dumps(rec.units), "channels": json.dumps(rec.channels),
            "metadata": json.dumps(rec.metadata)}
    buf = io.StringIO()
    buf.write("".join(f"# {k}: {v}\n" for k, v in head.items()))
    np.savetxt(buf, np.hstack(data), fmt="%.17g", delimiter=",", header=",".join(cols),
               comments="")
    return buf.getvalue()


def write_record(path: str | os.PathLike, record: MeasurementRecord) -> Path:
    """Write ``record`` atomically; the format follows the extension (.npz, .mat, .csv).

    Returns
    -------
    Path
        The written path.
    """
    return atomic_write(path, record_writer(path, record))


def record_writer(path: str | os.PathLike, record: MeasurementRecord) -> Callable[[BinaryIO], object]:
    """``write(fh)`` of ``record`` in the format of ``path``'s extension (for :mod:`amb_env._io`).

    The writer gets an open binary file, so the data lands under the exact name whatever
    its case (``run.NPZ``): ``numpy.savez`` and ``scipy.io.savemat`` append an extension
    only to a *name*.
    """
    ext = _extension(Path(path))
    if not isinstance(record, MeasurementRecord):
        raise TypeError(f"record must be a MeasurementRecord, got {type(record).__name__}")
    if ext == ".npz":
        return lambda fh: np.savez(fh, allow_pickle=False, **_npz_payload(record))
    if ext == ".mat":
        import scipy.io

        return lambda fh: scipy.io.savemat(fh, _mat_payload(record), oned_as="column")
    return lambda fh: fh.write(_csv_text(record).encode("utf-8"))


def _csv_header(src: str, lines: list[str]) -> tuple[dict[str, str], int]:
    head, i = {}, 0
    while i < len(lines) and lines[i].startswith("#"):
        key, sep, value = lines[i][1:].partition(":")
        if not sep or not key.strip():
            raise RecordError(src, f"header line {i + 1}", _short(lines[i]),
                              "expected '# key: value'")
        head[key.strip()] = value.strip()
        i += 1
    return head, i


def _csv_floats(src: str, rows: list[str], cols: list[str], first_line: int) -> np.ndarray:
    try:
        return np.loadtxt(rows, delimiter=",", dtype=np.float64, ndmin=2).reshape(-1, len(cols))
    except ValueError:
        pass
    for r, row in enumerate(rows):  # slow path: locate the offending cell
        cells = row.split(",")
        if len(cells) != len(cols):
            raise RecordError(src, f"line {first_line + r}", f"{len(cells)} values",
                              f"expected {len(cols)} (one per column); truncated file?")
        for c, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                group = next((g for g in GROUPS if cols[c].startswith(PREFIX[g] + "_")), cols[c])
                raise RecordError(src, f"{group} (column {cols[c]}, line {first_line + r})",
                                  _short(cell), "expected a real number") from None
    raise RecordError(src, "data", "unparseable rows", "expected comma-separated numbers")


def _read_csv(path: Path, max_bytes: int) -> dict[str, Any]:
    src = str(path)
    check_file_size(path, max_bytes)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise RecordError(src, "file", "non-UTF-8 bytes", "expected a UTF-8 text file") from None
    head, i = _csv_header(src, lines)
    if head.get("schema", SCHEMA) != SCHEMA:
        raise RecordError(src, "schema", repr(head["schema"]), f"expected {SCHEMA!r}")
    raw: dict[str, Any] = {k: _json(src, k, head[k]) for k in ("units", "channels", "metadata")
                           if k in head}
    channels = _check_channels(src, raw.get("channels"))
    per_sample = head.get("speed_rpm") == "column"
    cols = ["t_s", *(f"{PREFIX[g]}_{c}" for g in GROUPS for c in channels[g])]
    cols += ["speed_rpm"] if per_sample else []
    found = lines[i].split(",") if i < len(lines) else []
    if found != cols:
        raise RecordError(src, f"column header (line {i + 1})", _short(",".join(found)),
                          f"expected {','.join(cols)}")
    rows = [ln for ln in lines[i + 1:] if ln.strip()]
    data = _csv_floats(src, rows, cols, i + 2) if rows else np.empty((0, len(cols)))
    if "n_samples" in head and head["n_samples"] != str(len(rows)):
        raise RecordError(src, "n_samples", f"{len(rows)} data rows",
                          f"header says {head['n_samples']}; the file is truncated or edited")
    for k in ("fs", "speed_rpm"):
        if k in head and not (k == "speed_rpm" and per_sample):
            try:
                raw[k] = float(head[k])
            except ValueError:
                raise RecordError(src, k, repr(head[k]), "expected a number") from None
    raw.update({g: data[:, 1 + N_AXES * j:1 + N_AXES * (j + 1)] for j, g in enumerate(GROUPS)})
    if per_sample:
        raw["speed_rpm"] = data[:, -1]
    raw["t_s"] = data[:, 0]  # checked against fs once fs is validated
    raw.update({k: v for k, v in head.items() if k not in raw and k not in _CSV_HEADER})
    return raw


_CSV_HEADER = ("schema", "n_samples", "fs", "speed_rpm", "units", "channels", "metadata")


def _check_fields(path: Path, raw: dict[str, Any]) -> None:
    """Warn about unknown fields (naming the known ones); a missing required field that
    looks misspelt is named in the error."""
    unknown = sorted(set(raw) - set(KNOWN_FIELDS) - {"t_s"})
    for key in _REQUIRED:
        close = difflib.get_close_matches(key, unknown, n=1)
        if key not in raw and close:
            raise RecordError(path, key, f"nothing (missing), but an unknown field {close[0]!r}",
                              f"rename {close[0]!r} to {key!r}; the schema requires {_REQUIRED}")
    if unknown:
        hints = [f"{u!r} (did you mean {m[0]!r}?)" if (m := difflib.get_close_matches(u, KNOWN_FIELDS, n=1))
                 else repr(u) for u in unknown]
        warnings.warn(f"{path}: unknown field(s) {', '.join(hints)} ignored; known fields: "
                      f"{', '.join(KNOWN_FIELDS)}", RecordWarning, stacklevel=3)


def read_record(path: str | os.PathLike, *, convert_units: bool = False,
                max_bytes: int = MAX_BYTES) -> MeasurementRecord:
    """Read and validate a record (.npz, .mat or .csv).

    Parameters
    ----------
    path : str or PathLike
        Record file.
    convert_units : bool
        Convert known non-SI units (see :data:`amb_env.records.schema.UNIT_FACTORS`, e.g. displacement in
        ``"um"``) instead of refusing them.
    max_bytes : int
        Cap on the bytes the file may declare [bytes] (default :data:`MAX_BYTES`, 2 GiB):
        for .npz the members' uncompressed sizes and array headers, checked before
        anything is decompressed; for .mat the file size and the variables' declared
        (uncompressed) sizes from the element tags; for .csv the file size.

    Returns
    -------
    MeasurementRecord

    Raises
    ------
    RecordError
        Missing/unreadable/corrupt/oversized file or any schema violation.

    Warns
    -----
    RecordWarning
        Unknown fields (ignored), named together with the known ones.
    """
    path = Path(path)
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, int | np.integer) or max_bytes < 1:
        raise ValueError(f"max_bytes = {max_bytes!r}: must be an integer >= 1 [bytes]")
    ext = _extension(path)
    if not path.is_file():
        raise RecordError(path, "file", "no such file", "check the path")
    reader = {".npz": _read_npz, ".mat": _read_mat, ".csv": _read_csv}[ext]
    try:
        raw = reader(path, int(max_bytes))
    except RecordError:
        raise
    except (OSError, EOFError, zipfile.BadZipFile) as exc:
        raise RecordError(path, "file", f"unreadable ({exc})",
                          "the file is truncated or corrupt; re-export it") from exc
    except Exception as exc:  # any parser failure means a corrupt file
        raise RecordError(path, "file", f"corrupt ({type(exc).__name__}: {exc})",
                          f"expected a valid {ext} record; re-export it") from exc
    if raw.get("schema", SCHEMA) != SCHEMA:
        raise RecordError(path, "schema", _short(raw["schema"]), f"expected {SCHEMA!r}")
    _check_fields(path, raw)
    rec = MeasurementRecord(**_normalise(raw, str(path), convert_units))
    dt = np.diff(raw.get("t_s", rec.time_s))
    if not np.allclose(dt, 1.0 / rec.fs, rtol=1e-6, atol=0):
        raise RecordError(path, "t_s", f"spacing {np.median(dt):g} s",
                          f"expected 1/fs = {1.0 / rec.fs:g} s; check fs or the time column")
    return rec


