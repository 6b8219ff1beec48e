"""Atomic file writes (temporary file in the target directory, fsync, rename) and cache keys.

Every output of the package and its scripts goes through :func:`atomic_write` (or one of
its wrappers) under its exact final name, whatever its case or extension: the writer gets
an open binary file handle, so libraries that append an extension to a *name*
(``numpy.savez`` adds ``.npz`` to a name not ending in lower-case ``.npz``,
``scipy.io.savemat`` adds ``.mat``) cannot divert the data to another file. A set of
outputs that belong together (a report and its plots) goes through
:func:`atomic_directory`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

Writer = Callable[[BinaryIO], object]  # the return value (e.g. bytes written) is ignored


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (best effort: not every file system allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, write: Writer) -> Path:
    """Call ``write(fh)`` on a temporary file and move it onto ``path`` atomically.

    Parameters
    ----------
    path : path-like
        Final name, kept exactly (no extension added or changed). Its parent directory is
        created if missing.
    write : callable
        ``write(fh)`` writes the whole content to the open binary file ``fh`` (e.g.
        ``lambda fh: np.savez(fh, ...)``, ``lambda fh: fig.savefig(fh, format="png")``).

    Returns
    -------
    Path
        ``path``.

    Notes
    -----
    The temporary file lives in the same directory (so ``os.replace`` is atomic) and is
    flushed and fsynced before the rename. On any error (full disk, file-size limit,
    interrupted writer) it is removed and an existing ``path`` is left untouched.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a directory; give a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; give the file ordinary permissions
        with os.fdopen(fd, "wb") as fh:
            fd = -1
            write(fh)
            closed_by_writer = fh.closed  # some writers close the handle they are given
            if not closed_by_writer:
                fh.flush()
                os.fsync(fh.fileno())
        if closed_by_writer:
            with open(tmp, "rb") as again:
                os.fsync(again.fileno())
        os.replace(tmp, path)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_many(writers: dict[str | os.PathLike, Writer]) -> list[Path]:
    """Write several files that belong together: all data first, then all renames.

    Every file is written to its temporary sibling and fsynced before the first rename,
    so a failure while writing (full disk, an error in a writer) leaves every existing
    file untouched: never a new record next to an old truth sidecar.

    Parameters
    ----------
    writers : dict
        Final path -> ``write(fh)`` as in :func:`atomic_write`.

    Returns
    -------
    list of Path
        The written paths, in the order given.
    """
    staged: list[tuple[Path, Path]] = []
    try:
        for path, write in writers.items():
            path = Path(path)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.staged")
            atomic_write(tmp, write)
            staged.append((tmp, path))
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        raise
    for parent in {path.parent for _, path in staged}:
        _fsync_dir(parent)
    return [path for _, path in staged]


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda fh: fh.write(data))


def atomic_savefig(fig: object, path: str | os.PathLike, fmt: str = "png", **kwargs: object) -> Path:
    """Save a matplotlib figure to ``path`` atomically, in format ``fmt`` whatever the name."""
    return atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, **kwargs))  # type: ignore[attr-defined]


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike) -> Iterator[Path]:
    """Build a set of files in a temporary sibling directory and put it at ``path`` whole.

    Yields the temporary directory; write every file of the set into it. When the block
    ends without an error, an existing ``path`` is moved aside, the new directory is
    renamed to ``path`` and the old set is removed. On an error the temporary directory
    is removed and the previous set at ``path`` is left intact.

    Parameters
    ----------
    path : path-like
        Final directory. Everything in an existing ``path`` is replaced: callers check
        first that it holds only a previous set (see e.g.
        :func:`amb_env.discrepancy.report.check_output_dir`).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path}: exists and is not a directory; give a directory name")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".new", dir=path.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if path.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
        os.replace(path, old / "set")
    try:
        os.replace(tmp, path)
    except BaseException:
        if old is not None:
            os.replace(old / "set", path)
            shutil.rmtree(old, ignore_errors=True)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(path.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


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
