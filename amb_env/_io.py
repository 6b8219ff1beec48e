"""Atomic file writes (temporary file in the target directory, fsync, rename) and cache keys."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def atomic_write(path: str | os.PathLike, write: Callable[[str], object], suffix: str = "") -> Path:
    """Call ``write(tmp_path)`` and move the result onto ``path`` atomically.

    The temporary file lives in the same directory, so ``os.replace`` is atomic; on any
    error it is removed and an existing ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file ordinary permissions
    try:
        write(tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8)."""

    def _w(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)

    return atomic_write(path, _w)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""

    def _w(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(data)

    return atomic_write(path, _w)


def cache_dir() -> Path:
    """Root of the on-disk caches: ``$AMB_ENV_CACHE`` or ``~/.cache/amb_fault_gym``."""
    return Path(os.environ.get("AMB_ENV_CACHE", Path.home() / ".cache" / "amb_fault_gym"))


def cache_key(kind: str, *parts: object, length: int = 24) -> str:
    """Hex digest identifying one cache entry of ``kind``.

    The digest covers the kind, its schema version from
    :data:`amb_env.constants.CACHE_VERSIONS` and the ``repr`` of every part (frozen
    dataclasses of parameters, settings, seeds), so a changed input or a bumped version
    never reads an old entry.
    """
    import hashlib

    from amb_env.constants import CACHE_VERSIONS

    if kind not in CACHE_VERSIONS:
        raise KeyError(f"cache kind {kind!r} has no entry in amb_env.constants.CACHE_VERSIONS")
    text = repr((kind, CACHE_VERSIONS[kind], *parts))
    return hashlib.sha256(text.encode()).hexdigest()[:length]
