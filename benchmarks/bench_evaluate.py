"""A full ``occbench evaluate`` of a rendered dataset (default ``data/paper-sim``: 112 frames, every
built-in solver), timed stage by stage against the target of issue 7: at most 30 s wall on the
2-core development machine.

Stages (:func:`benchmark.run.evaluation.evaluate_dataset`'s ``timings``): opening the dataset (the
manifest and every file's sha256), detection (PNG decoding and the detector, in worker
processes), solving (every solver over every frame, in worker processes), the CRLB and the
scoring, and the report (tables and plots).  Below the solve row, each solver's ``time_ms`` summed
over its frames (from ``per_frame.csv``): spread over the worker processes, so together more than
the row's wall time.  The wall time depends on what else runs on the machine, so the
load average before and after is printed, and the CPU time used (this process and its workers).

    .venv/bin/python -m benchmarks evaluate [--dataset data/paper-sim] [--out DIR] [--solver NAME ...]

Without the dataset: ``occbench render scenes/paper-sim.yaml --out data/paper-sim`` (a few minutes).
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

TARGET_S = 30.0
DEFAULT_DATASET = "data/paper-sim"
STAGES = [("open_s", "open dataset (manifest, sha256)"), ("detect_s", "detect (decode + detector)"),
          ("solve_s", "solve (all solvers)"), ("score_s", "CRLB + scoring"), ("report_s", "report (tables, plots)")]


def _cpu_s() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", help=f"a complete dataset folder (default {DEFAULT_DATASET})")
    ap.add_argument("--out", help="report folder (default: a temporary one, removed afterwards)")
    ap.add_argument("--solver", action="append", help="a solver to run (repeatable; default: all)")
    args = ap.parse_args(argv)

    from benchmark.core.exceptions import DatasetError
    from benchmark.run.evaluation import evaluate_dataset

    dataset = args.dataset or DEFAULT_DATASET
    if not (Path(dataset) / "manifest.json").is_file():
        print(f"{dataset}: no dataset, nothing timed; make it with `occbench render "
              f"scenes/paper-sim.yaml --out {dataset}`", file=sys.stderr)
        return 2 if args.dataset else 0          # `make bench` goes on without it
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="occbench-bench-eval-") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        timings: dict[str, float] = {}
        cpu0, t0 = _cpu_s(), time.perf_counter()
        try:
            evaluate_dataset(dataset, out, solvers=args.solver, progress=False, timings=timings)
        except DatasetError as e:
            print(e, file=sys.stderr)
            return 2
        wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
        import pandas as pd

        pf = pd.read_csv(out / "per_frame.csv")
        per_solver = (pf.groupby("solver")["time_ms"].sum() / 1e3).sort_values(ascending=False)
        n_frames = pf["frame_id"].nunique()
    load1 = os.getloadavg()

    print(f"occbench evaluate {dataset}: {n_frames} frames, {len(per_solver)} solver(s)")
    print(f"{'stage':46s} {'wall s':>8s} {'share':>7s}")
    for key, label in STAGES:
        v = timings.get(key, float("nan"))
        print(f"{label:46s} {v:8.2f} {v / wall:7.1%}")
        if key == "detect_s":
            print(f"{'  per frame':46s} {v / max(n_frames, 1):8.3f}")
        if key == "solve_s":
            for s, v2 in per_solver.items():
                print(f"{'  ' + s + ' (summed over its frames)':46s} {v2:8.2f}")
    print(f"{'total':46s} {wall:8.2f}")
    print(f"target {TARGET_S:.0f} s: {'met' if wall <= TARGET_S else 'MISSED'} "
          f"({wall / TARGET_S:.2f} of it); CPU {cpu:.1f} s on {os.cpu_count()} CPU(s); "
          f"load average {load0[0]:.2f} before, {load1[0]:.2f} after")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
