"""Step 1 on a big photo (``roi_min_pixels`` or more): the maps of
:func:`~benchmark.detect.background.photo_background` made only where a blob can be, with the
same numbers there.

The whole-frame path makes, for every pixel, the background map ``max(smooth map, the photo
opened by a k × k square)``, the threshold map and the image that is segmented; the later steps
read them only in and around the blobs.  Here:

1. **Bounds per block** (``roi_factor`` px square): the brightest smoothed pixel (exact); the
   background from below (the smooth map's smallest value on the block: a bilinear map takes its
   extremes at its nodes; the opening only raises it); the threshold from below (``k_sigma`` σ
   without the term relative to the peak).  A block where even these make no pixel lit holds
   none; lit and bright blocks are grouped as on the raw path
   (:func:`~benchmark.detect.segment.group_rois`).
2. **Exact maps in each region**, padded by a crop's margin: the smooth maps by enlarging only
   their part of the quarter-size map (the same resize, a factor of exactly 4); the opening by
   running minima and maxima (van Herk / Gil–Werman) over the region and the 2 × k/2 px around
   it, and only where its upper bound (block minima of a subsample, eroded and dilated on the
   block grid) reaches the smooth map: elsewhere the maximum is the smooth map itself.
3. **The peak** (the largest smoothed-minus-background value of the frame, which sets the
   relative threshold) is the regions' largest, once every block outside them is bounded below it.

Where the bounds cannot settle it (a frame busier than ``max_roi_components`` block components,
a peak that may lie outside the regions), :func:`photo_levels` returns False and the whole-frame
path runs.  ``tests/test_detect_fast.py`` holds the two paths to the same detections.
"""
from __future__ import annotations

import math

import numpy as np

from benchmark.detect.background import (Frame, PhotoBlocks, diff_sigma, enlarge, map_lower_bounds,
                                         opening_matters, photo_blocks, photo_openings)
from benchmark.detect.opening import block_extreme, raise_to_opening
from benchmark.detect.params import DetectParams
from benchmark.detect.segment import group_rois

PAD = 4            # px of exact maps around a region: a crop's margin (measure.PAD) and one more
TOP = 4            # blocks whose exact values start the peak
MAX_AREA = 0.25    # regions covering more of the frame than this: the whole-frame path
_REL = 1e-4        # bounds loosened by this much (relative) against float32 rounding


def photo_levels(fr: Frame, aspect: float, params: DetectParams) -> bool:
    """A big photo's maps (``fr.region_maps``: each region's box, padded, with the image to
    segment, the background and the threshold maps there, as the whole-frame path makes them),
    its peak and noise; False (``fr`` untouched) where the whole frame must be made instead."""
    pb = photo_blocks(fr.img, params, fr.smooth)
    f, H, W = params.roi_factor, fr.H, fr.W
    lower = map_lower_bounds(pb.small, H, W, f)
    excess = _block_max(pb.sm, f) - lower[..., 0]      # ≥ smoothed minus background, per block
    maps = _RegionMaps(pb, H, W, f, opening_matters(pb, f, lower[..., 0]))
    # the peak is at least the exact value of the brightest blocks: the relative threshold's
    # share of it bounds the threshold from below too
    top = np.argpartition(excess.ravel(), -min(TOP, excess.size))[-TOP:]
    parts = maps.exact([maps.box(*_block_box(i, excess.shape, f, H, W)) for i in top])
    peak = max(float(p[0].max()) for p in parts)
    t_low = np.maximum(params.k_sigma * np.maximum(np.maximum(lower[..., 1], 0.0), 1.0 / math.sqrt(12.0)),
                       params.rel_threshold * peak)
    lit = excess > t_low * (1 - _REL)
    bright = excess > params.peak_factor * t_low * (1 - _REL)
    rois = group_rois(lit, bright, H, W, aspect, params)
    if rois is None or sum((r[1] - r[0]) * (r[3] - r[2]) for r in rois) > MAX_AREA * H * W:
        return False                     # busy: the whole frame costs less
    boxes = [maps.box(y0, y1, x0, x1) for y0, y1, x0, x1, _ in rois]
    parts = maps.exact(boxes)
    peak = max([peak] + [float(p[0].max()) for p in parts])
    outside = excess[~maps.covered].max(initial=-np.inf)
    if outside * (1 + _REL) + _REL > peak:
        if rois:
            return False                 # the peak may lie outside the regions
        peak = float(outside)            # no region: nothing is segmented, whatever the peak
    fr.bg, fr.peak, fr.thr, fr.rois = 0.0, peak, 1.0, rois
    fr.sigma_px = diff_sigma(fr.img, params.noise_lag, params.bg_samples)
    # kept box by box, not written into frame-sized arrays: three fresh 50 MB arrays cost more
    # to fault in, page by page, than the regions' maps cost to make
    fr.region_maps = []
    for box, (seg, bgmap, noise) in zip(boxes, parts):
        # the whole-frame path's expressions (background._photo_levels), on the box
        thr = np.maximum(params.k_sigma * np.maximum(noise, 1.0 / math.sqrt(12.0)),
                         params.rel_threshold * fr.peak)
        fr.region_maps.append((box, *(m.astype(np.float32, copy=False) for m in (seg / thr, bgmap, thr))))
    return True


