"""Median time per frame of every solver on paper-sim-like frames, beside raw OpenCV SQPnP.

Frames: the geometry of ``scenes/paper-sim.yaml`` (its poses, LED map, LED counts and camera at the
scene's render scale), each LED's centre projected exactly and perturbed by Gaussian centroid noise
(``--noise-px``), blob fluxes from the photometric model of ``solvers.rss`` with the same relative
noise as the centroids' (``--flux-noise``), the IMU simulated as the dataset does.  Frames with
fewer than 3 visible active LEDs are left out (no solver can use them).

For each solver: the median wall time of ``solve`` per frame, its ratio to raw OpenCV SQPnP timed in
the same run (``cv2.solvePnP(..., SOLVEPNP_SQPNP)`` on the distorted pixels with K and the
distortion, no refinement, no checks), the RMSE_3D of its successful frames, the failure count, and
the RMS Cramér–Rao bound on position for the same frames (6-DoF pose, the noise given) as a yardstick.

    .venv/bin/python -m benchmarks.bench_solvers [--scene paper-sim] [--noise-px 0.2] [--repeat 3]
"""
from __future__ import annotations

import argparse
import sys
import time

import cv2
import numpy as np

from benchmark.core.camera import Camera, world_to_camera
from benchmark.world.geometry import led_map, poses, simulate_imu
from benchmark.core.frames import visible
from benchmark.core.records import Detections, Observation
from benchmark.core.photometry import led_radiance
from benchmark.scene import load_scene
from benchmark.core.seeds import rng


def make_frames(scene, scale: float, noise_px: float, flux_noise: float, repeat: int, kappa: float = 1e9):
    cam = Camera.from_spec(scene.camera, scale)
    leds = led_map(scene)
    order = scene.leds.order
    frames, truth = [], []
    skipped = 0
    for rep in range(repeat):
        for p in poses(scene):
            vis = visible(cam, p, leds)
            for k in scene.leds.led_counts:
                ids = np.array([i for i in order[:k] if vis[i]], dtype=int)
                if len(ids) < 3:
                    skipped += 1
                    continue
                fid = f"{rep}-{p.pose_id}-{k}"
                g = rng(scene.seed, "bench", fid)
                X = leds.lookup(ids)
                Xc = world_to_camera(X, p.R_wc, p.C)
                uv = cam.project_cam(Xc) + g.normal(0, noise_px, (len(ids), 2))
                d = np.linalg.norm(Xc, axis=1)
                xn = Xc[:, :2] / Xc[:, 2:]
                jac = np.abs(np.linalg.det(cam._distort_jacobian(xn)))
                I0 = led_radiance(scene.leds.luminous_flux_lm, scene.leds.shape.radius_m) * np.pi * \
                    scene.leds.shape.radius_m ** 2
                cos_phi = (X[:, 2] - p.C[2]) / d
                flux = kappa * I0 * cos_phi * (Xc[:, 2] / d) * jac / d ** 2
                flux *= 1 + flux_noise * g.standard_normal(len(ids))
                det = Detections.from_points(ids, uv, flux)
                frames.append(Observation(fid, det, cam, leds, simulate_imu(scene, p, fid), None,
                                          {"flux_per_intensity": kappa}))
                truth.append((p, X))
    return cam, frames, truth, skipped


def crlb_rmse(cam: Camera, pose, X: np.ndarray, sigma_px: float) -> float:
    J = cam.pose_jacobian(X, pose.R_wc, pose.C).reshape(-1, 6)
    F = J.T @ J / sigma_px ** 2
    try:
        cov = np.linalg.inv(F)
    except np.linalg.LinAlgError:
        return float("nan")
    return float(np.sqrt(np.trace(cov[3:, 3:])))


