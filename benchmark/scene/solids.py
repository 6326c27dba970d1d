"""Furniture and people as simple solids: what the renderer draws and what hides an LED.

One list of primitives (oriented boxes, vertical cylinders, spheres) per scene serves both the
Mitsuba scene (:func:`benchmark.render.builder.mitsuba_shapes`) and the ground truth (:func:`occluded`, a numpy ray cast
from the camera centre to the LED's centre and to points on its rim), so that the two cannot
disagree.  An LED counts as hidden when any of those rays is blocked: a half-hidden disk is no
more a usable measurement than one cut by the frame edge."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RIM_RAYS = 8            # rays to points on an LED's rim (plus one to its centre)
EPS = 1e-9


@dataclass(frozen=True)
class Box:
    center: np.ndarray       # (3,)
    half: np.ndarray         # (3,) half extents along the box's own axes
    yaw: float               # rotation about z, radians
    reflectance: float | tuple   # grey, or RGB
    finish: tuple = (None, None)  # (roughness, specular): the item's Gloss (None: matt)


@dataclass(frozen=True)
class Cylinder:              # vertical, closed
    center_xy: np.ndarray    # (2,)
    z0: float
    z1: float
    radius: float
    reflectance: float | tuple
    finish: tuple = (None, None)


@dataclass(frozen=True)
class Sphere:
    center: np.ndarray
    radius: float
    reflectance: float | tuple
    finish: tuple = (None, None)


def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def board_box(f, room_size_m) -> Box:
    """A board's slab: its back on its wall, its face ``thickness_m`` into the room."""
    W, D = room_size_m[0], room_size_m[1]
    (a, z), (w, h), t = f.center_m, f.size_m, f.thickness_m
    x, y, yaw = {"x0": (t / 2, a, math.pi / 2), "x1": (W - t / 2, a, math.pi / 2),
                 "y0": (a, t / 2, 0.0), "y1": (a, D - t / 2, 0.0)}[f.wall]
    return Box(np.array([x, y, z]), np.array([w / 2, t / 2, h / 2]), yaw, f.reflectance,
               (f.roughness, f.specular))


def primitives(furniture, room_size_m=None) -> list:
    """The solids of ``room.furniture`` items (tables: a top on four legs; shelves: a box; a
    person: a cylinder body and a sphere head; a board: a slab on its wall, which needs the
    room's ``room_size_m``)."""
    out: list = []
    for f in furniture:
        if f.type == "board":
            out.append(board_box(f, room_size_m))
            continue
        (x, y), yaw = f.center_m, math.radians(getattr(f, "yaw_deg", 0.0))
        rho = f.reflectance
        fin = (getattr(f, "roughness", None), getattr(f, "specular", None))
        if f.type == "table":
            (w, d), h, t, leg = f.size_m, f.height_m, 0.03, 0.05
            out.append(Box(np.array([x, y, h - t / 2]), np.array([w / 2, d / 2, t / 2]), yaw, rho, fin))
            R = _rot(yaw)
            for sx in (-1, 1):
                for sy in (-1, 1):
                    off = R @ np.array([sx * (w / 2 - leg), sy * (d / 2 - leg), 0.0])
                    out.append(Box(np.array([x + off[0], y + off[1], (h - t) / 2]),
                                   np.array([leg / 2, leg / 2, (h - t) / 2]), yaw, rho, fin))
        elif f.type == "shelf":
            (w, d), h = f.size_m, f.height_m
            out.append(Box(np.array([x, y, h / 2]), np.array([w / 2, d / 2, h / 2]), yaw, rho, fin))
        elif f.type == "person":
            h, r = f.height_m, f.radius_m
            head = 0.065 * h                      # a head about 23 cm tall on a 1.75 m person
            out.append(Cylinder(np.array([x, y]), 0.0, h - 2 * head, r, rho, fin))
            out.append(Sphere(np.array([x, y, h - head]), head, rho, fin))
        else:                                     # pragma: no cover - the schema allows no other
            raise ValueError(f"unknown furniture type {f.type!r}")
    return out


def footprint(f, room_size_m=None) -> np.ndarray:
    """(k, 2) points whose convex hull holds the item's footprint on the floor (a board's needs
    the room's ``room_size_m``)."""
    if f.type == "board":
        b = board_box(f, room_size_m)
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * b.half[:2]
        return corners @ _rot(b.yaw)[:2, :2].T + b.center[:2]
    (x, y) = f.center_m
    if f.type == "person":
        r = f.radius_m
        return np.array([[x - r, y - r], [x + r, y + r]])
    (w, d), R = f.size_m, _rot(math.radians(f.yaw_deg))[:2, :2]
    corners = np.array([[-w, -d], [w, -d], [w, d], [-w, d]]) / 2
    return corners @ R.T + np.array([x, y])


