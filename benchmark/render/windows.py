"""Where an emitter's direct image lies on the film, and the sample-count bookkeeping."""
from __future__ import annotations

import math

import numpy as np

from benchmark.core.camera import world_to_camera

RIM_POINTS = 256
WINDOW_SIZES = (8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024, 1536, 2048,
                3072, 4096, 6144, 8192)


def disk_window(camera, pose, center, radius, normal=(0.0, 0.0, -1.0)):
    """Pixel box ``(x0, y0, x1, y1)`` (inclusive OpenCV pixel indices, clipped to the frame) that
    holds the whole direct image of a disk, ``None`` if none of it is in the frame, or ``'frame'``
    where the disk leaves the lens model's valid zone (or goes behind the camera) while part of
    it is imaged, so that its image cannot be bounded from its rim.

    The image of the disk is bounded by the image of its rim (the projection is a diffeomorphism
    on the valid zone); the box grows by one pixel each side for the pixels the rim cuts.
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    t = np.linspace(0.0, 2 * np.pi, RIM_POINTS, endpoint=False)
    rim = np.asarray(center, dtype=float) + radius * (np.cos(t)[:, None] * a + np.sin(t)[:, None] * b)
    pts = np.vstack([rim, np.asarray(center, dtype=float)[None]])
    Xc = world_to_camera(pts, pose.R_wc, pose.C)
    z = Xc[:, 2]
    front = z > 1e-9
    zs = np.where(front, z, 1.0)
    r2 = (Xc[:, 0] ** 2 + Xc[:, 1] ** 2) / zs ** 2
    ok = front & (r2 < camera._valid_radius2)
    if not ok.any():
        return None
    # (the rim polygon's sagitta, r (1 - cos(pi / N)), is far inside the one-pixel pad)
    uv = camera.project_cam(np.where(ok[:, None], Xc, [0.0, 0.0, 1.0]))[ok]
    if not ok.all():
        inside = camera.in_image(uv, -1.0)
        return "frame" if inside.any() else None
    x0 = math.floor(uv[:, 0].min() + 0.5) - 1
    x1 = math.floor(uv[:, 0].max() + 0.5) + 1
    y0 = math.floor(uv[:, 1].min() + 0.5) - 1
    y1 = math.floor(uv[:, 1].max() + 0.5) + 1
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, camera.width - 1), min(y1, camera.height - 1)
    if x1 < x0 or y1 < y0:
        return None
    return (x0, y0, x1, y1)


MOTION_STEP_PX = 0.5      # the moving disk's image moves at most this far between the boxes


def moving_disk_window(camera, pose, center, radius, readout, normal=(0.0, 0.0, -1.0)):
    """:func:`disk_window` for a moving pose (:mod:`benchmark.world.motion`): a box that holds every
    pixel the disk's image covers on a line while that line is exposed.

    The disk's boxes at times ``t_k`` spaced ``dt`` (its image moving at most
    :data:`MOTION_STEP_PX` in between) grown by how far the rim can move in ``dt / 2``, each
    cut to the lines whose exposure windows meet ``[t_k - dt/2, t_k + dt/2]`` (and one more
    each side), and united.  Tight under rolling shutter: the disk's image over the whole
    frame is a long smear, but only the lines exposed while it is there see it.
    """
    if not pose.moving:
        return disk_window(camera, pose, center, radius, normal)
    from benchmark.world.motion import pose_at
    t_lo, t_hi = readout.span
    rate = _image_rate(camera, pose, center, radius, normal, t_lo, t_hi)
    k = int(min(max(math.ceil(rate * (t_hi - t_lo) / MOTION_STEP_PX) + 1, 2), 4096))
    ts = np.linspace(t_lo, t_hi, k)
    dt = ts[1] - ts[0]
    pad = math.ceil(1.5 * rate * dt / 2)       # (x 1.5: the rate is sampled, not bounded)
    lt, ex, mid = readout.line_time_s, readout.exposure_s, readout.mid_line
    size = (camera.height, camera.width)[readout.axis]      # lines: rows or columns
    out = None
    for t in ts:
        b = disk_window(camera, pose_at(pose, t), center, radius, normal)
        if b is None or b == "frame":
            if b == "frame":
                return b
            continue
        lo = max(math.ceil(mid + (t - dt / 2 - ex / 2) / lt) - 1, 0)
        hi = min(math.floor(mid + (t + dt / 2 + ex / 2) / lt) + 1, size - 1)
        x0, y0, x1, y1 = b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad
        if readout.axis == 0:
            y0, y1 = max(y0, lo), min(y1, hi)
        else:
            x0, x1 = max(x0, lo), min(x1, hi)
        if x1 < x0 or y1 < y0:
            continue
        out = (x0, y0, x1, y1) if out is None else (min(out[0], x0), min(out[1], y0),
                                                    max(out[2], x1), max(out[3], y1))
    if out is None:
        return None
    x0, y0, x1, y1 = out
    return (max(x0, 0), max(y0, 0), min(x1, camera.width - 1), min(y1, camera.height - 1))


def _image_rate(camera, pose, center, radius, normal, t_lo, t_hi, n=17) -> float:
    """The fastest a point of the disk's rim (or its centre) moves on the image, px/s, sampled at
    ``n`` times over [t_lo, t_hi] (points behind the camera or outside the lens model skipped)."""
    from benchmark.world.motion import pose_at
    nrm = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    a = np.cross(nrm, [1.0, 0.0, 0.0] if abs(nrm[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(nrm, a)
    th = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
    pts = np.vstack([np.asarray(center, dtype=float) + radius * (np.cos(th)[:, None] * a
                                                                + np.sin(th)[:, None] * b),
                     np.asarray(center, dtype=float)[None]])
    ts = np.linspace(t_lo, t_hi, n)
    uv, ok = [], []
    for t in ts:
        p = pose_at(pose, t)
        Xc = world_to_camera(pts, p.R_wc, p.C)
        z = Xc[:, 2]
        good = z > 1e-9
        r2 = (Xc[:, 0] ** 2 + Xc[:, 1] ** 2) / np.where(good, z, 1.0) ** 2
        good &= r2 < camera._valid_radius2
        uv.append(camera.project_cam(np.where(good[:, None], Xc, [0.0, 0.0, 1.0])))
        ok.append(good)
    uv, ok = np.array(uv), np.array(ok)
    both = ok[1:] & ok[:-1]
    step = np.where(both, np.linalg.norm(uv[1:] - uv[:-1], axis=-1), 0.0)
    return float(step.max() / (ts[1] - ts[0])) if t_hi > t_lo else 0.0


def bucket(n: int) -> int:
    """The smallest of :data:`WINDOW_SIZES` >= n (few sizes, so few compiled kernels)."""
    for s in WINDOW_SIZES:
        if s >= n:
            return s
    return int(n)


def sampler_exact(s: int) -> bool:
    """Whether Mitsuba's ``stratified`` sampler takes ``s`` samples without rounding up (it
    stratifies a square grid)."""
    return s >= 1 and math.isqrt(s) ** 2 == s


def spp_passes(spp: int, max_per_pass: int) -> list[int]:
    """Split ``spp`` into passes of at most ``max_per_pass`` that the sampler takes exactly.

    Equal passes where possible (fewer distinct kernels); they sum to ``spp`` exactly."""
    spp, cap = int(spp), max(1, int(max_per_pass))
    n0 = math.ceil(spp / cap)
    for n in range(n0, 4 * n0 + 1):
        if spp % n == 0 and sampler_exact(spp // n):
            return [spp // n] * n
    out, left = [], spp
    while left:
        s = math.isqrt(min(left, cap)) ** 2
        out.append(s)
        left -= s
    return out


def bounce_factor(width: int, height: int, min_pixels: int, max_factor: int = 16) -> int:
    """Largest power of two f <= ``max_factor`` whose f x f-binned frame keeps >= ``min_pixels``."""
    f = 1
    while f * 2 <= max_factor and math.ceil(width / (2 * f)) * math.ceil(height / (2 * f)) >= min_pixels:
        f *= 2
    return f


def upsample(img: np.ndarray, f: int, width: int, height: int) -> np.ndarray:
    """Bilinear from an f x f-binned (h, w) float32 frame to a new contiguous (height, width)
    one: low-res pixel j's centre is the full-res position (j + 0.5) f - 0.5, as ``cv2.resize``
    assumes; the frame edges replicate."""
    if f == 1:
        return np.array(img[:height, :width], dtype=np.float32)
    import cv2
    h, w = img.shape[:2]
    # Fault the new pages in from one thread first: cv2's threads faulting them in parallel
    # was measured 5-10x slower here than the resize itself.
    up = np.empty((h * f, w * f), dtype=np.float32)
    up.fill(0.0)
    cv2.resize(np.ascontiguousarray(img, dtype=np.float32), (w * f, h * f), dst=up,
               interpolation=cv2.INTER_LINEAR)
    return up if up.shape == (height, width) else np.ascontiguousarray(up[:height, :width])
