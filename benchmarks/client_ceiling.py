"""How many frames per second one ``occbench render`` client can accept, bytes back vs worker-written.

    .venv/bin/python -m benchmarks client [--tasks 12] [--frames-per-task 7] [--frame-mb 4.35]

Synthetic frames of the paper size (12.8 MP 16-bit PNG, about 4.35 MB, random bytes: as
incompressible as the noise), 7 a task as a paper-sim pose gives.  Two measurements per mode:

- ``accept``: the client's own work per task in this process, nothing rendered or sent: bytes back,
  ``DatasetWriter.write`` of each frame (sha256, write, fsync, journal); worker-written,
  ``DatasetWriter.record`` of the entries a worker sent (journal).
- ``dask``: end to end through a Dask scheduler and one worker, each its own process, as on a
  cluster: the worker makes the task's files from its cache and returns them (bytes back), or
  puts them into the dataset itself and returns their entries (``benchmark.data.store.run_and_put``).
  The client process runs ``benchmark.run.executor.run_tasks`` with the render path's writer; its CPU
  time (all its threads, ``getrusage``) per frame is what it costs to accept a frame.

The ceiling is 1 / (client CPU s per frame): the frames per second one client core keeps up with,
however many workers feed it.  Wall rates are printed for the record: here the worker and the
client share the machine's cores.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER_FRAME_BYTES = 4_350_000          # docs/scaling.md: a 12.8 MP paper-sim frame, 16-bit PNG

_cache: dict[tuple[int, int], list[bytes]] = {}


def synthetic_files(task: int, frames: int, frame_bytes: int) -> dict[str, bytes]:
    """A task's frames: random bytes of the paper size, made once per process (not timed on the
    client: this is the worker's render)."""
    key = (frames, frame_bytes)
    if key not in _cache:
        rng = __import__("numpy").random.default_rng(19)
        _cache[key] = [rng.bytes(frame_bytes) for _ in range(frames)]
    return {f"images/frame_{task * frames + j:06d}.png": b for j, b in enumerate(_cache[key])}


def _cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _writer(root: Path):
    from benchmark.data.writer import DatasetWriter
    from benchmark.scene import load_scene

    return DatasetWriter(root, load_scene(str(ROOT / "scenes/ci-small.yaml")), resume=False)


def accept(mode: str, tasks: int, frames: int, frame_bytes: int, root: Path) -> tuple[float, float]:
    """(client CPU s, wall s) to accept ``tasks`` tasks' files in this process."""
    from benchmark.data.store import put_files

    w = _writer(root)
    results = []
    for t in range(tasks):                  # the workers' side, before the clock
        files = synthetic_files(t, frames, frame_bytes)
        results.append(files if mode == "bytes" else put_files(str(root), files))
    c0, t0 = _cpu(), time.perf_counter()
    for files in results:
        for rel, data in files.items():
            w.write(rel, data) if mode == "bytes" else w.record(rel, data)
        w.commit("partial")
    c1, t1 = _cpu(), time.perf_counter()
    w.close()
    return c1 - c0, t1 - t0


def _start(cmd: list[str], env: dict) -> subprocess.Popen:
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def dask(mode: str, tasks: int, frames: int, frame_bytes: int, root: Path, address: str) -> tuple[float, float]:
    """(client CPU s, wall s) of ``run_tasks`` through the scheduler at ``address``."""
    from benchmark.run.executor import run_tasks
    from benchmark.data.store import run_and_put

    w = _writer(root)
    args = [(t, (t, frames, frame_bytes)) for t in range(tasks)]
    fn = synthetic_files
    if mode == "workers":
        fn, args = run_and_put, [(t, (str(root), synthetic_files, *a)) for t, a in args]

    def done(_key, files) -> None:
        for rel, data in files.items():
            w.record(rel, data) if isinstance(data, dict) else w.write(rel, data)
        w.commit("partial")

    run_tasks(fn, args[:2], done, executor="dask", scheduler=address, progress=False)   # warm: imports, cache
    c0, t0 = _cpu(), time.perf_counter()
    run_tasks(fn, args[2:], done, executor="dask", scheduler=address, progress=False)
    c1, t1 = _cpu(), time.perf_counter()
    w.close()
    return c1 - c0, t1 - t0


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks client", description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", type=int, default=12)
    ap.add_argument("--frames-per-task", type=int, default=7)
    ap.add_argument("--frame-mb", type=float, default=PAPER_FRAME_BYTES / 1e6)
    a = ap.parse_args(argv)
    fb, fpt = int(a.frame_mb * 1e6), a.frames_per_task
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    tmp = Path(tempfile.mkdtemp(prefix="occbench-client-"))
    port = 8786 + os.getpid() % 1000
    address = f"tcp://127.0.0.1:{port}"
    dask_bin = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [_start([*dask_bin, "--port", str(port), "--dashboard-address", ":0"], env)]
    rows = []
    try:
        time.sleep(3)
        procs.append(_start([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                             "--nthreads", "1", "--memory-limit", "0"], env))
        time.sleep(5)
        for how in ("accept", "dask"):
            for mode in ("bytes", "workers"):
                root = tmp / f"{how}-{mode}"
                n = a.tasks if how == "accept" else a.tasks + 2
                cpu, wall = (accept(mode, n, fpt, fb, root) if how == "accept"
                             else dask(mode, n, fpt, fb, root, address))
                rows.append((how, mode, a.tasks * fpt, cpu, wall))
                shutil.rmtree(root, ignore_errors=True)
    finally:
        for p in procs[::-1]:
            p.terminate()
            p.wait()
        shutil.rmtree(tmp, ignore_errors=True)
    _print(rows, fb)
    return 0


def _print(rows, frame_bytes: int) -> None:
    print(f"frames of {frame_bytes / 1e6:.2f} MB (random bytes); the client's CPU s (all its threads)")
    print("| path | who writes | frames | client CPU ms / frame | ceiling frames/s (1 core) | "
          "wall frames/s here | ceiling ratio |")
    print("|---|---|---|---|---|---|---|")
    by = {(h, m): (n, c, w) for h, m, n, c, w in rows}
    for (h, m), (n, c, w) in by.items():
        ratio = (by[(h, "bytes")][1] / by[(h, "bytes")][0]) / max(c / n, 1e-9)
        print(f"| {h} | {'client (bytes back)' if m == 'bytes' else 'workers'} | {n} | {1e3 * c / n:.3f} | "
              f"{n / max(c, 1e-9):,.0f} | {n / w:,.0f} | {ratio:,.1f} |")
