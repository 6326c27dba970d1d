"""Where an emitter's direct image lies on the film, and the sample-count bookkeeping."""
from __future__ import annotations

import math

import numpy as np

from ..camera import world_to_camera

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
