"""Declared sizes of record files, checked before anything is read or decompressed.

A small compressed file can declare gigabytes (a deflate bomb). The readers of
:mod:`amb_env.records.formats` therefore compare what a file *declares* with a cap
(``read_record(..., max_bytes=...)``, default :data:`~amb_env.records.schema.MAX_BYTES`):

* ``.npz``: every member's uncompressed size from the zip directory and the array size
  from its ``.npy`` header (shape x itemsize; the header must match the member's size);
* ``.mat`` (v5): the file size and every variable's uncompressed size from its element
  tag (of a compressed variable only the first bytes are inflated);
* ``.csv``: the file size.
"""

from __future__ import annotations

import math
import struct
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from amb_env.records.schema import RecordError


def _too_big(path: Path, name: str, declared: int, max_bytes: int, what: str = "",
             kind: str = "a declared size") -> RecordError:
    return RecordError(path, name, f"{kind} of {declared} bytes ({declared / 2**30:.3g} GiB){what}",
                       f"the cap is {max_bytes} bytes ({max_bytes / 2**30:.3g} GiB); split the record, or pass "
                       "read_record(..., max_bytes=N) if it is genuine")


def _npy_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path) -> tuple[tuple, np.dtype, int]:
    """Shape, dtype and header length of an .npz member's .npy header (nothing else is
    decompressed)."""
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        reader = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                  else np.lib.format.read_array_header_2_0)
        shape, _, dtype = reader(fh)
        header = fh.tell()
    if dtype.hasobject:
        raise RecordError(path, info.filename[:-4], f"dtype {dtype} (pickled Python objects)",
                          "expected numeric arrays or JSON text; re-export with write_record")
    return shape, dtype, header


def check_npz_sizes(path: Path, max_bytes: int) -> None:
    """Refuse an archive whose members declare more than ``max_bytes`` in total, from the
    zip directory (uncompressed sizes) and the .npy headers, before decompressing."""
    total = 0
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            is_npy = info.filename.endswith(".npy")
            name = info.filename[:-4] if is_npy else info.filename
            shape, dtype, header = _npy_header(zf, info, path) if is_npy else ((), np.dtype("u1"), 0)
            nbytes = math.prod(shape) * dtype.itemsize
            declared = max(info.file_size, nbytes)
            total += declared
            if declared > max_bytes:
                raise _too_big(path, name, declared, max_bytes, f" in member {info.filename!r}")
            if total > max_bytes:
                raise _too_big(path, name, total, max_bytes, f" in total up to member {info.filename!r}")
            if is_npy and header + nbytes != info.file_size:
                raise RecordError(path, name, f"a header declaring shape {shape} of {dtype} ({nbytes} bytes) in "
                                  f"a member of {info.file_size - header} data bytes",
                                  "the file is corrupt or forged; re-export it")


def check_file_size(path: Path, max_bytes: int) -> None:
    size = path.stat().st_size
    if size > max_bytes:
        raise _too_big(path, "file", size, max_bytes, kind="a file size")


def check_mat_sizes(path: Path, max_bytes: int) -> None:
    """Refuse a .mat file larger than ``max_bytes``, or whose variables declare more."""
    check_file_size(path, max_bytes)
    total = 0
    for name, declared in _mat_declared_sizes(path):
        total += declared
        if total > max_bytes:
            raise _too_big(path, name, total, max_bytes, f" in total up to variable {name!r} (uncompressed)")


_MI_MATRIX, _MI_COMPRESSED = 14, 15  # MATLAB v5 element types


def _mat_name(inner: bytes, endian: str) -> str:
    """Variable name from the start of a v5 miMATRIX element (tag, flags, dims, name)."""
    try:
        pos = 24  # matrix tag (8) + array-flags element (16)
        _, n_dims = struct.unpack_from(endian + "II", inner, pos)
        pos += 8 + -(-n_dims // 8) * 8
        word, n = struct.unpack_from(endian + "II", inner, pos)
        if word >> 16:  # small data element: size in the upper half, data in the next 4 bytes
            return inner[pos + 4:pos + 4 + (word >> 16)].decode("latin1")
        return inner[pos + 8:pos + 8 + n].decode("latin1")
    except (struct.error, UnicodeDecodeError):
        return "?"


def _mat_declared_sizes(path: Path) -> Iterator[tuple[str, int]]:
    """``(name, bytes)`` per top-level variable of a MATLAB v5 file, read from the element
    tags; of a compressed variable only the first bytes are inflated (its miMATRIX tag
    declares the uncompressed size). Nothing for other versions (v4 is never compressed)."""
    with path.open("rb") as fh:
        head = fh.read(128)
        endian = {b"IM": "<", b"MI": ">"}.get(head[126:128])
        if len(head) < 128 or endian is None:
            return
        while len(tag := fh.read(8)) == 8:
            mdtype, nbytes = struct.unpack(endian + "II", tag)
            start = fh.tell()
            if mdtype == _MI_COMPRESSED:
                inner = zlib.decompressobj().decompress(fh.read(min(nbytes, 4096)), 512)
            else:
                inner = tag + fh.read(min(nbytes, 504))
            if len(inner) >= 8 and struct.unpack_from(endian + "I", inner)[0] == _MI_MATRIX:
                yield _mat_name(inner, endian), 8 + struct.unpack_from(endian + "I", inner, 4)[0]
            fh.seek(start + nbytes)
