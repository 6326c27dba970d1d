"""Step 1 of :func:`benchmark.detect.detect`: the image's background, noise and threshold, and its
clipping level.

A raw frame (linear DN, anything but 8-bit) has one background level and noise σ (median and MAD,
from a sparse grid of pixels on a big frame); a photo (8-bit) has maps of both
(:func:`photo_background`), and is segmented in units of its local threshold.  :func:`prepare`
makes the :class:`Frame` that the later steps read.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from benchmark.detect.opening import opening, opening_boxes, opening_upper, raise_to_opening
from benchmark.detect.params import DEFAULT_PARAMS, DetectParams

DIFF_MAD_TO_SIGMA = 1.4826 / math.sqrt(2.0)   # σ of a pixel from the MAD of two pixels' difference


_REC601 = np.array([0.299, 0.587, 0.114], np.float32)
_GRAY_ROWS = 32                 # rows converted at a time: a block that stays in the cache


def to_gray(image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Grey values (float32): colour by Rec. 601 weights, a few rows at a time (the same numbers
    as converting the whole image at once, without its float copy of three channels); a colour
    image's into ``out`` (float32, its height and width) where given."""
    img = np.asarray(image)
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[..., 0]
        else:
            out = np.empty(img.shape[:2], np.float32) if out is None else out
            for r in range(0, img.shape[0], _GRAY_ROWS):
                np.matmul(img[r:r + _GRAY_ROWS, :, :3].astype(np.float32), _REC601,
                          out=out[r:r + _GRAY_ROWS])
            return out
    if img.ndim != 2:
        raise ValueError(f"an image must be (H, W) or (H, W, 3), got shape {np.shape(image)}")
    return img.astype(np.float32, copy=False)


def gray_smoothed(image: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`to_gray`, its Gaussian blur by ``sigma``): a colour image converted and blurred a
    band of rows at a time, each band blurred with the rows its kernel reaches on either side
    while they are still in the cache.  The same numbers as blurring the whole grey frame:
    OpenCV's separable filter makes each row from the rows around it only."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] == 1:
        g = to_gray(img)
        return g, cv2.GaussianBlur(g, (0, 0), sigma)
    H, W = img.shape[:2]
    reach = int(4 * sigma) + 2        # ≥ the kernel's radius (round(8σ + 1) | 1 taps on floats)
    g, sm = np.empty((H, W), np.float32), np.empty((H, W), np.float32)
    done = 0
    for r in range(0, H, 2 * _GRAY_ROWS):
        end = min(r + 2 * _GRAY_ROWS, H)
        to_gray(img[r:end], out=g[r:end])
        top = H if end == H else end - reach          # rows whose neighbours are all converted
        if top > done:
            a, b = max(done - reach, 0), min(top + reach, H)
            sm[done:top] = cv2.GaussianBlur(g[a:b], (0, 0), sigma)[done - a:top - a]
            done = top
    return g, sm


def median(a: np.ndarray, axis: int | None = None, keepdims: bool = False):
    """``np.median(a, axis, keepdims=keepdims)``, the same numbers, by one partition: the middle
    value, or the mean of the two middle ones (np.median also partitions for NaN, which costs it
    several times more; an array with NaN goes to np.median)."""
    a = np.asarray(a)
    if axis is None and not keepdims:
        a, axis = a.ravel(), 0
    if axis is None or a.shape[axis] == 0 or np.isnan(np.max(a)):
        return np.median(a, axis=axis, keepdims=keepdims)
    n = a.shape[axis]
    k = n // 2
    part = np.partition(a, k, axis=axis)
    mid = np.take(part, [k], axis=axis)
    if n % 2 == 0:      # the other middle value: the largest of those below (one pass, no partition)
        mid = np.concatenate([np.max(np.take(part, np.arange(k), axis=axis), axis=axis, keepdims=True),
                              mid], axis=axis)
    return np.mean(mid, axis=axis, keepdims=keepdims)


