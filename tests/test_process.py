"""Process-wide tuning of the environments (:mod:`amb_env.envs.process`)."""

from __future__ import annotations

import json
import platform
import signal
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from amb_env.envs import process
from amb_env.envs.process import exit_with_parent, keep_heap

# the subprocesses load the module from its file: it needs only ctypes and threadpoolctl, and
# importing the package (the environments, numba) would cost seconds per run
LOAD = f"""
import importlib.util
_spec = importlib.util.spec_from_file_location("process", {str(Path(process.__file__))!r})
process = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(process)
"""

# three touched 1 MiB arrays, then freed: glibc's default trims the heap top (> 2x its
# adaptive 1 MiB threshold) and the next round page-faults it in again. "on" applies
# tune_process(1, True) and then keep_heap() once more (idempotent); "off" tune_process(None, False).
ROUNDS = LOAD + """
import json, resource, sys, numpy as np, threadpoolctl
keep_heap, tune_process = process.keep_heap, process.tune_process
def blas_threads():
    return sorted({i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"})
before = blas_threads()
on = sys.argv[1] == "on"
tune_process(1 if on else None, on)
again = keep_heap() if on else None
def once():
    xs = [np.ones(1 << 17) for _ in range(3)]
    del xs
for _ in range(5):
    once()
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(100):
    once()
faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0) / 100
print(json.dumps(dict(before=before, after=blas_threads(), again=again, faults=faults)))
"""


def _rounds(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", ROUNDS, mode], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_keep_heap_disabled_does_nothing():
    assert keep_heap(False) is False


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_tune_process_caps_blas_and_stops_the_page_faults_of_freed_blocks():
    off = _rounds("off")
    assert off["after"] == off["before"] and off["before"] != []  # BLAS left alone
    assert off["faults"] > 100  # 3 MiB re-faulted per round: 768 pages at most
    on = _rounds("on")
    assert on["after"] == [1]  # every BLAS library capped at one thread
    assert on["again"] is True  # a second keep_heap() tunes again (mallopt accepts the same values)
    assert on["faults"] < 5


@pytest.mark.parametrize("kwargs, match", [
    (dict(malloc_tuning="yes"), "malloc_tuning = 'yes'"),
    (dict(blas_threads="x"), "blas_threads = 'x'"),
    (dict(blas_threads=0), "blas_threads = 0"),
])
def test_process_kwargs_are_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("amb_env/AMBPump-v0", **kwargs)


def test_exit_with_parent_needs_a_parent():
    assert exit_with_parent() is False  # the test process has no multiprocessing parent


# a parent with one multiprocessing child (guarded by exit_with_parent or not) that reports
# and then sleeps; the parent prints the child's report and sleeps too
ORPHAN = LOAD + """
import multiprocessing as mp, sys, threading, time
exit_with_parent = process.exit_with_parent
def child(guard, conn):
    ok = exit_with_parent() if guard else None
    conn.send((ok, sorted(t.name for t in threading.enumerate() if t.daemon)))
    time.sleep(300)
if __name__ == "__main__":
    a, b = mp.Pipe()
    mp.Process(target=child, args=(sys.argv[1] == "guard", b)).start()
    ok, daemons = a.recv()
    print(ok, ",".join(daemons) or "-", flush=True)
    time.sleep(300)
"""


@pytest.mark.parametrize("guard", [True, False], ids=["guarded", "unguarded"])
def test_exit_with_parent_ends_the_child_of_a_killed_parent(guard, group_gone):
    """Guarded, the child starts its watcher thread and exits once its parent is SIGKILLed;
    unguarded (the control), the same child outlives its parent."""
    proc = subprocess.Popen([sys.executable, "-c", ORPHAN, "guard" if guard else "none"],
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        report = proc.stdout.readline().split()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    if guard:
        assert report == ["True", "exit-with-parent"]
        assert group_gone(proc.pid), "the guarded child outlived its killed parent"
    else:
        assert report == ["None", "-"]
        assert not group_gone(proc.pid, timeout_s=2.0), "the unguarded child died too: the test shows nothing"
