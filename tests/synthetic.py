"""Analytic radiance layers for sensor/detector tests (no renderer needed).

Each LED is a downward-facing disk of uniform radiance; a pixel's value is the radiance times the
fraction of its area (ss × ss supersamples, each traced through the exact inverse lens model to the
LED plane) that sees the disk.  Same layout as the renderer's ``PoseLayers``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from benchmark.core.camera import Camera, world_to_camera
from benchmark.core.photometry import led_radiance


@dataclass
class Layers:
    pose_id: int
    ambient: np.ndarray
    leds: dict = field(default_factory=dict)


def disk_layer(camera: Camera, R_wc, C, center, radius, radiance, ss: int = 8) -> np.ndarray:
    H, W = camera.height, camera.width
    out = np.zeros((H, W), np.float32)
    # bbox: project a ring of boundary points
    th = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    ring = np.stack([center[0] + radius * np.cos(th), center[1] + radius * np.sin(th),
                     np.full_like(th, center[2])], axis=1)
    Xc = world_to_camera(ring, R_wc, C)
    if np.any(Xc[:, 2] <= 0):
        return out
    uv = camera.project_cam(Xc)
    x0 = max(int(np.floor(uv[:, 0].min())) - 2, 0)
    x1 = min(int(np.ceil(uv[:, 0].max())) + 3, W)
    y0 = max(int(np.floor(uv[:, 1].min())) - 2, 0)
    y1 = min(int(np.ceil(uv[:, 1].max())) + 3, H)
    if x1 <= x0 or y1 <= y0:
        return out
    off = (np.arange(ss) + 0.5) / ss - 0.5
    ys, xs = np.mgrid[y0:y1, x0:x1]
    shape = (y1 - y0, x1 - x0, ss, ss)
    su = np.broadcast_to(xs[..., None, None] + off[None, None, None, :], shape).ravel()
    sv = np.broadcast_to(ys[..., None, None] + off[None, None, :, None], shape).ravel()
    xn = camera.undistort_normalized(np.stack([su, sv], axis=-1))
    d = np.concatenate([xn, np.ones((len(xn), 1))], axis=1) @ np.asarray(R_wc).T
    t = (center[2] - C[2]) / d[:, 2]
    p = C[None, :] + t[:, None] * d
    inside = (t > 0) & ((p[:, 0] - center[0]) ** 2 + (p[:, 1] - center[1]) ** 2 <= radius ** 2)
    frac = inside.reshape(y1 - y0, x1 - x0, ss * ss).mean(-1)
    out[y0:y1, x0:x1] = (frac * radiance).astype(np.float32)
    return out


def scene_layers(scene, pose, camera: Camera, ss: int = 8, ambient: float = 0.0) -> Layers:
    L = led_radiance(scene.leds.luminous_flux_lm, scene.leds.shape.radius_m)
    pos = scene.led_positions()
    lay = Layers(pose.pose_id, np.full((camera.height, camera.width), ambient, np.float32))
    for i, c in enumerate(pos):
        lay.leds[i] = disk_layer(camera, pose.R_wc, pose.C, c, scene.leds.shape.radius_m, L, ss)
    return lay


def projected_centres(scene, pose, camera: Camera) -> dict[int, tuple[float, float]]:
    pos = scene.led_positions()
    uv = camera.project(pos, pose.R_wc, pose.C)
    vis = camera.sees(world_to_camera(pos, pose.R_wc, pose.C))
    return {i: (float(uv[i, 0]), float(uv[i, 1])) for i in range(len(pos)) if vis[i]}