def background_noise(img: np.ndarray, max_samples: float = 2e6, offset: float = 0.0) -> tuple[float, float]:
    """Robust background level and noise σ (median, 1.4826·MAD), from a subsample of big images
    (a regular grid of about ``max_samples`` pixels); ``offset`` (the black level) is subtracted
    from the samples only, in float32 as :func:`prepare` does on the whole image."""
    step = max(1, int(math.sqrt(img.size / max_samples)))
    sub = img[::step, ::step]
    if sub.dtype in (np.uint8, np.uint16) and float(offset).is_integer() and sub.size:
        # integer samples: the same median and MAD from a histogram (no sort)
        q = np.ascontiguousarray(sub).ravel()
        vals, counts = np.unique(q, return_counts=True) if q.dtype == np.uint8 else _hist(q)
        med = _weighted_median(vals.astype(np.float64) - offset, counts)
        mad = _weighted_median(np.abs(vals.astype(np.float64) - offset - med), counts)
        if 1.4826 * mad == 0.0:
            s = q.astype(np.float64) - offset
        else:
            return med, 1.4826 * mad
    else:
        s = (to_gray(sub) - np.float32(offset)).ravel().astype(np.float64)
        med = float(np.median(s))
        mad = float(np.median(np.abs(s - med)))
    sigma = 1.4826 * mad
    if sigma == 0.0:
        # over half the pixels sit exactly at the background (noiseless, or quantised with little
        # noise): the spread of the values next to it
        near = s[np.abs(s - med) <= 3.0]
        sigma = float(np.std(near)) if near.size else 0.0
    return med, sigma


