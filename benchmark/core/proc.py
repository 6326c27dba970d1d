"""This process's resources: how many CPUs it may use, Dr.Jit's share of them, glibc's heap.

One rule for the CPU count (:func:`cores`), used by the render path, the executors, detection,
the solver harness and the plots alike.
"""
from __future__ import annotations

import ctypes
import os

from benchmark.core.exceptions import UsageError

DRJIT_THREADS_ENV = "OCCBENCH_DRJIT_THREADS"


def _env_count(name: str) -> int | None:
    """The positive integer in environment variable ``name``; None when unset or empty."""
    v = os.environ.get(name, "").strip()
    if not v:
        return None
    try:
        n = int(v)
    except ValueError:
        n = 0
    if n < 1:
        raise UsageError(f"{name}={v!r}: must be a positive integer")
    return n


def drjit_threads() -> int | None:
    """This process's share of the cores as an executor (or the user) set it
    (``OCCBENCH_DRJIT_THREADS``); None when unset."""
    return _env_count(DRJIT_THREADS_ENV)


def cores(override: str | None = None) -> int:
    """The CPUs this process may use: the environment variable ``override`` where one is named and
    set (e.g. ``OCCBENCH_DETECT_WORKERS``), else this process's share (``OCCBENCH_DRJIT_THREADS``),
    else its CPU affinity (what a SLURM or cgroup allocation allows), else the machine's count."""
    n = (_env_count(override) if override else None) or drjit_threads()
    if n:
        return n
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def apply_drjit_threads() -> int | None:
    """Size Dr.Jit's thread pool to ``OCCBENCH_DRJIT_THREADS`` (set per worker by the executors, or
    by the user in a worker's environment); a no-op when unset.  Call after the Mitsuba variant
    is chosen (the render path does, in ``pipeline.render_pose_frames``)."""
    n = drjit_threads()
    if n:
        import drjit as dr  # only on the render path (Mitsuba's variant is set by then)
        if dr.thread_count() != n:
            dr.set_thread_count(n)
    return n


_malloc_tuned = False


def tune_malloc() -> None:
    """Keep freed frame-sized buffers in glibc's heap (one arena) instead of returning them to the
    kernel: each frame allocates and frees ~10 arrays of 51 MB at full resolution, and faulting
    their pages in anew cost a third of the frames' CPU time in the kernel (measured).  Once per
    process; a no-op where the C library is not glibc."""
    global _malloc_tuned
    if _malloc_tuned:
        return
    _malloc_tuned = True
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 1 << 30)       # M_MMAP_THRESHOLD
        libc.mallopt(-1, 1 << 31)       # M_TRIM_THRESHOLD
        libc.mallopt(-8, 1)             # M_ARENA_MAX
    except (OSError, AttributeError):
        pass
