"""Render throughput and quality, as ratios against a naive frame measured in the same run.

    .venv/bin/python benchmarks/render_speed.py [SCENE] [--scale S] [--poses N] [--quality]

Rows (issue 7):
- naive: ONE full-frame path-traced render of the same room, all LEDs on, ``--naive-spp``
  (16) samples per pixel: what a frame costs rendered the obvious way;
- before: every layer of a pose as full frames at ``spp`` (``method='full'``, three LEDs per RGB
  render), timed on ``--before-poses`` poses and extrapolated to all of them;
- after: the split render (``method='full'`` → ``'split'``) of every pose and layer, split into
  time inside Mitsuba and outside it.
- occbench render: the whole ``occbench render`` path (:func:`benchmark.run.rendering.render_dataset`
  into a temporary folder, in this process, from a cold renderer: scene build, kernel compiles,
  rendering, composition, sensor noise, PNG encoding, writes) of every frame of the poses, split
  into time inside Mitsuba and outside, and the stages outside (thread-seconds: the frames of a
  pose run in threads, so the stages can sum to more than their wall time; the writes run in a
  writer thread while the next pose renders); ``--no-pipeline`` skips it.
``--quality`` adds, for the first pose: LED centroids of the split layers against a
``--ref-spp`` (4096) plain path-traced crop around each LED, and the split frame's background
radiance against the naive frame (global mean, and per 16 x 16 block outside the LEDs).
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmark.core.camera import Camera  # noqa: E402
from benchmark.world.geometry import led_map, poses  # noqa: E402
from benchmark.core.frames import visible
from benchmark.core.photometry import led_radiance  # noqa: E402
from benchmark.scene import load_scene


def centroid(win: np.ndarray, thresh: float) -> np.ndarray:
    import scipy.ndimage as ndi
    m = ndi.binary_dilation(win > thresh)
    w = np.where(m, win.astype(float), 0.0)
    yy, xx = np.mgrid[: win.shape[0], : win.shape[1]]
    return np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", nargs="?", default="paper-sim")
    ap.add_argument("--scale", type=float, default=1.0, help="resolution scale (1 = the study's)")
    ap.add_argument("--poses", type=int, default=0, help="poses to render (0 = all)")
    ap.add_argument("--spp", type=int, default=None, help="bounce / full-frame spp (scene's)")
    ap.add_argument("--led-spp", type=int, default=None, help="direct-image spp (scene's)")
    ap.add_argument("--naive-spp", type=int, default=16)
    ap.add_argument("--before-poses", type=int, default=1, help="0 skips the 'before' row")
    ap.add_argument("--no-pipeline", action="store_true", help="skip the occbench render row")
    ap.add_argument("--quality", action="store_true")
    ap.add_argument("--ref-spp", type=int, default=4096)
    a = ap.parse_args(argv)

    import benchmark.render as R
    scene = load_scene(a.scene)
    cam = Camera.from_spec(scene.camera, a.scale)
    P = poses(scene)
    P = P[: a.poses] if a.poses else P
    spp = a.spp or scene.render.spp
    led_spp = R.led_spp_of(scene, spp) if a.led_spp is None else a.led_spp
    print(f"# {scene.name}: {cam.width} x {cam.height} px, {len(P)} poses, {scene.leds.n} LEDs"
          f"{' + ambient' if scene.room.ambient.type != 'none' else ''}; spp {spp}, led_spp "
          f"{led_spp}, naive {a.naive_spp} spp; variant {R.setup_variant(scene.render.variant)}, "
          f"{os.cpu_count()} CPUs", flush=True)

    pipe = None
    if not a.no_pipeline:       # first, from a cold renderer, as `occbench render` runs
        import tempfile
        from benchmark.run import rendering as PL
        psc = scene.model_copy(update={"render": scene.render.model_copy(
            update={"scale": a.scale, "spp": spp, "led_spp": led_spp})})
        R.reset_stats()
        PL.render_times.read(reset=True)
        with tempfile.TemporaryDirectory(prefix="occbench-render-speed-") as tmp:
            t = time.perf_counter()
            PL.render_dataset(psc, tmp, progress=False, max_poses=len(P))
            t_pipe = time.perf_counter() - t
            n_frames = len(list((__import__("pathlib").Path(tmp) / "images").iterdir()))
        pipe = (t_pipe, R.stats()["mitsuba_s"], PL.render_times.read(reset=True), n_frames)
        rss_p = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
        print(f"occbench render, {len(P)} poses, {n_frames} frames: {t_pipe:.1f} s; peak RSS "
              f"{rss_p:.2f} GiB", flush=True)
        R.clear_cache()

    t = time.perf_counter()
    R.render_pose(scene, cam, P[0], spp=1, led_spp=1)        # scene build + kernel compiles
    t_setup = time.perf_counter() - t

    t = time.perf_counter()
    naive = R.render_naive(scene, cam, P[0], spp=a.naive_spp)
    t_naive = time.perf_counter() - t
    print(f"naive frame: {t_naive:.2f} s", flush=True)

    t_before = None
    if a.before_poses:
        nb = min(a.before_poses, len(P))
        t = time.perf_counter()
        for p in P[:nb]:
            R.render_pose(scene, cam, p, spp=spp, method="full")
        t_before = (time.perf_counter() - t) / nb * len(P)
        print(f"before (full frames), {nb} pose(s) extrapolated to {len(P)}: {t_before:.1f} s",
              flush=True)

    R.reset_stats()
    t = time.perf_counter()
    first = None
    for p in P:
        layers = R.render_pose(scene, cam, p, spp=spp, led_spp=led_spp)
        if first is None:
            first = layers
        del layers
    t_after = time.perf_counter() - t
    st = R.stats()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20

    rows = [("naive frame, 1 frame", t_naive),
            *([(f"before: full frames, {len(P)} poses (extrapolated)", t_before)] if t_before else []),
            (f"after: split, {len(P)} poses x {scene.leds.n + (scene.room.ambient.type != 'none')}"
             " layers", t_after),
            ("  inside Mitsuba", st["mitsuba_s"]),
            ("  outside Mitsuba", t_after - st["mitsuba_s"])]
    share = {}
    if pipe:
        t_pipe, mits, st_p, n_frames = pipe
        rows += [(f"occbench render: {len(P)} poses, {n_frames} frames, all stages", t_pipe),
                 ("  inside Mitsuba", mits),
                 ("  outside Mitsuba (build, compose, noise, encode, write)", t_pipe - mits),
                 ("    compose (thread-s)", st_p["compose_s"]),
                 ("    noise (thread-s)", st_p["noise_s"]),
                 ("    encode png (thread-s)", st_p["encode_s"]),
                 ("    write (writer thread)", st_p["write_s"])]
        share = {len(rows) - 5: (t_pipe - mits) / t_pipe, len(rows) - 6: mits / t_pipe}
    print(f"\n{'what':<60} {'wall s':>9} {'x naive':>8} {'share':>7}")
    for k, (name, v) in enumerate(rows):
        sh = f"{share[k]:7.1%}" if k in share else ""
        print(f"{name:<60} {v:9.2f} {v / t_naive:8.2f} {sh:>7}")
    print(f"{'  outside Mitsuba, share of after':<60} {'':>9} "
          f"{(t_after - st['mitsuba_s']) / t_after:8.1%}")
    if t_before:
        print(f"{'speed-up after vs before':<60} {'':>9} {t_before / t_after:8.1f}")
    print(f"setup (scene build, kernel compiles): {t_setup:.2f} s; samples traced (after): "
          f"{st['samples'] / 1e6:.1f} M in {st['renders']} renders; peak RSS {rss:.2f} GiB")

    if a.quality:
        p = P[0]
        lm = led_map(scene)
        L = led_radiance(scene.leds.luminous_flux_lm, scene.leds.shape.radius_m)
        from benchmark.render.windows import disk_window
        errs = []
        ids = np.nonzero(visible(cam, p, lm))[0]
        mask = np.ones((cam.height, cam.width), bool)
        t = time.perf_counter()
        for i in ids:
            x0, y0, x1, y1 = disk_window(cam, p, lm.positions[i], lm.radius_m[i])
            x0, y0 = max(x0 - 3, 0), max(y0 - 3, 0)
            x1, y1 = min(x1 + 3, cam.width - 1), min(y1 + 3, cam.height - 1)
            crop = (x0, y0, x1 - x0 + 1, y1 - y0 + 1)
            ref = R.render_naive(scene, cam, p, leds=[i], ambient=False, spp=a.ref_spp, crop=crop,
                                 seed_key=("ref", int(i)))
            fast = first.leds[i][y0:y1 + 1, x0:x1 + 1]
            errs.append(np.linalg.norm(centroid(fast, 0.02 * L) - centroid(ref, 0.02 * L)))
            mask[y0:y1 + 1, x0:x1 + 1] = False
        t_ref = time.perf_counter() - t
        total = first.compose()
        b = max(16, cam.width // 48)
        H, W = (cam.height // b) * b, (cam.width // b) * b

        def blocks(img):
            x = np.where(mask, img, 0.0)[:H, :W].reshape(H // b, b, W // b, b).sum((1, 3))
            n = mask[:H, :W].reshape(H // b, b, W // b, b).sum((1, 3))
            return x, n
        fs, n = blocks(total)
        ns, _ = blocks(naive)
        ok = n > b * b // 2
        ratio = fs[ok] / ns[ok]
        print(f"\nquality, pose {p.pose_id} ({len(ids)} LEDs, references at {a.ref_spp} spp in "
              f"{t_ref:.1f} s):")
        print(f"  LED centroid |split - reference|: median {np.median(errs):.4f} px, "
              f"max {np.max(errs):.4f} px")
        print(f"  background mean radiance split / naive: {total[mask].mean() / naive[mask].mean():.4f}"
              f" (global); per {b}x{b} block |ratio - 1| median {np.median(np.abs(ratio - 1)):.4f},"
              f" p99 {np.quantile(np.abs(ratio - 1), 0.99):.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