def diff_sigma(img: np.ndarray, lag: int = DEFAULT_PARAMS.noise_lag,
               samples: float = DEFAULT_PARAMS.bg_samples) -> float:
    """Noise σ from differences of pixels ``lag`` apart along rows (1.4826·MAD/√2), from about
    ``samples`` of them (rows spread evenly): blind to smooth backgrounds (a room, a gradient)
    that inflate a plain MAD, and with the lag beyond the reach of smoothing and sharpening, which
    correlate neighbours."""
    if img.shape[1] <= lag:
        return 0.0
    step = max(1, int(img.size // samples))
    d = (img[::step, lag:] - img[::step, :-lag]).ravel().astype(np.float64)
    if not d.size:
        return 0.0
    return float(DIFF_MAD_TO_SIGMA * median(np.abs(d - median(d))))


def _block_rows(n: int, block: int) -> tuple[np.ndarray, np.ndarray]:
    """Blocks of ``block`` (or n) lines spread evenly over 0 … n − 1, the first starting at 0, the
    last ending at n − 1 (neighbours may overlap a little): (centres, every fourth line of each
    block, (blocks, lines))."""
    B = max(1, min(block, n))
    starts = np.round(np.linspace(0, n - B, max(1, round(n / B)))).astype(np.int64)
    return starts + 0.5 * (B - 1), starts[:, None] + np.arange(0, B, 4)[None, :]


def _gather_blocks(a: np.ndarray, by: np.ndarray, bx: np.ndarray) -> np.ndarray:
    """(blocks down, blocks across, samples) of ``a`` at the lines of :func:`_block_rows`."""
    return _as_blocks(a[np.ix_(by.ravel(), bx.ravel())], by, bx)


def _as_blocks(g: np.ndarray, by: np.ndarray, bx: np.ndarray) -> np.ndarray:
    """The samples ``g`` (rows ``by``, columns ``bx``, flattened) as (blocks down, across, samples)."""
    return g.reshape(by.shape[0], by.shape[1], bx.shape[0], bx.shape[1]).transpose(0, 2, 1, 3).reshape(
        by.shape[0], bx.shape[0], -1)


def _interp_blocks(grid: np.ndarray, centres: np.ndarray, at: np.ndarray, axis: int) -> np.ndarray:
    """``grid`` (values at block ``centres`` along ``axis``) at positions ``at``: linear between
    centres and beyond the outermost ones (extrapolated), constant for a single block."""
    if len(centres) < 2:
        return np.repeat(np.take(grid, [0], axis=axis), len(at), axis=axis)
    i = np.clip(np.searchsorted(centres, at) - 1, 0, len(centres) - 2)
    t = ((at - centres[i]) / (centres[i + 1] - centres[i])).astype(grid.dtype)
    # (hi − lo from the steps between neighbours: the same differences, taken before gathering)
    lo, step = np.take(grid, i, axis=axis), np.take(np.diff(grid, axis=axis), i, axis=axis)
    shape = [1] * grid.ndim
    shape[axis] = len(at)
    return lo + t.reshape(shape) * step


def _small_maps(grids: np.ndarray, cy: np.ndarray, cx: np.ndarray, H: int, W: int) -> np.ndarray:
    """(⌈H/4⌉, ⌈W/4⌉, k) maps from (ny, nx, k) block values (:func:`_interp_blocks` both ways):
    the maps at a quarter of the size, which :func:`enlarge` takes to full size bilinearly (maps
    this smooth lose nothing by it)."""
    h4, w4 = -(-H // 4), -(-W // 4)
    # the positions OpenCV's resize takes the small map's pixels to be at
    ay = (np.arange(h4) + 0.5) * (H / h4) - 0.5
    ax = (np.arange(w4) + 0.5) * (W / w4) - 0.5
    return _interp_blocks(_interp_blocks(grids.astype(np.float32), cy, ay, 0), cx, ax, 1)


def enlarge(small: np.ndarray, H: int, W: int) -> np.ndarray:
    """(H, W, k): the small maps at full size (OpenCV's bilinear resize)."""
    return cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR).reshape(H, W, -1)


def map_lower_bounds(small: np.ndarray, H: int, W: int, f: int) -> np.ndarray:
    """(⌈H/f⌉, ⌈W/f⌉, k): each f × f block's smallest value of the enlarged maps, from below
    (float64): the smallest of the quarter-size nodes its pixels are interpolated from (a
    bilinear map takes its extremes at its nodes), loosened against rounding."""
    m = small.reshape(small.shape[0], small.shape[1], -1)
    for axis, n in ((0, H), (1, W)):
        lo, hi = _nodes(n, m.shape[axis], f)
        span = int((hi - lo).max()) + 1
        # the smallest of nodes lo … lo + span − 1 (beyond the end: none)
        kern = np.ones((span, 1) if axis == 0 else (1, span), np.uint8)
        run = cv2.erode(m, kern, anchor=(0, 0)).reshape(m.shape)
        m = np.take(run, lo, axis=axis)
    m = m.astype(np.float64)
    return (m - 1e-4 * np.abs(m) - 1e-4).reshape(m.shape[0], m.shape[1], *small.shape[2:])


def _nodes(n: int, n_small: int, f: int) -> tuple[np.ndarray, np.ndarray]:
    """(first, last) node of an ``n_small`` → ``n`` bilinear enlargement that each block of f
    pixels reads (OpenCV's pixel-centre mapping, clamped at the ends), with one to spare."""
    starts = np.arange(0, n, f)
    ends = np.minimum(starts + f, n) - 1
    scale = n_small / n
    lo = np.floor((starts + 0.5) * scale - 0.5).astype(np.int64) - 1
    hi = np.floor((ends + 0.5) * scale - 0.5).astype(np.int64) + 2
    return np.clip(lo, 0, n_small - 1), np.clip(hi, 0, n_small - 1)


def _block_noise(sm: np.ndarray, by: np.ndarray, bx: np.ndarray, lag: int) -> np.ndarray:
    """Each block's noise σ from differences ``lag`` px apart along rows (see :func:`diff_sigma`),
    the median of the 3 × 3 blocks around it; a photo too narrow for that has its pixels' spread
    instead."""
    from scipy.ndimage import median_filter

    W = sm.shape[1]
    if W > 2 * lag:
        # the differences at the sampled pixels only; the last ``lag`` columns take the
        # difference ``lag`` to their left, as the row's last full difference
        xs = bx.ravel()
        x = np.where(xs < W - lag, xs, xs - lag)
        rows = by.ravel()
        d = _as_blocks(sm[np.ix_(rows, x + lag)] - sm[np.ix_(rows, x)], by, bx)
    else:
        d = _gather_blocks(math.sqrt(2.0) * (sm - median(sm)), by, bx)
    dev = np.abs(d - median(d, axis=2, keepdims=True))
    return median_filter(DIFF_MAD_TO_SIGMA * median(dev, axis=2), size=3, mode="nearest")


@dataclass
class PhotoBlocks:
    """A photo's smoothed grey values and its background and noise maps at a quarter of the size
    (:func:`photo_blocks`); ``opening``: the side (px) of the square the photo is opened by."""
    sm: np.ndarray
    small: np.ndarray           # (⌈H/4⌉, ⌈W/4⌉, 2): background level, noise σ
    opening: int


def photo_blocks(gray: np.ndarray, params: DetectParams = DEFAULT_PARAMS,
                 sm: np.ndarray | None = None) -> PhotoBlocks:
    """The smoothed photo (``sm``, if made already) and its block maps (see
    :func:`photo_background`)."""
    from scipy.ndimage import median_filter

    if sm is None:
        sm = cv2.GaussianBlur(gray, (0, 0), params.photo_blur)
    H, W = sm.shape
    # bulbs' sizes in pixels grow with the photo's
    B = max(params.bg_block, min(H, W) // 20)
    cy, by = _block_rows(H, B)
    cx, bx = _block_rows(W, B)
    level = median(_gather_blocks(sm, by, bx), axis=2)
    noise = _block_noise(sm, by, bx, params.noise_lag)
    # a block that stands out, by more than a detection threshold, of the blocks around it and of
    # its nearest ones is lit (a big bulb), not background; the others keep their own level, so
    # that the map follows the room's light where a median filter would flatten its highlights
    around = median_filter(level, size=params.bg_span, mode="nearest")
    near = median_filter(level, size=3, mode="nearest")
    tau = params.k_sigma * noise
    level = np.where((level > around + tau) & (level > near + tau), around, level)
    return PhotoBlocks(sm, _small_maps(np.stack([level, noise], axis=2), cy, cx, H, W),
                       params.bg_span * B // 2 | 1)


def photo_background(gray: np.ndarray, params: DetectParams = DEFAULT_PARAMS,
                     sm: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A photo (grey, float32) prepared for segmentation: (smoothed minus background, background
    map, noise σ map of the smoothed image, noise σ of the pixels).

    Gamma, sharpening and JPEG amplify a photo's noise at the pixel scale, far more than at a
    bulb's: smoothing by ``photo_blur`` lifts a dim bulb well clear of it.  A room's light varies
    across the frame, and gamma makes its dark corners many times noisier than the rest, so both
    are maps, from blocks (``bg_block``): the background from their medians (a block that stands
    out of the ``bg_span`` × ``bg_span`` blocks around it and of its nearest ones is a bulb, and
    takes the median around it instead), the noise from their :func:`diff_sigma` (median of the
    3 × 3 around each), both interpolated between block centres; and the background no lower than
    the photo opened by a square of half the span, which keeps a window's sharp edges (bright
    things wider than that are background, narrower ones are not).
    :mod:`~benchmark.detect.photo_rois` makes the same maps on a big photo's regions of interest."""
    pb = photo_blocks(gray, params, sm)
    sm = pb.sm
    H, W = sm.shape
    both = enlarge(pb.small, H, W)
    # a window or a sunlit wall ends in an edge that no smooth map follows: where the photo,
    # opened by a square of half the span (bright things narrower than that erased, wider ones
    # kept as they are), stands above the map, that is the background
    openings = photo_openings(pb, params.roi_factor, opening_matters(pb, params.roi_factor))
    bgmap = raise_to_opening(np.array(both[..., 0]), (0, H, 0, W), openings)
    return (sm - bgmap, bgmap, np.maximum(both[..., 1], 0.0),
            diff_sigma(gray, params.noise_lag, params.bg_samples))


def opening_matters(pb: PhotoBlocks, f: int, lo_level: np.ndarray | None = None) -> np.ndarray:
    """The f × f blocks where the opening may rise above the smooth map (whose lower bounds
    ``lo_level`` are, by :func:`map_lower_bounds`)."""
    if lo_level is None:
        lo_level = map_lower_bounds(pb.small[..., :1], *pb.sm.shape, f)[..., 0]
    return opening_upper(pb.sm, f, pb.opening) > lo_level


def photo_openings(pb: PhotoBlocks, f: int, need: np.ndarray) -> list:
    """The opening (box, values) on the f × f blocks ``need``: on boxes around them, or on the
    whole frame at once where that costs less (OpenCV's erosion and dilation, a row pass and a
    column pass each)."""
    H, W = pb.sm.shape
    boxes = opening_boxes(need, f, H, W, pb.opening)
    if boxes is not None:
        return [(b, opening(pb.sm, pb.opening, *b)) for b in boxes]
    k = pb.opening
    row, col = np.ones((1, k), np.uint8), np.ones((k, 1), np.uint8)
    return [((0, H, 0, W), cv2.dilate(cv2.dilate(cv2.erode(cv2.erode(pb.sm, row), col), row), col))]


def _hist(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = np.bincount(q)
    vals = np.nonzero(h)[0]
    return vals, h[vals]


def _weighted_median(x: np.ndarray, counts: np.ndarray) -> float:
    """np.median of the sample holding each x[i] counts[i] times (the mean of the two middle
    order statistics for an even count)."""
    o = np.argsort(x, kind="stable")
    x, c = x[o], np.cumsum(counts[o])
    n = int(c[-1])
    lo = float(x[np.searchsorted(c, (n - 1) // 2 + 1)])
    hi = float(x[np.searchsorted(c, n // 2 + 1)])
    return float(np.mean([lo, hi]))


def raw_saturation(img: np.ndarray, top: float | None = None) -> float | None:
    """The clipping level of a raw frame (one channel, ≥ 16-bit or float), or None; 8-bit images
    are photos, whose clipping :func:`clip_level` finds."""
    if top is None:
        top = float(img.max()) if img.size else 0.0
    if top <= 0:
        return None
    # an image clipped at its top value: many pixels sit exactly there, at (almost) 2^k − 1
    full = 2 ** math.ceil(math.log2(top + 1)) - 1
    if not (top >= 0.9 * full and np.issubdtype(img.dtype, np.integer)):
        return None
    n_top = int(np.count_nonzero(img == top))
    return top if n_top >= 3 else None


def clip_level(values: np.ndarray, full_scale: float = 255.0,
               params: DetectParams = DEFAULT_PARAMS) -> float | None:
    """The grey level at which a photo's lit pixels (``values``, DN) are clipped, or None.

    A clipped area is flat: its pixels pile up in one or two bins of the histogram (one 8-bit step
    wide), spread a little by JPEG, whereas an unclipped bulb's brightest pixels spread out.  In a
    white-balanced colour photo that pile sits below full scale (the grey of a pixel whose channels
    clipped and were then scaled), so it is looked for in the top quarter of the grey range above
    ``0.75 · full_scale``: the fullest bin there, with at least ``clip_min_pixels`` and
    ``clip_spike`` times as many as the bins 8 to 24 steps below it hold (median).
    """
    q = full_scale / 255.0
    k = np.clip(np.round(np.asarray(values, dtype=np.float64).ravel() / q), 0, 255).astype(np.int64)
    h = np.bincount(k, minlength=256)
    lo = int(0.75 * 255)
    m = lo + int(np.argmax(h[lo:]))
    below = h[max(m - 24, 0):max(m - 8, 1)]
    ref = float(np.median(below)) if below.size else 0.0
    if h[m] >= params.clip_min_pixels and h[m] >= params.clip_spike * max(ref, 1.0):
        return m * q
    return None


# ---------------------------------------------------------------------------- the prepared frame
@dataclass
class Frame:
    """An image prepared for segmentation (grey, black level subtracted) and its levels.

    ``photo``: an 8-bit image (JPEG, an ISP's tone curve), segmented on ``seg`` in units of its
    local threshold ``thr_map`` over the background map ``bgmap``; else a raw frame (linear DN)
    with one background ``bg`` and threshold ``thr``.  ``regions``: a big mono raw frame that is
    never converted as a whole (``src`` is the frame as given; grey values are made per region
    by :meth:`gray`, and ``img``/``seg`` only if the whole frame must be segmented after all)."""
    raw: np.ndarray
    black: float
    photo: bool
    regions: bool
    H: int
    W: int
    src: np.ndarray | None = None      # the mono frame as given (regions path)
    top: float = 0.0                   # its top value (regions path)
    img: np.ndarray | None = None      # grey − black, float32
    seg: np.ndarray | None = None      # what is thresholded
    bgmap: np.ndarray | None = None    # a photo's background map ...
    thr_map: np.ndarray | None = None  # ... and threshold map (above the background)
    bg: float = 0.0
    sigma_px: float = 0.0              # noise σ of a pixel
    peak: float = 0.0
    thr: float = 0.0                   # the threshold, in ``seg``'s units
    peak_min: float = 0.0              # a blob's brightest pixel must reach this
    saturation_dn: float | None = None
    rois: list | None = None           # a big photo's regions of interest (photo_rois), if made
    region_maps: list | None = None    # ... and its maps there: (box, seg, bgmap, thr_map) each
    smooth: np.ndarray | None = None   # a photo's ``img`` blurred by ``photo_blur``, if made

    def gray(self, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
        """Grey values (float32, black subtracted) of a box."""
        if self.regions:
            return to_gray(self.src[y0:y1, x0:x1]) - np.float32(self.black)
        return self.img[y0:y1, x0:x1]

    def photo_maps(self, y0: int, y1: int, x0: int, x1: int) -> tuple[np.ndarray, ...]:
        """A photo's (seg, bgmap, thr_map) on a box: the whole frame's, or those of the region
        (a big photo's, :mod:`~benchmark.detect.photo_rois`) that holds the box."""
        if self.region_maps is None:
            return self.seg[y0:y1, x0:x1], self.bgmap[y0:y1, x0:x1], self.thr_map[y0:y1, x0:x1]
        for (a, b, c, d), *maps in self.region_maps:
            if a <= y0 and y1 <= b and c <= x0 and x1 <= d:
                return tuple(m[y0 - a:y1 - a, x0 - c:x1 - c] for m in maps)
        raise ValueError(f"box {(y0, y1, x0, x1)} is in none of the photo's regions")

    def whole(self) -> np.ndarray:
        """The whole frame to segment (made on the regions path when regions do not pay)."""
        if self.img is None:
            self.seg = self.img = to_gray(self.raw) - np.float32(self.black)
        return self.seg

    @property
    def empty(self) -> bool:
        return self.peak <= self.bg


def use_levels(fr: Frame, levels: dict, params: DetectParams) -> None:
    """A raw frame's background, noise and peak (DN above black) set to ``levels``' (another
    image's: a crop then segments as its whole frame does), and its threshold from them."""
    fr.bg, fr.sigma_px, fr.peak = float(levels["background"]), float(levels["sigma"]), float(levels["peak"])
    _threshold(fr, params)
    fr.peak_min = fr.bg + params.peak_factor * (fr.thr - fr.bg)


def _photo_levels(fr: Frame, params: DetectParams) -> None:
    seg, fr.bgmap, noise, fr.sigma_px = photo_background(fr.img, params, fr.smooth)
    fr.bg = 0.0
    fr.peak = float(seg.max()) if seg.size else 0.0
    # segmented in units of the local threshold (noise varies across a photo; it is never below
    # the 8-bit steps' own, 1/√12 DN)
    fr.thr_map = np.maximum(params.k_sigma * np.maximum(noise, 1.0 / math.sqrt(12.0)),
                            params.rel_threshold * fr.peak)
    fr.seg = seg / fr.thr_map
    fr.thr = 1.0


def _raw_levels(fr: Frame, params: DetectParams) -> None:
    if fr.regions:
        fr.bg, sigma = background_noise(fr.src, params.bg_samples, offset=float(fr.black))
        fr.peak = float(np.float32(fr.top) - np.float32(fr.black)) if fr.src.size else 0.0
    else:
        fr.bg, sigma = background_noise(fr.img)
        fr.seg = fr.img
        fr.peak = float(fr.img.max()) if fr.img.size else 0.0
    fr.sigma_px = sigma
    _threshold(fr, params)


def _threshold(fr: Frame, params: DetectParams) -> None:
    fr.thr = fr.bg + max(params.k_sigma * fr.sigma_px, params.rel_threshold * (fr.peak - fr.bg))