def raw_sqpnp(cam: Camera, obs: Observation) -> np.ndarray | None:
    X = obs.leds.lookup(obs.detections.led_id)
    ok, r, t = cv2.solvePnP(X, obs.detections.uv, cam.K, cam.dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    R, _ = cv2.Rodrigues(r)
    return -R.T @ t.ravel()


def time_it(fn, frames, min_time_s: float = 0.0):
    times, outs = [], []
    for o in frames:
        t = time.perf_counter()
        out = fn(o)
        times.append(time.perf_counter() - t)
        outs.append(out)
    return np.array(times), outs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="paper-sim")
    ap.add_argument("--scale", type=float, default=None, help="camera scale (default: the scene's render.scale)")
    ap.add_argument("--noise-px", type=float, default=0.2)
    ap.add_argument("--flux-noise", type=float, default=0.01, help="relative flux noise (default 1%%)")
    ap.add_argument("--repeat", type=int, default=2, help="noise draws per frame")
    ap.add_argument("--solver", action="append", help="only these solvers (repeatable)")
    args = ap.parse_args(argv)

    from benchmark.solve.registry import available_solvers, make_solver

    scene = load_scene(args.scene)
    scale = args.scale if args.scale is not None else scene.render.scale
    cam, frames, truth, skipped = make_frames(scene, scale, args.noise_px, args.flux_noise, args.repeat)
    bound = np.array([crlb_rmse(cam, p, X, args.noise_px) for p, X in truth])
    print(f"{scene.name}: {len(frames)} frames ({args.repeat} noise draws; {skipped} with < 3 LEDs left out), "
          f"camera {cam.width}x{cam.height} fx={cam.fx:.1f} fy={cam.fy:.1f}, centroid noise {args.noise_px} px")

    # warm up imports / caches, then time raw SQPnP
    raw_sqpnp(cam, frames[0])
    t_raw, c_raw = time_it(lambda o: raw_sqpnp(cam, o), frames)
    ref = float(np.median(t_raw))
    rows = [("opencv SQPnP (raw)", "bearings", ref, t_raw, c_raw)]
    names = args.solver or list(available_solvers())
    for n in names:
        s = make_solver(n)
        s.solve(frames[0])
        t, est = time_it(s.solve, frames)
        rows.append((n, getattr(s, "inputs", "?"), float(np.median(t)), t,
                     [e.position_m if e.ok else None for e in est]))

    def err_stats(cs):
        errs = [np.linalg.norm(c - p.C) for c, (p, _) in zip(cs, truth) if c is not None]
        ok = np.array([c is not None for c in cs])
        rm = float(np.sqrt(np.mean(np.square(errs)))) if errs else float("nan")
        med = float(np.median(errs)) if errs else float("nan")
        crlb = float(np.sqrt(np.nanmean(bound[ok] ** 2))) if ok.any() else float("nan")
        return rm, med, int((~ok).sum()), crlb

    print(f"\n{'solver':20s} {'inputs':13s} {'median ms':>10s} {'p90 ms':>8s} {'x raw SQPnP':>12s} "
          f"{'RMSE_3D mm':>11s} {'median mm':>10s} {'fails':>6s} {'CRLB mm':>8s}")
    for name, inp, med_t, t, cs in rows:
        rm, med, fails, crlb = err_stats(cs)
        print(f"{name:20s} {inp:13s} {med_t * 1e3:10.3f} {np.percentile(t, 90) * 1e3:8.3f} "
              f"{med_t / ref:12.1f} {rm * 1e3:11.2f} {med * 1e3:10.2f} {fails:6d} {crlb * 1e3:8.2f}")
    counts = np.array([int(o.frame_id.rsplit("-", 1)[1]) for o in frames])
    ks = sorted(set(counts.tolist()))
    print(f"\nRMSE_3D / CRLB by LED count (failures in brackets)\n{'solver':20s} "
          + " ".join(f"{f'k={k}':>10s}" for k in ks))
    for name, _, _, _, cs in rows:
        cells = []
        for k in ks:
            sel = np.nonzero(counts == k)[0]
            e = [np.linalg.norm(cs[i] - truth[i][0].C) for i in sel if cs[i] is not None]
            okk = [i for i in sel if cs[i] is not None]
            b = np.sqrt(np.mean(bound[okk] ** 2)) if okk else np.nan
            r = np.sqrt(np.mean(np.square(e))) / b if e else np.nan
            nf = len(sel) - len(okk)
            cells.append(f"{r:6.2f}" + (f"[{nf}]" if nf else "   "))
        print(f"{name:20s} " + " ".join(f"{c:>10s}" for c in cells))
    # what the harness adds per frame: in-process (built-ins) vs a worker process (plug-ins)
    from benchmark.solve.harness import run_solver

    probe = "pnp_sqpnp" if "pnp_sqpnp" in names else names[0]
    line = []
    for iso in ("inline", "process"):
        t0 = time.perf_counter()
        run_solver(make_solver(probe), frames, timeout_s=10, isolation=iso)
        line.append((time.perf_counter() - t0) / len(frames))
    solo = float(np.mean(next(r[3] for r in rows if r[0] == probe)))
    print(f"\nharness, {probe}, mean per frame: solve alone {solo * 1e3:.3f} ms, inline {line[0] * 1e3:.3f} ms, "
          f"worker process {line[1] * 1e3:.3f} ms (including the worker's start)")
    print("\nRMSE/CRLB over each solver's successful frames; the CRLB column is the bound for those frames. "
          "Fails include wrong-root refusals only where a solver refuses; a wrong root it returns counts in "
          "its RMSE.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
