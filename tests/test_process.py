"""Process-wide tuning of the environments (:mod:`amb_env.envs.process`)."""

from __future__ import annotations

import platform
import subprocess
import sys

import gymnasium as gym
import pytest

from amb_env.envs.process import exit_with_parent, keep_heap

# three touched 1 MiB arrays, then freed: glibc's default trims the heap top (> 2x its
# adaptive 1 MiB threshold) and the next round page-faults it in again
ROUNDS = """
import resource, sys, numpy as np
from amb_env.envs.process import exit_with_parent, keep_heap
tuned = keep_heap() if sys.argv[1] == "1" else False
def once():
    xs = [np.ones(1 << 17) for _ in range(3)]
    del xs
for _ in range(5):
    once()
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(100):
    once()
print(tuned, (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0) / 100)
"""


def _faults(tuned: bool) -> tuple[str, float]:
    out = subprocess.run([sys.executable, "-c", ROUNDS, "1" if tuned else "0"], capture_output=True,
                         text=True, check=True).stdout.split()
    return out[0], float(out[1])


def test_keep_heap_disabled_does_nothing():
    assert keep_heap(False) is False


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_keep_heap_stops_the_page_faults_of_freed_blocks():
    flag, default = _faults(False)
    assert flag == "False" and default > 100  # 3 MiB re-faulted per round: 768 pages at most
    flag, tuned = _faults(True)
    assert flag == "True" and tuned < 5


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
