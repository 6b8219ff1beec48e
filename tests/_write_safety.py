"""Helpers of the write-safety tests: a read-only directory and a file-size limit (``ulimit -f``)."""

from __future__ import annotations

import contextlib
import os
import resource
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def read_only_dir(path: Path) -> Iterator[Path]:
    """``path`` made read-only for the duration (``chattr +i`` as root, where modes do not bind)."""
    if os.geteuid() == 0:
        if shutil.which("chattr") is None:
            pytest.skip("root without chattr: cannot make a read-only directory")
        if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
            pytest.skip("chattr +i is not supported here")
        try:
            yield path
        finally:
            subprocess.run(["chattr", "-i", str(path)], check=True)
    else:
        mode = path.stat().st_mode
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(mode)


def limit_file_size(max_bytes: int):
    """``preexec_fn`` for a child with ``ulimit -f`` = ``max_bytes`` and SIGXFSZ ignored (a full disk)."""

    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (max_bytes, max_bytes))

    return apply


def run_python(code: str, *, preexec_fn=None, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run ``code`` in a child interpreter on this checkout."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          preexec_fn=preexec_fn, timeout=timeout, cwd=ROOT)


def hidden_leftovers(folder: Path) -> list[str]:
    """Temporary files a writer left behind (names starting with a dot)."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))
