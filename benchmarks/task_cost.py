"""What one render task costs, for docs/scaling.md: CPU seconds, bytes and memory per task.

    .venv/bin/python -m benchmarks cost [--scenes ci-small,paper-sim,...]

Each row renders its scene twice with ``occbench --quiet render`` into fresh temporary folders:
once with a single task (``--poses 1``, or ``--frames 1`` for a family) and once with more.  The
difference of the two runs' CPU time (user + system of the child, ``getrusage``), divided by the
difference in tasks, is the cost of one task without the start-up (imports, scene build, kernel
compiles), which is the first run's CPU time less one task.  CPU seconds depend little on what
else the machine runs; wall seconds do, and are printed for the record only.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# name: (scene file, extra arguments, task flag, (small, large) task counts)
CASES = {
    "ci-small": ("scenes/ci-small.yaml", [], "--poses", (1, 4)),
    "paper-sim": ("scenes/paper-sim.yaml", [], "--poses", (1, 5)),
    "paper-sim-0.25": ("scenes/paper-sim.yaml", ["--scale", "0.25"], "--poses", (1, 16)),
    "random-offices": ("scenes/random-offices.yaml", [], "--frames", (1, 9)),
}


def _run(args: list[str], out: Path) -> tuple[float, float, float, int, int]:
    """(CPU s, wall s, peak RSS GiB, image bytes, images) of one ``occbench render``."""
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "benchmark.run.cli", "--quiet", "render", *args,
                             "--out", str(out)], cwd=ROOT, stdout=subprocess.DEVNULL)
    _, status, ru = os.wait4(proc.pid, 0)          # this child's own usage
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t
    if proc.returncode:
        raise SystemExit(f"occbench render {' '.join(args)} failed (exit {proc.returncode})")
    images = [p for p in (out / "images").iterdir() if p.is_file()]
    return (ru.ru_utime + ru.ru_stime, wall, ru.ru_maxrss / 2 ** 20,
            sum(p.stat().st_size for p in images), len(images))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    a = ap.parse_args(argv)
    names = [s for s in a.scenes.split(",") if s]
    bad = [s for s in names if s not in CASES]
    if bad:
        print(f"unknown case(s) {', '.join(bad)}; choose from {', '.join(CASES)}", file=sys.stderr)
        return 2
    print(f"# {os.cpu_count()} CPUs; CPU s = user + system of the render process")
    print("| case | frames / task | CPU s / task | CPU s / frame | bytes / frame | start-up CPU s "
          "| peak RSS GiB | wall s (small, large run) |")
    print("|---|---|---|---|---|---|---|---|")
    for name in names:
        scene, extra, unit, (n1, n2) = CASES[name]
        with tempfile.TemporaryDirectory(prefix="occbench-cost-") as tmp:
            c1, w1, _, b1, f1 = _run([scene, *extra, unit, str(n1)], Path(tmp) / "a")
            c2, w2, rss, b2, f2 = _run([scene, *extra, unit, str(n2)], Path(tmp) / "b")
        per_task = (c2 - c1) / (n2 - n1)
        frames_per_task = (f2 - f1) / (n2 - n1)
        print(f"| {name} | {frames_per_task:g} | {per_task:.1f} | {per_task / frames_per_task:.2f} | "
              f"{(b2 - b1) / (f2 - f1) / 1e6:.3f} MB | {c1 - per_task:.1f} | {rss:.2f} | "
              f"{w1:.1f}, {w2:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
