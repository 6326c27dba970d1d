"""Where tasks run: in this process, a local process pool, or a Dask cluster.

A task is ``(key, args)``; ``fn(*args)`` returns the files it produced, and ``on_done(key, files)``
is called in this process as each finishes, so writes (and the manifest) stay in one place.  A
task's randomness comes from its key through the scene seed, never from the worker that ran it, so
the bytes do not depend on the executor, the worker count or the order of completion.
"""
from __future__ import annotations

import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Sequence

EXECUTORS = ("local", "dask")


def _init_worker(threads: int) -> None:
    os.environ["OCCBENCH_DRJIT_THREADS"] = str(threads)


def drjit_threads() -> int | None:
    v = os.environ.get("OCCBENCH_DRJIT_THREADS")
    return int(v) if v else None


def _call(fn: Callable, args: tuple, threads: int | None) -> Any:
    if threads:
        os.environ["OCCBENCH_DRJIT_THREADS"] = str(threads)
    return fn(*args)


def run_tasks(fn: Callable[..., dict], tasks: Sequence[tuple[Any, tuple]], on_done: Callable[[Any, dict], None],
              *, executor: str = "local", workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, unit: str = "task", frames_per_task: int = 1, desc: str = "",
              retries: int = 2) -> None:
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise ValueError(f"--executor: {executor!r} is not one of {', '.join(EXECUTORS)}")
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
            threads = max(1, (os.cpu_count() or 1) // workers)
            import multiprocessing as mp
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                     initargs=(threads,)) as pool:
                pending = {pool.submit(fn, *args): key for key, args in tasks}
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        on_done(pending.pop(fut), fut.result())
                        bar.update(frames_per_task)
    finally:
        bar.close()


def _run_dask(fn, tasks, on_done, workers, scheduler, bar, frames_per_task, retries) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ValueError("--executor dask needs dask.distributed: pip install 'occbench[dist]'") from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        n = workers or 2
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})) or (workers or 1))
        threads = max(1, (os.cpu_count() or 1) // n_workers) if cluster is not None else None
        futs = {client.submit(_call, fn, args, threads, key=f"occbench-{key}-{os.getpid()}",
                              retries=retries, pure=False): key for key, args in tasks}
        for fut in as_completed(futs):
            on_done(futs[fut], fut.result())
            bar.update(frames_per_task)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
