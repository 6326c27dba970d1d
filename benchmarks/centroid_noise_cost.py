"""What measuring each blob's centroid noise (``truth/centroid_noise.csv``) adds to a render.

    .venv/bin/python -m benchmarks noise [SCENE ...] [--poses N] [--plain K]

For each scene, the first ``--poses`` poses are rendered as ``occbench render`` renders them
(:func:`benchmark.run.rendering.render_pose_frames`: the pose's layers, then each frame composed,
exposed and encoded) without the noise table and with it, alternately, in one process (the first
pose once beforehand, so that neither pays for the renderer's start).  Printed: seconds per pose
both ways and the ratio, wall and CPU (all the process's threads: the fairer figure on a shared
machine).  ``--plain K`` adds a third row: K plain exposures per frame, no
first-order model (what the table cost before: K = 200).  Each side is timed twice, alternately,
and the quicker of each kept (one run's ratio varied by about ±0.15).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _timed(scene, frames, by_pose, pids, measure: bool, env: str | None) -> tuple[float, float]:
    """(wall, CPU) seconds per pose (CPU: all the process's threads; the fairer figure on a
    shared machine)."""
    from benchmark.run import rendering
    old = os.environ.get("OCCBENCH_CENTROID_EXPOSURES")
    if env is None:
        os.environ.pop("OCCBENCH_CENTROID_EXPOSURES", None)
    else:
        os.environ["OCCBENCH_CENTROID_EXPOSURES"] = env
    try:
        t, c = time.perf_counter(), time.process_time()
        for pid in pids:
            rendering.render_pose_frames(scene, by_pose[pid][0].pose, by_pose[pid], measure=measure)
        return (time.perf_counter() - t) / len(pids), (time.process_time() - c) / len(pids)
    finally:
        if old is None:
            os.environ.pop("OCCBENCH_CENTROID_EXPOSURES", None)
        else:
            os.environ["OCCBENCH_CENTROID_EXPOSURES"] = old


def plain_exposures(K: int):
    """A context in which the noise is measured by K exposures alone (no first-order model)."""
    from contextlib import contextmanager

    from benchmark.detect import noise_table as cn

    @contextmanager
    def ctx():
        keep = cn.linearised
        cn.linearised = lambda spec, *a: False
        try:
            yield str(K)
        finally:
            cn.linearised = keep
    return ctx()


def _row(name: str, n: int, off: tuple, on: tuple, how: str) -> None:
    print(f"{name:20s} {n:5d} {off[0]:17.2f} {on[0]:14.2f} {on[0] / off[0]:6.2f} {off[1]:14.2f} "
          f"{on[1]:11.2f} {on[1] / off[1]:6.2f}  {how}")


def main(argv=None) -> int:
    from benchmark.run import plan as P
    from benchmark.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenes", nargs="*", default=["ci-small", "paper-sim"])
    ap.add_argument("--poses", type=int, default=2)
    ap.add_argument("--plain", type=int, default=0, help="also K plain exposures per frame (0: no)")
    a = ap.parse_args(argv)
    print(f"{'scene':20s} {'poses':>5s} {'without (s/pose)':>17s} {'with (s/pose)':>14s} {'ratio':>6s} "
          f"{'CPU-s without':>14s} {'CPU-s with':>11s} {'ratio':>6s}  how")
    for name in a.scenes:
        scene = load_scene(name if name.endswith(".yaml") else f"scenes/{name}.yaml")
        frames = P.plan(scene)
        by_pose: dict = {}
        for fr in frames:
            by_pose.setdefault(fr.pose.pose_id, []).append(fr)
        pids = sorted(by_pose)[: a.poses]
        _timed(scene, frames, by_pose, pids[:1], False, None)          # the renderer warm
        # each side twice, alternately, the quicker of each: one run of either moved by a tenth
        off = _timed(scene, frames, by_pose, pids, False, None)
        on = _timed(scene, frames, by_pose, pids, True, None)
        off = tuple(map(min, off, _timed(scene, frames, by_pose, pids, False, None)))
        on = tuple(map(min, on, _timed(scene, frames, by_pose, pids, True, None)))
        _row(scene.name, len(pids), off, on, "default method")
        if a.plain:
            with plain_exposures(a.plain) as k:
                plain = _timed(scene, frames, by_pose, pids, True, k)
            _row(scene.name, len(pids), off, plain, f"{a.plain} plain exposures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
