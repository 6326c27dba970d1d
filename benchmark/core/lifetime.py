"""Worker processes that die with their parent.

A pool worker waits on a pipe whose write end it holds itself, so when its parent is killed with
SIGKILL (no clean-up runs) it never sees end-of-file and waits forever, an orphan holding its
memory.  Every pool occbench starts calls :func:`die_with_parent` first in each worker (as its
initializer, or first thing in its target).
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1          # <linux/prctl.h>
WATCH_PERIOD_S = 0.5          # the portable fallback's polling period


def die_with_parent(owner: int) -> None:
    """Make this process exit when ``owner`` dies: the pid of the process that started the pool,
    taken there (``os.getpid()``) and passed in, so that a parent already gone is noticed.

    On Linux the kernel sends SIGKILL when the parent dies (:func:`parent_death_signal`): for a
    fork or spawn pool the parent is ``owner`` itself; for a forkserver child it is the fork
    server, which dies with ``owner`` in turn (``benchmark.solve._forkserver``).  The request covers a
    death after it is made only, so ``owner`` is checked once more afterwards.  Elsewhere a daemon
    thread polls ``owner``."""
    if parent_death_signal():
        if not alive(owner):
            os._exit(1)
        return
    threading.Thread(target=_watch, args=(owner,), daemon=True, name="occbench-parent-watch").start()


def parent_death_signal() -> bool:
    """Ask the kernel for SIGKILL when the parent dies; False where that cannot be asked.

    The parent, to the kernel, is the thread that started this process: the process must be
    started from a thread that lives as long as the pool does (every pool here is)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(owner: int) -> None:
    while alive(owner):
        time.sleep(WATCH_PERIOD_S)
    os._exit(1)                # no one is left to report to: skip every clean-up


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, counts as dead)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rpartition(b")")[2].split()[0]    # the name, in (), may hold spaces
        return state not in (b"Z", b"X")
    except FileNotFoundError:
        if os.path.isdir("/proc/self"):
            return False                  # /proc works: no such process
    except (OSError, IndexError):
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


__all__ = ["alive", "die_with_parent", "parent_death_signal"]
