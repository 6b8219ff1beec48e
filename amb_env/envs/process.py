"""Process-wide tuning that the environments apply at construction, and a guard for
pool workers (:func:`exit_with_parent`).

Both settings act on the whole process, so they are kwargs of the environment
(:class:`~amb_env.envs.config.EnvConfig`) with a value that leaves the process alone:

* ``blas_threads``: cap on the BLAS thread pool (:func:`limit_blas_threads`).
* ``malloc_tuning``: glibc's allocator keeps its heap (:func:`keep_heap`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

#: glibc ``mallopt`` parameters (``malloc.h``)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: allocations below this are served from the heap, not by a fresh ``mmap`` [bytes]
MMAP_THRESHOLD_BYTES = 32 << 20
#: free memory at the top of the heap kept for the next allocations [bytes]
TRIM_THRESHOLD_BYTES = 64 << 20


def limit_blas_threads(n: int | None) -> None:
    """Cap BLAS threads process-wide (``None``: leave as is).

    The simulator and the detectors issue many small matrix products per step; with
    OpenBLAS's thread pool they run slower than on one thread, and under load
    dramatically so (timings in ``docs/benchmarks.md``).
    """
    if n is not None:
        import threadpoolctl

        threadpoolctl.threadpool_limits(n, user_api="blas")


@functools.cache
def _mallopt():
    """glibc's ``mallopt``, or ``None`` where there is none (musl, macOS, Windows)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        fn = libc.mallopt
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return fn


def keep_heap(enabled: bool = True) -> bool:
    """Make glibc keep freed memory for reuse instead of handing it back at once.

    A step allocates block-sized temporaries (inputs, outputs, spectra: 0.1 to 1 MB at 32
    sub-environments) and frees them again. glibc's default gives such memory back to the
    kernel (``mmap``/``munmap`` above its adaptive threshold, a ``brk`` trim at the heap
    top), so the next step page-faults it in again (its measured cost:
    ``docs/benchmarks.md``). This sets ``M_MMAP_THRESHOLD`` to 32 MiB and
    ``M_TRIM_THRESHOLD`` to 64 MiB, so up to 64 MiB of free heap stays mapped.
    ``scripts/bench_env.py`` reports the faults per step (``minor_faults_per_step``).

    Parameters
    ----------
    enabled : bool
        ``False`` does nothing.

    Returns
    -------
    bool
        Whether the allocator was tuned (``False`` off glibc, or when ``enabled`` is
        ``False``).
    """
    fn = _mallopt() if enabled else None
    if fn is None:
        return False
    return bool(fn(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(fn(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


def exit_with_parent() -> bool:
    """In a ``multiprocessing`` child: end this process as soon as its parent is gone.

    A pool worker waits on its task queue, and it holds both ends of that queue's pipe,
    so it never sees the parent die. After a ``kill -9`` of a sweep (or the OOM killer)
    the workers would stay, each holding an environment (about 300 MB), for good. This
    starts a daemon thread that waits on the parent's sentinel and then calls
    ``os._exit(1)``. Use it as, or in, a pool's ``initializer``.

    Returns
    -------
    bool
        Whether there is a parent to watch (``False`` in the main process).
    """
    import multiprocessing
    import os
    import threading

    parent = multiprocessing.parent_process()
    if parent is None:
        return False

    def watch() -> None:
        parent.join()  # returns when the parent's end of the sentinel pipe closes
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
    return True


def tune_process(blas_threads: int | None, malloc_tuning: bool) -> None:
    """Apply both settings (the environments call this in their constructor)."""
    limit_blas_threads(blas_threads)
    keep_heap(malloc_tuning)


__all__ = ["exit_with_parent", "keep_heap", "limit_blas_threads", "tune_process"]
