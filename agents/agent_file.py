"""The ``*.agent`` file format: a zip of ``meta.json`` and ``.npy`` arrays; reading it runs no code.

Layout (format 2)
-----------------
``meta.json``
    UTF-8 JSON: ``container`` (:data:`CONTAINER`), ``format`` (:data:`FORMAT_VERSION`),
    ``kind``, ``name``, ``observation_space`` (:func:`agents.base.space_signature`),
    ``env_code`` (:func:`agents.sweep.env_code_fingerprint`), ``arrays`` (the array names)
    and ``state``: the agent's parameters as JSON in which ``{"__array__": NAME}`` stands for
    the member ``NAME.npy`` and ``{"__bytes__": NAME}`` for bytes kept as a uint8 array (the
    zip of an SB3 model).
``NAME.npy``
    One numeric, boolean or string array each, read with ``allow_pickle=False``.

A file is a valid ``.npz`` as well (``numpy.load(path, allow_pickle=False)`` lists it).
Reading refuses, with :class:`UnsafeAgentFileError` naming the file, whatever would need code
to run: an object array, a member outside the layout (a pickle, say), and the pickle files of
format 1 (a JSON header line followed by a pickle, written by earlier versions). Those load only
through :func:`read_pickle_agent`, which runs whatever code the file holds (``trust_pickle``).
"""

from __future__ import annotations

import io
import json
import pickle
import pickletools
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from amb_env._io import atomic_write

CONTAINER = "amb-fault-gym agent"
FORMAT_VERSION = 2
#: Format of the pickle files written by earlier versions (read only with ``trust_pickle``).
PICKLE_FORMAT_VERSION = 1
META = "meta.json"
_REFS = ("__array__", "__bytes__")
#: Largest uncompressed member accepted [bytes] (a guard against zip bombs).
MAX_MEMBER_BYTES = 1 << 30


class AgentFileError(ValueError):
    """A file is not a loadable agent file (corrupt, truncated, of another format or kind)."""


class UnsafeAgentFileError(AgentFileError):
    """Loading a file would need code from the file to run (a pickle); it is refused."""


def pickle_refusal(path: str | Path, what: str) -> UnsafeAgentFileError:
    """The error refusing a pickled file or member ``what`` of ``path``."""
    return UnsafeAgentFileError(
        f"{path}: {what} is a pickle; unpickling runs arbitrary code from the file, so it is refused. "
        "Only if you trust whoever made the file: load it with --trust-pickle (scripts) or "
        "agents.load_agent(path, trust_pickle=True), then save it again to convert it to the safe format")


