"""What a moving phone costs to render: a static frame and a motion frame side by side.

    .venv/bin/python -m benchmarks motion [SCENE] [--scale S] [--poses N] [--repeat R]
                                          [--speed M_S] [--rate DEG_S] [--height M] [--camera NAME]

Per pose, the layers of the same pose are rendered still and moving (``benchmark.world.motion``:
``draw_motion`` with ``--speed`` and ``--rate``, 1 m/s and 30 deg/s by default, a walking user),
``--repeat`` times each, alternately (so that the load of a shared machine falls on both alike),
after one untimed render of each (kernel compiles).  Times are the process's CPU seconds
(Mitsuba's threads included: they depend far less than wall seconds on what else the machine
runs) and wall seconds, medians over the repeats.  The target is a motion frame at most 1.5x a
static one.  Poses below ``--height`` (default 1.0 m, a hand's height) are raised to it, so that
a phone lying on the floor does not move under it (its view would be blocked, and cheap).
Also printed: the pixels of the direct-image windows (a moving disk's is larger: its smear and
skew), and the motion's largest rolling-shutter shift and blur of an LED's image.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmark.world import motion as M  # noqa: E402
from benchmark.core.camera import Camera  # noqa: E402
from benchmark.core.frames import Pose, visible  # noqa: E402
from benchmark.world.geometry import led_map, poses
from benchmark.scene import load_scene, scene_from_dict  # noqa: E402


def _timed(fn):
    c, w = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c, time.perf_counter() - w


def _window_px(layers) -> int:
    return sum(t.shape[0] * t.shape[1] for v in layers.leds._layers.values() for _, _, t in v.tiles)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", nargs="?", default="ci-small")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--poses", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--speed", type=float, default=1.0, help="m/s")
    ap.add_argument("--rate", type=float, default=30.0, help="deg/s")
    ap.add_argument("--height", type=float, default=1.0, help="raise lower poses to this z (m)")
    ap.add_argument("--camera", help="another camera preset (scenes/cameras), e.g. sm-j730gm-front")
    ap.add_argument("--spp", type=int, default=None)
    ap.add_argument("--led-spp", type=int, default=None)
    a = ap.parse_args(argv)

    import benchmark.render as R
    scene = load_scene(a.scene)
    if a.camera:
        d = scene.to_dict()
        d["camera"] = a.camera
        scene = scene_from_dict(d)
    cam = Camera.from_spec(scene.camera, a.scale)
    ro = M.Readout.of(scene, cam)
    spp = a.spp or scene.render.spp
    led_spp = R.led_spp_of(scene, spp) if a.led_spp is None else a.led_spp
    lm = led_map(scene)
    print(f"# {scene.name}: {cam.width} x {cam.height} px, {scene.leds.n} LEDs, spp {spp}, led_spp "
          f"{led_spp}; exposure {ro.exposure_s * 1e3:g} ms, readout {ro.n_lines} lines x "
          f"{ro.line_time_s * 1e6:.3g} us; motion {a.speed:g} m/s, {a.rate:g} deg/s; "
          f"variant {R.setup_variant(scene.render.variant)}, {os.cpu_count()} CPUs", flush=True)
    rows = []
    for p in poses(scene)[: a.poses]:
        C = np.array([p.C[0], p.C[1], max(p.C[2], a.height)])
        still = Pose(p.pose_id, C, p.R_wc)
        moving = M.with_motion(still, *M.draw_motion(scene.seed, p.pose_id, a.speed, a.rate))
        render = {k: (lambda q=q: R.render_pose(scene, cam, q, spp=spp, led_spp=led_spp))
                  for k, q in (("static", still), ("motion", moving))}
        px = {k: _window_px(f()) for k, f in render.items()}          # untimed: compiles
        t = {k: [] for k in render}
        for _ in range(a.repeat):
            for k, f in render.items():
                t[k].append(_timed(f)[1:])
        med = {k: np.median(np.array(v), axis=0) for k, v in t.items()}
        vis = visible(cam, still, lm)
        X = lm.positions[vis]
        uv0 = M.mid_readout_pixels(cam, moving, X)
        t_led = ro.line_start(uv0[:, 1 - ro.axis]) + ro.exposure_s / 2   # its own lines' time
        at = np.array([M.project_at(cam, moving, X[j:j + 1], t_led[j])[0, 0] for j in range(len(X))])
        skew = float(np.linalg.norm(at - uv0, axis=1).max()) if len(X) else 0.0
        blur = float(M.exposure_blur_px(cam, moving, X, ro.exposure_s).max()) if len(X) else 0.0
        rows.append((p.pose_id, med["static"], med["motion"], px, skew, blur))
        print(f"pose {p.pose_id} done", flush=True)

    print(f"\n{'pose':>4} {'static CPU s':>12} {'motion CPU s':>12} {'ratio':>6} "
          f"{'static wall':>11} {'motion wall':>11} {'ratio':>6} {'window px s/m':>15} "
          f"{'skew px':>8} {'blur px':>8}")
    for pid, s, m, px, skew, blur in rows:
        print(f"{pid:>4} {s[0]:12.2f} {m[0]:12.2f} {m[0] / s[0]:6.2f} {s[1]:11.2f} {m[1]:11.2f} "
              f"{m[1] / s[1]:6.2f} {px['static']:>7}/{px['motion']:<7} {skew:8.2f} {blur:8.3f}")
    cs = sum(r[1][0] for r in rows)
    cm = sum(r[2][0] for r in rows)
    print(f"{'all':>4} {cs:12.2f} {cm:12.2f} {cm / cs:6.2f}   (target: motion <= 1.5 x static)")
    print("skew: the largest shift of a visible LED's image from its mid-readout projection "
          "(the pose at its own lines' time); blur: its image's motion within one exposure")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
