"""The solvers' per-frame inner loops, compiled (numba).

Why: a frame is a handful of LEDs, and a numpy call on a (6, 3) array costs about a microsecond
whatever it computes, so gathering a frame's points and scoring a pose was two dozen such calls,
most of a fast solver's time.  These loops do the same arithmetic in one call each.  They are
compiled when this module is first imported (to numba's cache beside it, so later imports load
them), never in the middle of a timed frame.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import types

# inputs are read-only views (frames' columns often are): a writable array converts to these
_I1 = types.Array(types.int64, 1, "A", readonly=True)
_F1 = types.Array(types.float64, 1, "A", readonly=True)
_F2 = types.Array(types.float64, 2, "A", readonly=True)


@nb.njit(types.Tuple((types.float64[:, :], types.float64[:, :], types.boolean))(_I1, _F1, _F1, _I1, _F2),
         cache=True)
def gather(ids, u, v, row_of_id, positions):
    """(X, uv, all_good): each detection's LED position (NaN where its id is not on the map, see
    :attr:`benchmark.core.frames.LedMap.row_of_id`) and pixel; ``all_good`` when every id is on the
    map and every pixel and position is finite."""
    n = ids.shape[0]
    X = np.empty((n, 3))
    uv = np.empty((n, 2))
    good = True
    for i in range(n):
        k = ids[i]
        r = row_of_id[k] if 0 <= k < row_of_id.shape[0] else -1
        if r < 0:
            X[i, 0] = X[i, 1] = X[i, 2] = np.nan
            good = False
        else:
            for j in range(3):
                X[i, j] = positions[r, j]
                good = good and math.isfinite(X[i, j])
        uv[i, 0] = u[i]
        uv[i, 1] = v[i]
        good = good and math.isfinite(u[i]) and math.isfinite(v[i])
    return X, uv, good


@nb.njit(types.float64[:](_F2, _F2, _F2, _F1, _F2, _F1), cache=True)
def reprojection_errors(X, uv, R_wc, C, K, dist):
    """Each point's distance (px) from its projection at the pose (R_wc, C) through the pinhole +
    Brown–Conrady model of :class:`benchmark.core.camera.Camera` (K, dist = k1 k2 p1 p2 k3); infinite
    for a point not in front of the camera (z ≤ 1e-9)."""
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    n = X.shape[0]
    err = np.empty(n)
    for i in range(n):
        d0, d1, d2 = X[i, 0] - C[0], X[i, 1] - C[1], X[i, 2] - C[2]
        z = R_wc[0, 2] * d0 + R_wc[1, 2] * d1 + R_wc[2, 2] * d2
        if not z > 1e-9:
            err[i] = np.inf
            continue
        x = (R_wc[0, 0] * d0 + R_wc[1, 0] * d1 + R_wc[2, 0] * d2) / z
        y = (R_wc[0, 1] * d0 + R_wc[1, 1] * d1 + R_wc[2, 1] * d2) / z
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        du = K[0, 0] * xd + K[0, 1] * yd + K[0, 2] - uv[i, 0]
        dv = K[1, 1] * yd + K[1, 2] - uv[i, 1]
        err[i] = math.sqrt(du * du + dv * dv)
    return err
