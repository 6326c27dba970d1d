"""LED layouts: where a grid, hexagonal, random or listed layout puts its LEDs on the ceiling.

The functions take a validated layout model (``benchmark.scene.schema``) and tell its kind by its
``type``; the random layout is a seeded dart throw, so the same seed gives the same layout.
"""
from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from benchmark.core.seeds import rng
from benchmark.scene.limits import MAX_LEDS

DART_TRIES = 200          # random layout: candidates per LED before giving up


@functools.lru_cache(maxsize=64)
def _dart_throw(count: int, spacing: float, x0: float, y0: float, x1: float, y1: float,
                seed: int) -> tuple[tuple[float, float], ...]:
    """``count`` points uniform in the box, pairwise >= ``spacing`` apart (or fewer, if the box
    cannot hold them within DART_TRIES * count candidates), by a grid-accelerated dart throw."""
    g = rng(seed, "led-layout")
    cell = spacing / math.sqrt(2)            # at most one point per cell
    grid: dict[tuple[int, int], tuple[float, float]] = {}
    pts: list[tuple[float, float]] = []
    tries = 0
    while len(pts) < count and tries < DART_TRIES * count:
        tries += 1
        x, y = float(g.uniform(x0, x1)), float(g.uniform(y0, y1))
        i, j = int((x - x0) // cell), int((y - y0) // cell)
        ok = True
        for di in (-2, -1, 0, 1, 2):
            for dj in (-2, -1, 0, 1, 2):
                q = grid.get((i + di, j + dj))
                if q is not None and (q[0] - x) ** 2 + (q[1] - y) ** 2 < spacing ** 2:
                    ok = False
                    break
            if not ok:
                break
        if ok:
            grid[(i, j)] = (x, y)
            pts.append((x, y))
    return tuple(pts)


def min_distance(xy: np.ndarray) -> tuple[float, int, int]:
    """Smallest distance between two of the points, and which two (KD tree: 4096 LEDs are cheap)."""
    from scipy.spatial import cKDTree

    d, k = cKDTree(xy).query(xy, k=2)
    i = int(np.argmin(d[:, 1]))
    return float(d[i, 1]), i, int(k[i, 1])


def raw_count(lay: Any) -> int | None:
    """The LED count of a raw (unvalidated) layout mapping, or None if it is malformed."""
    if not isinstance(lay, dict):
        return None
    t = lay.get("type")
    try:
        if t in ("grid", "hex"):
            n = int(lay["rows"]) * int(lay["cols"])
        elif t == "random":
            n = int(lay["count"])
        elif t == "list":
            n = len(lay["positions_m"])
        else:
            return None
    except (KeyError, TypeError, ValueError):
        return None
    return n if 0 < n <= MAX_LEDS else None


def positions_xy(lay: Any, room_xy: tuple[float, float] | None, seed: int) -> np.ndarray:
    """(n, 2) LED centres of the layout ``lay``.  ``room_xy`` (width, depth) places the layouts
    that default to the room (a missing ``center_m``, a random layout's area); ``seed`` draws a
    random layout."""
    if lay.type == "list":
        return np.asarray(lay.positions_m, dtype=float)
    if lay.type == "random":
        if lay.area_m is not None:
            (x0, y0), (x1, y1) = lay.area_m
        elif room_xy is not None:
            x0, y0, x1, y1 = lay.margin_m, lay.margin_m, room_xy[0] - lay.margin_m, room_xy[1] - lay.margin_m
        else:
            raise ValueError("layout: a random layout without area_m is placed by the room")
        pts = _dart_throw(lay.count, lay.min_spacing_m, x0, y0, x1, y1, int(seed))
        return np.asarray(pts, dtype=float).reshape(-1, 2)
    if lay.center_m is not None:
        cx, cy = lay.center_m
    elif room_xy is not None:
        cx, cy = room_xy[0] / 2, room_xy[1] / 2
    else:
        raise ValueError("layout: center_m is needed without the room")
    r, c = np.meshgrid(np.arange(lay.rows), np.arange(lay.cols), indexing="ij")
    r, c = r.ravel().astype(float), c.ravel().astype(float)
    if lay.type == "hex":
        x = (c + 0.5 * (r % 2)) * lay.pitch_m
        y = r * lay.pitch_m * math.sqrt(3) / 2
        x0, x1 = x.min(), x.max()
        return np.stack([cx + x - (x0 + x1) / 2, cy + y - y.max() / 2], axis=1)
    x = cx + (c - (lay.cols - 1) / 2) * lay.pitch_m[0]
    y = cy + (r - (lay.rows - 1) / 2) * lay.pitch_m[1]
    return np.stack([x, y], axis=1)
