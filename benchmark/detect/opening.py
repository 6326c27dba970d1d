"""A photo opened by a k × k square (:func:`~benchmark.detect.background.photo_background`'s
floor under its background map), made only where it can rise above the smooth map.

The opening (erosion, then dilation, by a square of half the background span: some 400 px on a
12 MP photo) costs far more than everything else a photo's background needs when made over the
whole frame, and it matters only where it rises above the smooth map: by a window's or a bright
wall's edge.  An upper bound per block (:func:`opening_upper`) says where it cannot;
:func:`opening` makes it exactly on a box (running minima and maxima, van Herk / Gil–Werman, on
the box and the 2 · ⌊k/2⌋ px around it: :func:`benchmark.detect._kernels.running_rows`), and
:func:`raise_to_opening` raises a background map to it on the boxes :func:`opening_boxes` gives.  The numbers are OpenCV's ``erode`` and
``dilate`` on the whole frame (pixels beyond the frame take no part), exactly.
"""
from __future__ import annotations

import cv2
import numpy as np

from benchmark.detect import _kernels as _k

#: OpenCV's erosion costs about k / 60 times the running minima here per pixel (measured: 1/50
#: to 1/76 of k at k = 385, CPU time on a busy machine): boxes whose openings would cost more
#: than the whole frame's are made at once
CV_COST_PER_TAP = 1.0 / 60.0


def opening(sm: np.ndarray, k: int, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    """``sm`` opened by a k × k square on the box (y0:y1, x0:x1), from ``sm`` within
    2 · ⌊k/2⌋ px of it."""
    h = k // 2
    H, W = sm.shape
    Y0, X0 = y0 - 2 * h, x0 - 2 * h
    a = np.full((y1 - y0 + 4 * h, x1 - x0 + 4 * h), np.inf, np.float32)
    a[max(-Y0, 0):H - Y0, max(-X0, 0):W - X0] = sm[max(Y0, 0):y1 + 2 * h, max(X0, 0):x1 + 2 * h]
    # a square's extreme is its columns' extreme of its rows' (in either order: no rounding);
    # each pass runs along the rows of a contiguous array, the second one on the transpose
    eT = _running(cv2.transpose(_running(a, k, True)), k, True)
    # the erosion, transposed, covers columns x0 − h … x1 + h (its rows) and rows y0 − h … y1 + h
    # (its columns); beyond the frame it is no pixel
    ys, xs = np.arange(y0 - h, y1 + h), np.arange(x0 - h, x1 + h)
    eT[(xs < 0) | (xs >= W), :] = -np.inf
    eT[:, (ys < 0) | (ys >= H)] = -np.inf
    return _running(cv2.transpose(_running(eT, k, False)), k, False)


def _running(a: np.ndarray, k: int, take_min: bool) -> np.ndarray:
    """The extreme of each k consecutive rows of ``a`` (:func:`benchmark.detect._kernels.running_rows`),
    into an array that numpy allocates: its big arrays are faulted in by huge pages, numba's
    4 kB at a time (a cost several times the loop's own)."""
    out = np.empty((a.shape[0] - k + 1, a.shape[1]), np.float32)
    _k.running_rows(a, k, take_min, out)
    return out


def opening_upper(sm: np.ndarray, f: int, k: int) -> np.ndarray:
    """(⌈H/f⌉, ⌈W/f⌉): an upper bound of the opening on each f × f block.  The erosion at a pixel
    is at most the smallest of any pixels of its square (here a subsample of the blocks that lie
    inside the square of every pixel of its block), and the dilation at most the largest of
    those bounds over the blocks its square meets."""
    h = k // 2
    s = max(f // 2, 1)
    sub = sm[::s, ::s]
    # (every block holds a sample: its first pixel)
    bmin = block_extreme(np.ascontiguousarray(sub, np.float32), f // s, "min")
    inner, outer = (h - f + 1) // f, (h + f - 1) // f
    if inner < 0:
        return np.full(bmin.shape, np.inf)
    e = cv2.erode(bmin, np.ones((2 * inner + 1, 2 * inner + 1), np.uint8))
    return cv2.dilate(e, np.ones((2 * outer + 1, 2 * outer + 1), np.uint8)).astype(np.float64)


_REDUCE = {"min": (np.minimum, cv2.REDUCE_MIN), "max": (np.maximum, cv2.REDUCE_MAX)}


def block_extreme(a: np.ndarray, f: int, op: str) -> np.ndarray:
    """(⌈H/f⌉, ⌈W/f⌉): each f × f block's smallest (``op`` "min") or largest ("max") value, the
    frame's last blocks partial.  Lines first (a reduction over whole rows), then each row's runs
    of f (OpenCV's, where they tile the row): the same numbers as any order (no rounding), for
    values without NaN."""
    uf, red = _REDUCE[op]
    H, W = a.shape
    full = H // f
    rows = np.empty((-(-H // f), W), a.dtype)
    uf.reduce(a[:full * f].reshape(full, f, W), axis=1, out=rows[:full])
    if full < rows.shape[0]:
        uf.reduce(a[full * f:], axis=0, out=rows[full])
    if W % f == 0 and a.dtype in (np.float32, np.float64):
        return cv2.reduce(rows.reshape(-1, f), 1, red).reshape(rows.shape[0], W // f)
    return uf.reduceat(rows, np.arange(0, W, f), axis=1)


def opening_boxes(need: np.ndarray, f: int, H: int, W: int, k: int) -> list[tuple[int, int, int, int]] | None:
    """Pixel boxes that cover the blocks ``need`` (an f × f block grid), blocks within k px of
    each other in one box (their openings share most of their surroundings); None where making
    them would cost more than OpenCV's on the whole frame (:data:`CV_COST_PER_TAP`)."""
    if not need.any():
        return []
    reach = max(k // f, 1)
    near = cv2.dilate(need.view(np.uint8), np.ones((reach, reach), np.uint8))
    _, lab = cv2.connectedComponents(near, connectivity=8)
    ys, xs = np.nonzero(need)
    ids = lab[ys, xs]
    boxes, cost = [], 0.0
    for i in np.unique(ids):
        sel = ids == i
        y0, y1 = int(ys[sel].min()) * f, min((int(ys[sel].max()) + 1) * f, H)
        x0, x1 = int(xs[sel].min()) * f, min((int(xs[sel].max()) + 1) * f, W)
        boxes.append((y0, y1, x0, x1))
        cost += (y1 - y0 + 2 * k) * (x1 - x0 + 2 * k)
    return None if cost > CV_COST_PER_TAP * k * H * W else boxes


def raise_to_opening(bg: np.ndarray, at: tuple[int, int, int, int], openings) -> np.ndarray:
    """``bg`` (the map on the box ``at``) raised, in place, to each opening (box, values) where
    they meet."""
    y0, y1, x0, x1 = at
    for (oy0, oy1, ox0, ox1), vals in openings:
        a, b, c, d = max(y0, oy0), min(y1, oy1), max(x0, ox0), min(x1, ox1)
        if a < b and c < d:
            sub = bg[a - y0:b - y0, c - x0:d - x0]
            np.maximum(sub, vals[a - oy0:b - oy0, c - ox0:d - ox0], out=sub)
    return bg
