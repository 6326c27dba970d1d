"""Mirror images of the LEDs in the room's glossy planes: where the mirror geometry puts them.

A glossy surface (a ``roughness``: the room's walls, floor or ceiling, or a furniture box's faces,
a wall board's among them) shows each LED in front of it as a mirror image: the LED reflected
across the surface's plane, seen through the surface.  That image is light of the LED's own layer
(docs/design.md, "Rendering"), so it blinks at the LED's frequency and a decoder may give it the
LED's id: a second blob with that id.  The ground truth lists, per frame, the mirror images in
view (``truth/mirror_images.csv``), and the evaluator reports results without the frames that
hold one (:data:`benchmark.score.metrics.MIRROR_COLUMNS`).

An LED's image is *in view* when a ray from the camera through some point of the surface's
rectangle reaches that LED by one reflection, unblocked by furniture, and the image of that
point of the LED lies in the frame.  The points tried are the LED's centre and points on its
rim (the disk that holds the fixture, as :func:`benchmark.scene.solids.occluded` casts), so that an
image cut by the surface's edge or the frame's counts as soon as any of it shows.  However rough
the coat, its image is counted: a rough coat spreads it into a glow, which still blinks with the
LED.  Curved surfaces (a person) are left out: their images are small and not where a plane
would put them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from benchmark.core.camera import Camera, world_to_camera
from benchmark.scene.solids import Box, _rot, blocked, led_points, primitives

EPS_M = 1e-6           # how far short of a surface a ray is stopped, so that it does not hit it


@dataclass(frozen=True)
class Mirror:
    """A glossy rectangle: ``center``, unit ``normal`` (into the room, the side that reflects),
    in-plane unit axes ``u``, ``v`` and half-sizes ``half`` (along u, v); ``name`` as
    ``truth/mirror_images.csv`` gives it (``walls.x0``, ``floor``, ``furniture.2``)."""
    name: str
    center: np.ndarray
    normal: np.ndarray
    u: np.ndarray
    v: np.ndarray
    half: tuple[float, float]


def _room_mirrors(scene) -> list[Mirror]:
    W, D, H = scene.room.size_m
    m = scene.room.materials
    e = np.eye(3)
    out = []
    planes = [("walls.x0", m.walls, (0, D / 2, H / 2), e[0], e[1], e[2], (D / 2, H / 2)),
              ("walls.x1", m.walls, (W, D / 2, H / 2), -e[0], e[1], e[2], (D / 2, H / 2)),
              ("walls.y0", m.walls, (W / 2, 0, H / 2), e[1], e[0], e[2], (W / 2, H / 2)),
              ("walls.y1", m.walls, (W / 2, D, H / 2), -e[1], e[0], e[2], (W / 2, H / 2)),
              ("floor", m.floor, (W / 2, D / 2, 0), e[2], e[0], e[1], (W / 2, D / 2)),
              ("ceiling", m.ceiling, (W / 2, D / 2, H), -e[2], e[0], e[1], (W / 2, D / 2))]
    for name, mat, c, n, u, v, half in planes:
        if mat.glossy:
            out.append(Mirror(name, np.array(c, dtype=float), n, u, v, half))
    return out


def _box_faces(name: str, b: Box) -> list[Mirror]:
    R = _rot(b.yaw)
    out = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        for s in (-1.0, 1.0):
            n = s * R[:, k]
            out.append(Mirror(name, b.center + b.half[k] * n, n, R[:, i], R[:, j],
                              (float(b.half[i]), float(b.half[j]))))
    return out


def mirrors(scene) -> list[Mirror]:
    """The scene's glossy planes: its glossy room surfaces and every face of its glossy boxes."""
    out = _room_mirrors(scene)
    for i, f in enumerate(scene.room.furniture):
        if f.glossy:
            for p in primitives([f], scene.room.size_m):
                if isinstance(p, Box):
                    out += _box_faces(f"furniture.{i}", p)
    return out


def _seen(cam: Camera, pose, mir: Mirror, P: np.ndarray, prims: list, normals) -> np.ndarray:
    """(N, k): whether each point ``P`` (N, k, 3) of each LED is seen in ``mir`` from ``pose``."""
    C = np.asarray(pose.C, dtype=float)
    dC = float((C - mir.center) @ mir.normal)
    dP = (P - mir.center) @ mir.normal
    if dC <= EPS_M:
        return np.zeros(P.shape[:2], dtype=bool)
    Q = P - 2 * dP[..., None] * mir.normal                     # the mirror images
    s = dC / (dC + np.where(dP > 0, dP, 1.0))
    X = C + s[..., None] * (Q - C)                             # where the ray meets the plane
    r = X - mir.center
    ok = (dP > EPS_M) & (np.abs(r @ mir.u) <= mir.half[0]) & (np.abs(r @ mir.v) <= mir.half[1])
    # the LED lights that point (it emits along its normal; straight down where none)
    ok &= ((X[..., 2] < P[..., 2]) if normals is None
           else (((X - P) * normals[:, None, :]).sum(-1) > 0))
    ok &= cam.sees(world_to_camera(Q, pose.R_wc, C))
    if prims and ok.any():
        idx = np.nonzero(ok)
        Xi, Pi = X[idx], P[idx]
        to_x = blocked(C, Xi - EPS_M * (Xi - C) / np.linalg.norm(Xi - C, axis=1)[:, None], prims)
        to_p = blocked(Xi + EPS_M * mir.normal, Pi, prims)
        ok[idx] = ~(to_x | to_p)
    return ok


def images_in_view(scene, cam: Camera, pose, leds, mirrors_: list[Mirror] | None = None) -> list[dict]:
    """The mirror images of ``leds`` (a LedMap) that ``pose`` sees: one dict per (LED row, surface)
    with the image of the LED's centre (``u_px``, ``v_px``: where the mirror geometry puts it;
    outside the surface or the frame where only part of the image shows) and ``whole`` (every
    point of the LED is seen in it).  An item's faces are one surface: the face that shows most
    of the LED gives its row."""
    mirrors_ = mirrors(scene) if mirrors_ is None else mirrors_
    if not mirrors_ or len(leds) == 0:
        return []
    prims = primitives(scene.room.furniture, scene.room.size_m)
    P = led_points(leds)
    best: dict[tuple[int, str], tuple[int, Mirror, np.ndarray]] = {}   # (LED, surface): its best face
    for mir in mirrors_:
        seen = _seen(cam, pose, mir, P, prims, leds.normals)
        for i in np.nonzero(seen.any(axis=1))[0]:
            key, n = (int(i), mir.name), int(seen[i].sum())
            if key not in best or n > best[key][0]:
                best[key] = (n, mir, seen[i])
    out = []
    for (i, name), (_, mir, seen) in best.items():
        # the image of the LED's centre, or (where that is behind the camera) of its first point seen
        q = P[i] - 2 * ((P[i] - mir.center) @ mir.normal)[:, None] * mir.normal
        Xc = world_to_camera(q, pose.R_wc, pose.C)
        uv = cam.project_cam(Xc[0 if Xc[0, 2] > 0 else int(np.argmax(seen))][None])[0]
        out.append({"led": i, "surface": name, "u_px": float(uv[0]), "v_px": float(uv[1]),
                    "whole": int(seen.all())})
    return out