class _RegionMaps:
    """The whole-frame maps on boxes: (smoothed − background, background, noise σ)."""

    def __init__(self, pb: PhotoBlocks, H: int, W: int, f: int, matters: np.ndarray):
        self.pb, self.H, self.W, self.f, self.matters = pb, H, W, f, matters
        self.covered = np.zeros(matters.shape, bool)   # blocks whose maps are made
        self.opened = np.zeros(matters.shape, bool)    # blocks whose opening is made (if it matters)
        self.openings: list = []
        self.full = None if (H % 4 == 0 and W % 4 == 0) else enlarge(pb.small, H, W)

    def box(self, y0: int, y1: int, x0: int, x1: int) -> tuple[int, int, int, int]:
        return max(y0 - PAD, 0), min(y1 + PAD, self.H), max(x0 - PAD, 0), min(x1 + PAD, self.W)

    def exact(self, boxes: list[tuple[int, int, int, int]]) -> list:
        """The maps on each box."""
        f = self.f
        need = np.zeros(self.covered.shape, bool)
        for y0, y1, x0, x1 in boxes:
            need[y0 // f:-(-y1 // f), x0 // f:-(-x1 // f)] = True
        more = photo_openings(self.pb, f, need & self.matters & ~self.opened)
        self.openings += more
        if any(b == (0, self.H, 0, self.W) for b, _ in more):
            self.opened[...] = True                    # (made on the whole frame at once)
        else:
            self.opened |= need
        out = []
        for y0, y1, x0, x1 in boxes:
            # the blocks wholly inside (the frame's last, partial ones where the box reaches its edge)
            self.covered[-(-y0 // f):(y1 // f if y1 < self.H else None),
                         -(-x0 // f):(x1 // f if x1 < self.W else None)] = True
            both = self._smooth(y0, y1, x0, x1)
            bgmap = raise_to_opening(np.array(both[..., 0]), (y0, y1, x0, x1), self.openings)
            out.append((self.pb.sm[y0:y1, x0:x1] - bgmap, bgmap, np.maximum(both[..., 1], 0.0)))
        return out

    def _smooth(self, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
        """The enlarged maps on a box: the quarter-size maps' part around it enlarged by 4 (with
        a node to spare on each side: the same weights and nodes as the whole resize)."""
        if self.full is not None:
            return self.full[y0:y1, x0:x1]
        small = self.pb.small
        h4, w4 = small.shape[:2]
        a, c = max(y0 // 4 - 1, 0), max(x0 // 4 - 1, 0)
        b, d = min(-(-y1 // 4) + 1, h4), min(-(-x1 // 4) + 1, w4)
        big = enlarge(np.ascontiguousarray(small[a:b, c:d]), 4 * (b - a), 4 * (d - c))
        return big[y0 - 4 * a:y1 - 4 * a, x0 - 4 * c:x1 - 4 * c]


def _block_box(i: int, shape: tuple[int, int], f: int, H: int, W: int) -> tuple[int, int, int, int]:
    by, bx = np.unravel_index(int(i), shape)
    return int(by) * f, min(int(by) * f + f, H), int(bx) * f, min(int(bx) * f + f, W)


def _block_max(a: np.ndarray, f: int) -> np.ndarray:
    """(⌈H/f⌉, ⌈W/f⌉): each f × f block's largest value."""
    return block_extreme(a, f, "max")