# ---------------------------------------------------------------------------------- ray casting
def _hits_box(o: np.ndarray, d: np.ndarray, b: Box) -> np.ndarray:
    """Whether the segments o + t d, t in (0, 1), cross the box (slab test in the box frame)."""
    R = _rot(b.yaw)
    lo_ = (o - b.center) @ R          # into the box frame (R orthonormal: R^T v = v @ R)
    ld = d @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / ld
        t1 = (-b.half - lo_) * inv
        t2 = (b.half - lo_) * inv
    tmin = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
    tmax = np.where(np.isnan(t2), np.inf, np.maximum(t1, t2))
    # a ray parallel to a slab: inside it for all t, or never
    par = np.abs(ld) < EPS
    inside = np.abs(lo_) <= b.half
    tmin = np.where(par, np.where(inside, -np.inf, np.inf), tmin)
    tmax = np.where(par, np.where(inside, np.inf, -np.inf), tmax)
    enter, leave = tmin.max(axis=1), tmax.min(axis=1)
    return (enter <= leave) & (leave > EPS) & (enter < 1 - EPS)


def _hits_cylinder(o: np.ndarray, d: np.ndarray, c: Cylinder) -> np.ndarray:
    p, q = o[:, :2] - c.center_xy, d[:, :2]
    a = (q * q).sum(1)
    bb = 2 * (p * q).sum(1)
    cc = (p * p).sum(1) - c.radius ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = bb * bb - 4 * a * cc
        s = np.sqrt(np.maximum(disc, 0.0))
        ta, tb = (-bb - s) / (2 * a), (-bb + s) / (2 * a)
        # a vertical ray (a == 0): inside the circle for all t, or never
        vert = a < EPS
        ta = np.where(vert, np.where(cc <= 0, -np.inf, np.inf), np.where(disc < 0, np.inf, ta))
        tb = np.where(vert, np.where(cc <= 0, np.inf, -np.inf), np.where(disc < 0, -np.inf, tb))
        tz0 = (c.z0 - o[:, 2]) / d[:, 2]
        tz1 = (c.z1 - o[:, 2]) / d[:, 2]
    flat = np.abs(d[:, 2]) < EPS
    inz = (o[:, 2] >= c.z0) & (o[:, 2] <= c.z1)
    za = np.where(flat, np.where(inz, -np.inf, np.inf), np.minimum(tz0, tz1))
    zb = np.where(flat, np.where(inz, np.inf, -np.inf), np.maximum(tz0, tz1))
    enter, leave = np.maximum(ta, za), np.minimum(tb, zb)
    return (enter <= leave) & (leave > EPS) & (enter < 1 - EPS)


def _hits_sphere(o: np.ndarray, d: np.ndarray, s: Sphere) -> np.ndarray:
    p = o - s.center
    a = (d * d).sum(1)
    b = 2 * (p * d).sum(1)
    c = (p * p).sum(1) - s.radius ** 2
    disc = b * b - 4 * a * c
    sq = np.sqrt(np.maximum(disc, 0.0))
    t0, t1 = (-b - sq) / (2 * a), (-b + sq) / (2 * a)
    return (disc >= 0) & (t1 > EPS) & (t0 < 1 - EPS)


def blocked(origin: np.ndarray, targets: np.ndarray, prims: list) -> np.ndarray:
    """(n,) whether the segment from ``origin`` (3,), or one origin per target (n, 3), to each
    of ``targets`` (n, 3) crosses a solid."""
    targets = np.asarray(targets, dtype=float).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(origin, dtype=float), targets.shape)
    d = targets - o
    out = np.zeros(len(targets), dtype=bool)
    for p in prims:
        if isinstance(p, Box):
            out |= _hits_box(o, d, p)
        elif isinstance(p, Cylinder):
            out |= _hits_cylinder(o, d, p)
        else:
            out |= _hits_sphere(o, d, p)
    return out


def occluded(scene, pose, leds) -> np.ndarray:
    """(N,) whether furniture hides (even in part) each LED of ``leds`` (a LedMap) from ``pose``."""
    n = len(leds.positions)
    prims = primitives(scene.room.furniture, scene.room.size_m)
    if not prims or n == 0:
        return np.zeros(n, dtype=bool)
    hit = blocked(pose.C, led_points(leds).reshape(-1, 3), prims).reshape(n, RIM_RAYS + 1)
    return hit.any(axis=1)


def led_points(leds) -> np.ndarray:
    """(N, 1 + RIM_RAYS, 3): each LED's centre and points on its rim (the disk that holds the
    fixture, facing down): the points whose rays are cast to it."""
    t = np.linspace(0, 2 * np.pi, RIM_RAYS, endpoint=False)
    ring = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], axis=1)
    return np.concatenate([leds.positions[:, None, :],
                           leds.positions[:, None, :] + leds.radius_m[:, None, None] * ring[None]], axis=1)
