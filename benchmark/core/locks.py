"""Advisory file locks that die with their process: the one way occbench keeps a second process
out of a dataset or a report folder while the first writes it."""
from __future__ import annotations

import os
from pathlib import Path


def try_lock(path: Path, mode: int = 0o644) -> int | None:
    """An exclusive ``flock`` on ``path`` (created with ``mode``): its file descriptor, to close
    when done, or None where another process holds it.  The kernel drops it when the process
    ends, however it ends (SIGKILL included).  Where the file system has no ``flock`` (some
    network file systems, Windows) the descriptor is returned unlocked: a lock that cannot be had is no
    reason to refuse the work."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, mode)
    try:
        import fcntl                      # (none on Windows: the descriptor alone)
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    except (ImportError, OSError):
        pass
    return fd
