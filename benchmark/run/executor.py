"""Where tasks run: in this process, a local process pool, or a Dask cluster.

A task is ``(key, args)``; ``fn(*args)`` returns the files it produced (or, where the workers write
them into the dataset, their entries: :func:`benchmark.data.store.run_and_put`), and
``on_done(key, files)`` is called in this process as each finishes, so the record of what is
finished (the journal and the manifest) stays in one place.  A
task's randomness comes from its key through the scene seed, never from the worker that ran it, so
the bytes do not depend on the executor, the worker count or the order of completion.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import socket
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Sequence
from urllib.parse import urlsplit

from tqdm import tqdm

from benchmark.core.exceptions import UsageError
from benchmark.core.lifetime import die_with_parent
from benchmark.core.proc import DRJIT_THREADS_ENV, cores

EXECUTORS = ("local", "dask")
IN_FLIGHT_PER_WORKER = 4       # tasks submitted ahead per worker slot
CONNECT_TIMEOUT_S = 20         # to reach an external scheduler


def _init_worker(threads: int, owner: int) -> None:
    die_with_parent(owner)          # a killed `occbench render` leaves no worker behind
    os.environ[DRJIT_THREADS_ENV] = str(threads)


def _worker_share() -> int | None:
    """On a Dask worker of an external cluster: its cores divided among its task threads."""
    try:
        from distributed import get_worker
        w = get_worker()
    except (ImportError, ValueError):
        return None
    nthreads = getattr(getattr(w, "state", None), "nthreads", None) or getattr(w, "nthreads", 1) or 1
    return max(1, cores() // int(nthreads))


def _call(fn: Callable, args: tuple, threads: int | None) -> Any:
    if threads is None and not os.environ.get(DRJIT_THREADS_ENV):
        threads = _worker_share()
    if threads:
        os.environ[DRJIT_THREADS_ENV] = str(threads)
    return fn(*args)


def run_tasks(fn: Callable[..., dict], tasks: Sequence[tuple[Any, tuple]], on_done: Callable[[Any, dict], None],
              *, executor: str = "local", workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, unit: str = "task", frames_per_task: int = 1, desc: str = "",
              retries: int = 2) -> None:
    if executor not in EXECUTORS:
        raise UsageError(f"--executor: {executor!r} is not one of {', '.join(EXECUTORS)}")
    bar = tqdm(total=len(tasks) * frames_per_task, desc=desc, unit="frame", disable=not progress,
               dynamic_ncols=True)
    try:
        if executor == "dask":
            _run_dask(fn, tasks, on_done, workers, scheduler, bar, frames_per_task, retries)
        elif not workers or workers <= 1:
            for key, args in tasks:
                on_done(key, fn(*args))
                bar.update(frames_per_task)
        else:
            threads = max(1, cores() // workers)
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                     initargs=(threads, os.getpid())) as pool:
                # a bounded window of tasks in flight: 10^6 tasks are not 10^6 pickled futures
                it, pending = iter(tasks), {}

                def fill() -> None:
                    for key, args in it:
                        pending[pool.submit(fn, *args)] = key
                        if len(pending) >= IN_FLIGHT_PER_WORKER * workers:
                            return

                fill()
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        on_done(pending.pop(fut), fut.result())
                        bar.update(frames_per_task)
                    fill()
    finally:
        bar.close()


def check_scheduler(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast, before anything is written, when a Dask scheduler's address is unreachable."""
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        host, port = parts.hostname, parts.port or 8786
    except ValueError:
        raise UsageError(f"--scheduler {address}: not an address like tcp://host:8786") from None
    if not host:
        raise UsageError(f"--scheduler {address}: not an address like tcp://host:8786")
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise UsageError(f"--scheduler {address}: cannot reach the Dask scheduler ({exc.strerror or exc})") from None


def _run_dask(fn, tasks, on_done, workers, scheduler, bar, frames_per_task, retries) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise UsageError("--executor dask needs dask.distributed: pip install 'occbench[dist]'") from None
    for name in [n for n in logging.root.manager.loggerDict if n.split(".")[0] == "distributed"]:
        lg = logging.getLogger(name)      # dask configures its loggers at import: quiet them again
        if lg.level < logging.WARNING:
            lg.setLevel(logging.WARNING)
    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise UsageError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({msg})") from None
    else:
        n = workers or 2
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.WARNING)
        client = Client(cluster)
    try:
        info = client.scheduler_info().get("workers", {})
        n_workers = max(1, len(info) or (workers or 1))
        slots = max(1, sum(int(w.get("nthreads", 1)) for w in info.values()) or n_workers)
        # LocalCluster: this machine's cores shared out; an external cluster: each worker's own
        # cores over its task threads (see _worker_share), unless its environment sets them.
        threads = max(1, cores() // n_workers) if cluster is not None else None
        it, futs, done = iter(tasks), {}, as_completed()

        def submit_next() -> bool:
            for key, args in it:
                fut = client.submit(_call, fn, args, threads, key=f"occbench-{key}-{os.getpid()}",
                                    retries=retries, pure=False)
                futs[fut] = key
                done.add(fut)
                return True
            return False

        # a bounded window in flight (the scheduler and this process hold O(window), not O(tasks))
        for _ in range(IN_FLIGHT_PER_WORKER * slots):
            if not submit_next():
                break
        for fut in done:
            key = futs.pop(fut)
            on_done(key, fut.result())
            fut.release()
            bar.update(frames_per_task)
            submit_next()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
