"""What an error budget costs per source: rendered images against derived ones.

    .venv/bin/python -m benchmarks budget [SCENE] [--out DIR] [--solver NAME ...] [--scale S]

Runs ``occbench budget`` on SCENE (default: ``scenes/paper-exp-realistic.yaml`` at ``--scale``
0.1, a quick look; its own scale with ``--scale 0``) into DIR (default: a temporary folder) and
prints its ``cost.csv``: per source whether its images were rendered or derived (hard links to a
render's, the told files written anew), the seconds to make its dataset and to evaluate it.  The
solver-side sources (calibration, led_survey, placement, imu) must show ``derive`` and a dataset
time of a fraction of a render's.  A second run on the same DIR shows what resuming costs.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmark.run.budget import run_budget  # noqa: E402
from benchmark.scene import load_scene, scene_from_dict  # noqa: E402


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks budget")
    ap.add_argument("scene", nargs="?", default="scenes/paper-exp-realistic.yaml")
    ap.add_argument("--out", help="budget folder (default: a temporary one, removed after)")
    ap.add_argument("--solver", action="append", dest="solvers", default=None)
    ap.add_argument("--scale", type=float, default=0.1, help="render scale (0: the scene's own)")
    a = ap.parse_args(argv)
    scene = load_scene(a.scene)
    if a.scale:
        d = scene.to_dict()
        d["render"] = {**d["render"], "scale": a.scale}
        scene = scene_from_dict(d, f"{a.scene} (--scale {a.scale})")
    import pandas as pd

    def go(out: str) -> None:
        run_budget(scene, out, solvers=a.solvers or ["pnp_sqpnp", "va_ica_paper"], progress=False)
        cost = pd.read_csv(os.path.join(out, "cost.csv"))
        print(cost.to_string(index=False))
        r = cost[cost.images == "render"].dataset_s.median()
        dv = cost[cost.images == "derive"].dataset_s.median()
        print(f"\nmedian dataset seconds: render {r:.2f}, derive {dv:.2f} ({dv / r:.3f} x)")

    if a.out:
        go(a.out)
    else:
        with tempfile.TemporaryDirectory(prefix="occbench-budget-") as tmp:
            go(tmp)
    return 0
