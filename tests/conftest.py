"""Shared test helpers."""

from __future__ import annotations

import os
import signal
import time

import pytest


def _group_gone(pgid: int, timeout_s: float = 30.0) -> bool:
    """Whether every process of group ``pgid`` has exited within ``timeout_s``; survivors
    are killed either way, so that a failing test leaves nothing behind."""
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.2)
    os.killpg(pgid, signal.SIGKILL)
    return False


@pytest.fixture
def group_gone():
    """``group_gone(pgid) -> bool``: see :func:`_group_gone`."""
    return _group_gone
