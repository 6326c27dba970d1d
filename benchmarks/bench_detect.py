"""Detection on full-resolution frames: the fast detector beside the reference one, same run.

Frames: the geometry of ``scenes/paper-sim.yaml`` at the camera's full resolution (3096 x 4128
for sm-j730gm-table), every LED a uniform disk traced through the exact lens model
(``tests/synthetic.py``, 4 x 4 supersamples), a smooth bounce-light background, composed with the
scene's rolling-shutter modulation (``benchmark.sensor.compose``) and exposed by the scene's sensor
(shot, dark and read noise, PRNU/DSNU, quantisation) into the PNG's uint16 DN.  With
``--dataset DIR`` the frames are a rendered dataset's own images instead.

For each frame: the wall time of :func:`benchmark.detect.detect` (regions of interest found on a
block-max view, batched Jacobians) and of :func:`benchmark.detect.detect_reference` (whole-frame
float image, whole-frame components and median, scipy's finite differences: the detector as it
was), median of ``--repeat`` runs, their ratio, the largest centroid difference between the two
(px), and each one's centroid error against the projected LED centres (median / max, px).  Also
the time to decode the frame's 16-bit PNG (``cv2.imread(..., IMREAD_UNCHANGED)`` and
``benchmark.sensor.decode``), the other half of ``occbench evaluate``'s per-frame cost.

    .venv/bin/python -m benchmarks detect [--poses 0,5,10,15] [--mode oracle|decoded|both]
                                          [--repeat 3] [--dataset DIR] [--frames 4]
                                          [--photo [--photo-size 4128x3096]]

``--photo``: also colour JPEG photographs (``tests/phone_photos.py``: Luxapose-style bulbs, a tone
curve, sharpening, JPEG; 12.8 MP by default), beside the 16-bit frames in the same run: the time
to decode each file (``cv2.imread`` and ``benchmark.sensor.decode``), :func:`detect` (a big photo's
maps made in regions of interest) and :func:`detect_reference` (the whole-frame maps), wall and
CPU, and the photo's detect time as a multiple of the 16-bit frames'.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from benchmark import detect as D
from benchmark import sensor as S
from benchmark.core.camera import Camera
from benchmark.world.geometry import led_map, poses
from benchmark.scene import load_scene
from benchmark.core.seeds import rng

_TESTS = Path(__file__).resolve().parents[1] / "tests"


def synthetic_frame(scene, cam: Camera, pose, n_leds: int, key) -> tuple[np.ndarray, dict]:
    """(uint16 DN frame, {led_id: (u, v)} projected centres of the active, visible LEDs)."""
    if str(_TESTS) not in sys.path:
        sys.path.insert(0, str(_TESTS))
    from synthetic import projected_centres, scene_layers

    lay = scene_layers(scene, pose, cam, ss=4)
    H, W = cam.height, cam.width
    peak = max(float(np.max(v)) for v in lay.leds.values())
    yy, xx = np.mgrid[0:H:64, 0:W:64].astype(np.float32)
    bounce = 0.003 * peak * (1 + 0.5 * np.cos(3 * xx / W) * np.cos(2 * yy / H))
    lay.ambient = cv2.resize(bounce.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
    active = list(scene.leds.order[:n_leds])
    rad = S.compose(lay, active, scene, rng=rng(scene.seed, "bench-detect", key))
    dn = S.Sensor.from_spec(scene.camera, 1.0).capture(rad, rng(scene.seed, "bench-detect-noise", key))
    exp = {i: uv for i, uv in projected_centres(scene, pose, cam).items() if i in set(active)}
    return dn, exp


def _median_time(fn, repeat: int, cpu: list | None = None):
    """Median wall time of ``fn`` over ``repeat`` runs (and its median CPU time into ``cpu``: on a
    busy machine the wall time also counts other processes' turns)."""
    ts, cs, out = [], [], None
    for _ in range(max(1, repeat)):
        c, t = time.process_time(), time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    if cpu is not None:
        cpu.append(float(np.median(cs)))
    return float(np.median(ts)), out


def _errors(det, exp) -> np.ndarray:
    return np.array([np.hypot(u - exp[i][0], v - exp[i][1])
                     for i, u, v in zip(det.led_id, det.u, det.v) if i >= 0 and i in exp])


def _agreement(a, b) -> float:
    """Largest distance from a blob of ``b`` to the nearest blob of ``a`` (and back), px."""
    if len(a) == 0 and len(b) == 0:
        return 0.0
    if len(a) == 0 or len(b) == 0:
        return float("inf")
    d = np.hypot(a.u[:, None] - b.u[None, :], a.v[:, None] - b.v[None, :])
    return float(max(d.min(axis=0).max(), d.min(axis=1).max()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="paper-sim")
    ap.add_argument("--poses", default="0,5,10,15", help="pose ids of the synthetic frames")
    ap.add_argument("--leds", type=int, default=None, help="active LEDs (default: all)")
    ap.add_argument("--mode", choices=("oracle", "decoded", "both"), default="both")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per frame and detector (median)")
    ap.add_argument("--dataset", default=None, help="time a rendered dataset's images instead")
    ap.add_argument("--frames", type=int, default=4, help="with --dataset: how many frames (spread out)")
    ap.add_argument("--photo", action="store_true", help="also time colour JPEG photos")
    ap.add_argument("--photo-size", default="4128x3096", help="photo width x height (default 12.8 MP)")
    args = ap.parse_args(argv)

    frames = []          # (name, image, expected, camera, leds, kwargs)
    if args.dataset:
        from benchmark.run.evaluation import open_dataset

        ds = open_dataset(args.dataset)
        _, lp = ds.truth()
        ph = ds.camera_json.get("photometric", {})
        kw = dict(black_level=float(ph.get("black_level_dn", ds.scene.camera.sensor.black_level_dn)),
                  saturation_dn=ph.get("saturation_dn"), row_time_s=ds.camera.row_time_s,
                  modulation=ds.scene.leds.modulation)
        rows = list(ds.frames.itertuples(index=False))
        pick = np.unique(np.linspace(0, len(rows) - 1, max(1, args.frames)).round().astype(int))
        for k in pick:
            fr = rows[k]
            l_ = lp[(lp.frame_id == fr.frame_id) & (lp.visible == 1)]
            exp = {int(r.led_id): (float(r.u_px), float(r.v_px)) for r in l_.itertuples()}
            frames.append((f"frame {fr.frame_id}", S.decode(ds.image_path(fr.image)), exp, ds.camera,
                           ds.leds, kw, ds.image_path(fr.image)))
        title = f"{args.dataset}: {len(frames)} of {len(rows)} frames"
    else:
        scene = load_scene(args.scene)
        cam = Camera.from_spec(scene.camera, 1.0)
        leds = led_map(scene)
        n = args.leds or len(leds)
        kw = dict(black_level=float(scene.camera.sensor.black_level_dn),
                  row_time_s=scene.camera.sensor.row_time_s, modulation=scene.leds.modulation)
        ps = {p.pose_id: p for p in poses(scene)}
        t0 = time.perf_counter()
        for pid in [int(x) for x in args.poses.split(",") if x.strip()]:
            dn, exp = synthetic_frame(scene, cam, ps[pid], n, pid)
            frames.append((f"pose {pid}", dn, exp, cam, leds, kw, None))
        title = (f"{scene.name}: {len(frames)} synthetic frames, {n} LEDs, {cam.width}x{cam.height} "
                 f"({time.perf_counter() - t0:.1f} s to make)")
    print(title)

    # PNG decode of a 16-bit frame
    with tempfile.TemporaryDirectory() as tmp:
        dec = []
        for name, img, *_rest, path in frames:
            if path is None:
                path = Path(tmp) / "frame.png"
                ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
                path.write_bytes(buf.tobytes())
            t_imread, _ = _median_time(lambda: cv2.imread(str(path), cv2.IMREAD_UNCHANGED), args.repeat)
            t_decode, _ = _median_time(lambda: S.decode(path), args.repeat)
            dec.append((t_imread, t_decode, Path(path).stat().st_size))
    t_imread = float(np.median([d[0] for d in dec]))
    t_decode = float(np.median([d[1] for d in dec]))
    print(f"PNG decode (16-bit, {frames[0][1].shape[1]}x{frames[0][1].shape[0]}, "
          f"{np.median([d[2] for d in dec]) / 1e6:.1f} MB): cv2.imread {t_imread * 1e3:.0f} ms, "
          f"sensor.decode {t_decode * 1e3:.0f} ms (median over frames)")

    modes = ("oracle", "decoded") if args.mode == "both" else (args.mode,)
    print(f"\n{'frame':10s} {'mode':8s} {'blobs':>5s} {'ref ms':>8s} {'fast ms':>8s} {'x faster':>9s} "
          f"{'ref cpu':>8s} {'fast cpu':>8s} {'max |Δ| px':>11s} {'ref err med/max px':>19s} "
          f"{'fast err med/max px':>20s}")
    t_ref_all, t_new_all, c_ref, c_new, worst = [], [], [], [], 0.0
    for mode in modes:
        for name, img, exp, cam, leds, kw, _ in frames:
            kwm = dict(kw, mode=mode, expected=exp if mode == "oracle" else None)
            D.detect(img, cam, leds, **kwm)             # warm caches / imports
            t_ref, d_ref = _median_time(lambda: D.detect_reference(img, cam, leds, **kwm), args.repeat, c_ref)
            t_new, d_new = _median_time(lambda: D.detect(img, cam, leds, **kwm), args.repeat, c_new)
            e_ref, e_new = _errors(d_ref, exp), _errors(d_new, exp)
            agree = _agreement(d_ref, d_new)
            worst = max(worst, agree)
            t_ref_all.append(t_ref)
            t_new_all.append(t_new)

            def fmt(e):
                return f"{np.median(e):.4f}/{e.max():.4f}" if e.size else "-"
            print(f"{name:10s} {mode:8s} {len(d_new):5d} {t_ref * 1e3:8.1f} {t_new * 1e3:8.1f} "
                  f"{t_ref / t_new:9.1f} {c_ref[-1] * 1e3:8.1f} {c_new[-1] * 1e3:8.1f} {agree:11.2e} "
                  f"{fmt(e_ref):>19s} {fmt(e_new):>20s}")
    print(f"\nmedian wall: reference {np.median(t_ref_all) * 1e3:.1f} ms, fast {np.median(t_new_all) * 1e3:.1f} ms "
          f"({np.median(t_ref_all) / np.median(t_new_all):.1f}x); median CPU: reference "
          f"{np.median(c_ref) * 1e3:.1f} ms, fast {np.median(c_new) * 1e3:.1f} ms; target <= 100 ms; "
          f"largest centroid difference {worst:.2e} px")
    if args.photo:
        _photo_table(args, float(np.median(t_new_all)), float(np.median(c_new)))
    if os.getloadavg()[0] > (os.cpu_count() or 1):
        print(f"note: load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs: other processes "
              "share the machine, wall times are inflated")
    return 0


PHOTOS = (("bright", dict(overexpose=3.0)), ("clipped", dict(overexpose=10.0)),
          ("dim, dark", dict(overexpose=0.2, room=False)), ("dim, room", dict(overexpose=0.6)))


def _photo_table(args, t16: float, c16: float) -> None:
    """Colour JPEG photos beside the 16-bit frames (median detect wall ``t16``, CPU ``c16``)."""
    if str(_TESTS) not in sys.path:
        sys.path.insert(0, str(_TESTS))
    from phone_photos import phone_photo
    from test_phone_photos import camera_for, luxapose_leds

    w, h = (int(x) for x in args.photo_size.lower().split("x"))
    print(f"\n{'photo':10s} {'size':>10s} {'MB':>5s} {'imread ms':>9s} {'decode ms':>9s} {'ref ms':>8s} "
          f"{'fast ms':>8s} {'x faster':>8s} {'ref cpu':>8s} {'fast cpu':>8s} {'x 16-bit':>8s} "
          f"{'max |Δ| px':>10s} {'ids':>5s}")
    leds = luxapose_leds()
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, kw) in enumerate(PHOTOS):
            ph = phone_photo(4242 + k, width=w, height=h, transpose=False, **kw)
            path = Path(tmp) / "photo.jpg"
            path.write_bytes(ph.jpeg)
            t_imread, _ = _median_time(lambda: cv2.imread(str(path), cv2.IMREAD_COLOR), args.repeat)
            t_dec, img = _median_time(lambda: S.decode(path), args.repeat)
            cam = camera_for(ph)
            D.detect(img, cam, leds, mode="decoded")
            c_ref, c_new = [], []
            t_ref, d_ref = _median_time(lambda: D.detect_reference(img, cam, leds, mode="decoded"),
                                        args.repeat, c_ref)
            t_new, d_new = _median_time(lambda: D.detect(img, cam, leds, mode="decoded"), args.repeat, c_new)
            right = sum(int(np.argmin(np.hypot(d_new.u - u, d_new.v - v)) in np.nonzero(d_new.led_id == i)[0])
                        for i, (u, v) in ph.centres.items()) if len(d_new) else 0
            print(f"{name:10s} {w:>5d}x{h:<4d} {len(ph.jpeg) / 1e6:5.1f} {t_imread * 1e3:9.0f} "
                  f"{t_dec * 1e3:9.0f} {t_ref * 1e3:8.0f} {t_new * 1e3:8.0f} {t_ref / t_new:8.1f} "
                  f"{c_ref[0] * 1e3:8.0f} {c_new[0] * 1e3:8.0f} {t_new / t16:8.1f} "
                  f"{_agreement(d_ref, d_new):10.2e} {right:>3d}/{len(ph.centres)}")
    print(f"(x 16-bit: the photo's detect wall time over the 16-bit frames' median, {t16 * 1e3:.1f} ms "
          f"wall, {c16 * 1e3:.1f} ms CPU; target: a 12.8 MP colour JPEG in <= 300 ms)")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