def pack(value: Any, arrays: dict[str, np.ndarray], where: str = "state") -> Any:
    """JSON form of ``value``; arrays and bytes go to ``arrays``, referenced by name.

    Accepts None, bool, int, float, str, numpy scalars and arrays (not of object dtype),
    bytes, lists, tuples (saved as lists) and dicts with str keys; anything else raises
    ``TypeError`` naming its place ``where``.
    """
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise TypeError(f"{where}: an array of Python objects cannot be saved without pickle")
        name = f"a{len(arrays)}"
        arrays[name] = value
        return {"__array__": name}
    if isinstance(value, (bytes, bytearray)):
        name = f"a{len(arrays)}"
        arrays[name] = np.frombuffer(bytes(value), np.uint8)
        return {"__bytes__": name}
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [pack(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        bad = [k for k in value if not isinstance(k, str) or k in _REFS]
        if bad:
            raise TypeError(f"{where}: keys must be str other than {_REFS}, got {bad!r}")
        return {k: pack(v, arrays, f"{where}[{k!r}]") for k, v in value.items()}
    raise TypeError(f"{where}: a {type(value).__name__} cannot be saved without pickle; "
                    "convert it to arrays and JSON values")


def unpack(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    """Inverse of :func:`pack` (raises ``KeyError`` for a reference to a missing array)."""
    if isinstance(value, dict):
        if len(value) == 1 and "__array__" in value:
            return arrays[value["__array__"]]
        if len(value) == 1 and "__bytes__" in value:
            return arrays[value["__bytes__"]].tobytes()
        return {k: unpack(v, arrays) for k, v in value.items()}
    if isinstance(value, list):
        return [unpack(v, arrays) for v in value]
    return value


def write_agent_file(path: str | Path, meta: dict[str, Any], state: dict[str, Any]) -> Path:
    """Write ``meta`` (JSON values) and ``state`` (:func:`pack`-able) to ``path`` atomically."""
    arrays: dict[str, np.ndarray] = {}
    packed = pack(state, arrays)
    head = dict(meta, container=CONTAINER, format=FORMAT_VERSION, arrays=sorted(arrays), state=packed)
    text = json.dumps(head, indent=1)

    def _write(out) -> None:  # an open binary file (amb_env._io.atomic_write)
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(META, text)
            for name, arr in arrays.items():
                with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, np.ascontiguousarray(arr), allow_pickle=False)

    return atomic_write(path, _write)


def is_pickle(data: bytes) -> bool:
    """Whether ``data`` parses as a pickle stream (opcodes only: nothing is executed)."""
    try:
        for _ in pickletools.genops(data):
            pass
    except Exception:  # noqa: BLE001  (any parse error: not a pickle)
        return False
    return bool(data)


def is_pickle_agent(data: bytes) -> bool:
    """Whether ``data`` is a pickle or a format-1 agent file (JSON header line + pickle)."""
    return is_pickle(data) or (b"\n" in data and is_pickle(data.partition(b"\n")[2]))


def read_agent_file(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(meta, state)`` of a file written by :func:`write_agent_file`; unpickles nothing.

    Raises
    ------
    UnsafeAgentFileError
        The file or one of its members is a pickle or an object array.
    AgentFileError
        Anything else that is not a complete agent file of this format.
    """
    data = Path(path).read_bytes()
    if not data.startswith(b"PK\x03\x04"):
        if is_pickle_agent(data):
            raise pickle_refusal(path, "the file (an agent file of format 1, or another pickle)")
        raise AgentFileError(f"{path}: not an agent file ({len(data)} bytes, neither the zip written by "
                             "Agent.save nor an old pickle agent); it may be truncated or of another format")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            arrays, text = _read_members(path, zf)
    except (zipfile.BadZipFile, EOFError, OSError) as e:
        raise AgentFileError(f"{path}: truncated or corrupt agent file ({e}); save the agent again") from e
    return _parse_meta(path, text, arrays)


def _read_members(path: str | Path, zf: zipfile.ZipFile) -> tuple[dict[str, np.ndarray], bytes]:
    arrays: dict[str, np.ndarray] = {}
    text = None
    for info in zf.infolist():
        if info.file_size > MAX_MEMBER_BYTES:
            raise AgentFileError(f"{path}: member {info.filename!r} has {info.file_size} bytes, more than the "
                                 f"{MAX_MEMBER_BYTES} accepted")
        if info.filename == META:
            text = zf.read(info)
            continue
        name = info.filename[:-4] if info.filename.endswith(".npy") else None
        if name is None or "/" in name:
            raw = zf.read(info)
            if is_pickle(raw):
                raise pickle_refusal(path, f"member {info.filename!r}")
            raise AgentFileError(f"{path}: member {info.filename!r} is not part of the agent file format "
                                 f"({META} and NAME.npy arrays only); refused")
        raw = zf.read(info)
        try:
            arrays[name] = np.lib.format.read_array(io.BytesIO(raw), allow_pickle=False)
        except ValueError as e:
            if "allow_pickle" in str(e):
                raise UnsafeAgentFileError(
                    f"{path}: member {info.filename!r} is an array of pickled Python objects; loading it would "
                    "run code from the file, so it is refused") from e
            if is_pickle(raw):
                raise pickle_refusal(path, f"member {info.filename!r}") from e
            raise AgentFileError(f"{path}: member {info.filename!r} is not a readable .npy array ({e})") from e
    if text is None:
        raise AgentFileError(f"{path}: no {META} in the zip: not an agent file (an .npz of other arrays?)")
    return arrays, text


def _parse_meta(path: str | Path, text: bytes, arrays: dict[str, np.ndarray]) -> tuple[dict, dict]:
    try:
        meta = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise AgentFileError(f"{path}: {META} is not valid JSON ({e}); the file is corrupt") from e
    if not isinstance(meta, dict) or meta.get("container") != CONTAINER:
        raise AgentFileError(f"{path}: {META} does not declare container {CONTAINER!r}: not an agent file")
    if meta.get("format") != FORMAT_VERSION:
        raise AgentFileError(f"{path}: agent file format {meta.get('format')!r}, this version reads "
                             f"{FORMAT_VERSION}; use the version of amb-fault-gym that wrote it")
    missing = [k for k in ("kind", "name", "observation_space", "state") if k not in meta]
    if not missing and not (isinstance(meta["kind"], str) and isinstance(meta["name"], str)
                            and isinstance(meta["observation_space"], dict)):
        raise AgentFileError(f"{path}: kind and name must be strings and observation_space an object in {META}")
    if missing or sorted(arrays) != sorted(meta.get("arrays", [])):
        raise AgentFileError(f"{path}: incomplete agent file (missing entries {missing}, arrays "
                             f"{sorted(arrays)} vs declared {meta.get('arrays')}); save the agent again")
    try:
        state = unpack(meta.pop("state"), arrays)
    except KeyError as e:
        raise AgentFileError(f"{path}: state refers to a missing array {e}; the file is corrupt") from e
    if not isinstance(state, dict):
        raise AgentFileError(f"{path}: state is a {type(state).__name__}, expected an object; the file is corrupt")
    return meta, state


def read_pickle_agent(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(meta, state)`` of a format-1 pickle agent file. RUNS ARBITRARY CODE FROM THE FILE.

    Only for files from a trusted source (``trust_pickle=True`` of :func:`agents.load_agent`).
    """
    data = Path(path).read_bytes()
    header, _, blob = data.partition(b"\n")
    try:
        head = json.loads(header.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        head = None
    if not (isinstance(head, dict) and head.get("format") == PICKLE_FORMAT_VERSION and is_pickle(blob)):
        raise UnsafeAgentFileError(f"{path}: a pickle, but not an agent file of format {PICKLE_FORMAT_VERSION} "
                                   "(a JSON header line, then the pickle): refused even with trust_pickle")
    try:
        payload = pickle.loads(blob)  # noqa: S301  (explicitly trusted by the caller)
    except Exception as e:  # noqa: BLE001  (truncated or not a format-1 file)
        raise AgentFileError(f"{path}: not a readable pickle agent file of format {PICKLE_FORMAT_VERSION} "
                             f"({type(e).__name__}: {e})") from e
    meta = payload.get("meta", {}) if isinstance(payload, dict) else {}
    if meta.get("format") != PICKLE_FORMAT_VERSION or "state" not in payload:
        raise AgentFileError(f"{path}: pickle agent file of format {meta.get('format')!r}, expected "
                             f"{PICKLE_FORMAT_VERSION}")
    return meta, payload["state"]
