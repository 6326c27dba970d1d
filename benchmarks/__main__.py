"""The performance harness: ``python -m benchmarks [solvers|render|motion|detect|evaluate|cost|budget|client|noise] [ARGS...]``.

Each harness measures the candidate and its reference side by side in one run and prints a table
with ratios; no test asserts a timing.  With no argument, all run with their defaults.
"""
import sys

from . import (bench_detect, bench_evaluate, bench_solvers, budget_cost, centroid_noise_cost,
               client_ceiling, motion_speed, render_speed, task_cost)

HARNESSES = {"solvers": bench_solvers.main, "render": render_speed.main, "motion": motion_speed.main,
             "detect": bench_detect.main,
             "evaluate": bench_evaluate.main, "cost": task_cost.main, "budget": budget_cost.main,
             "client": client_ceiling.main, "noise": centroid_noise_cost.main}


def main(argv: list[str]) -> int:
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    if argv and argv[0] in HARNESSES:
        return HARNESSES[argv[0]](argv[1:])
    if argv:
        print(f"unknown harness {argv[0]!r}; choose one of {', '.join(HARNESSES)}", file=sys.stderr)
        return 2
    code = 0
    for name, fn in HARNESSES.items():
        print(f"\n== {name} ==")
        code |= fn([])
    return code


sys.exit(main(sys.argv[1:]))
