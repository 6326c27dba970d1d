"""Steps 3 and 4 of :func:`benchmark.detect.detect`, blob by blob: its crop and local background,
its stripe axis, and its centroid (the disk fit, or the intensity-weighted mean).

**Stripe axis**: the gradient energy along rows against along columns of a blob's interior (a
blob with stripes across rows varies from row to row, not along a row); blobs that cannot tell
take the image's majority.

**Centroid**: the disk model of :mod:`benchmark.detect.diskfit`.  A blob of ``edge_min_radius``
or more in a photo, or clipped, or glowing (lit ``halo_min`` beyond its disk) is fitted on bands
around its edge, narrowing pass by pass, from the lit disk without its glow
(:func:`~benchmark.detect.diskfit.disk_mask`), each line a step: a bright bulb's glow and core,
striped like it, then leave the centre alone, only the edge places it; a mostly clipped one is
decoded from its glow's stripes (:func:`~benchmark.detect.diskfit.halo_profile`).  Otherwise,
when the blob has no stripes, the centroid is the background-subtracted intensity-weighted one
(over the blob dilated by two pixels, so that the anti-aliased rim counts).  Saturation: a raw
frame's given level (or its visibly clipped top value); a photo's is found from its lit pixels
(:func:`~benchmark.detect.background.clip_level`: white balance and JPEG put a colour photo's
clipped grey below 255 and spread it), and the last ``sat_margin`` below it counts as clipped too.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from benchmark.core.photometry import ToneCurve
from benchmark.detect.background import Frame, clip_level
from benchmark.detect.diskfit import (DiskFit, coverage, disk_mask, edge_distance, ellipse_init, filled_hull,
                                      fit_disk, fit_gradient, halo_profile, line_weights, per_line)
from benchmark.detect.params import DetectParams
from benchmark.detect.segment import Blob

PAD = 3                        # px around a blob's box: its surroundings


@dataclass
class Crop:
    """A blob's padded box: where it is in the frame, its grey values and its pixels."""
    x0: int
    y0: int
    sub: np.ndarray            # grey − black (float64)
    m: np.ndarray              # the blob's lit pixels
    dil: np.ndarray            # ... dilated by two pixels (its surroundings are the rest)
    pieces: int
    area: int                  # lit pixels


@dataclass
class BlobImage:
    """A crop with its local background subtracted, its clipped pixels and its stripe axis."""
    crop: Crop
    I: np.ndarray              # sub − local background
    sat: np.ndarray            # clipped pixels (within dil)
    region: np.ndarray         # the lit pixels' filled convex hull
    axis: int | None           # its own stripe axis, if it can tell
    anisotropy: float
    ring_background: bool = False   # the local background is the median of its surroundings


@dataclass
class Measured:
    """One blob's measurement (frame pixels)."""
    u: float
    v: float
    area: float
    flux: float
    saturated: bool
    profile: np.ndarray | None  # the line profile to decode (a striped blob only)
    weights: np.ndarray | None  # its lines' decoding weights
    axis: int
    striped: bool
    radius: float
    #: (with ``gradient``) d(u, v)/d(grey DN) of each crop pixel (2, h, w), the crop's origin
    grad: np.ndarray | None = None
    origin: tuple[int, int] = (0, 0)
    disk: tuple | None = None   # the disk fit's ellipse (u, v, a, b, phi), frame pixels, if it converged


def crop_blobs(fr: Frame, blobs: list[Blob]) -> list[Crop]:
    """Each blob's padded box; in a photo, only the blobs that stand out of their own
    surroundings (a photo's background map cannot follow every turn of a room's light, and a
    bulb does stand out)."""
    crops = []
    for bl in blobs:
        h, w = bl.mask.shape
        x0, y0 = max(bl.x0 - PAD, 0), max(bl.y0 - PAD, 0)
        x1, y1 = min(bl.x0 + w + PAD, fr.W), min(bl.y0 + h + PAD, fr.H)
        sub = fr.gray(y0, y1, x0, x1).astype(np.float64)
        m = np.zeros(sub.shape, bool)
        m[bl.y0 - y0:bl.y0 - y0 + h, bl.x0 - x0:bl.x0 - x0 + w] = bl.mask
        dil = cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        ring = ~dil
        if fr.photo and ring.sum() >= 8:
            ss = fr.photo_maps(y0, y1, x0, x1)[0]
            if float(ss[m].max() - np.median(ss[ring])) < fr.peak_min - fr.bg:
                continue
        crops.append(Crop(x0, y0, sub, m, dil, bl.pieces, int(bl.mask.sum())))
    return crops


def saturation_level(fr: Frame, crops: list[Crop], params: DetectParams) -> float:
    """The clipping level above black (inf: none); a photo's from its lit pixels, where none was
    given (and ``fr.saturation_dn`` set to it)."""
    if fr.saturation_dn is None and fr.photo:
        # JPEG spreads a photo's clipping below full scale; +½: the rounding that the test
        # ``≥ saturation_dn − ½`` (:func:`prepare_blob`) allows integer levels
        lit = np.concatenate([c.sub[c.m] for c in crops]) + fr.black
        level = clip_level(lit, params=params)
        fr.saturation_dn = (255.0 if level is None
                            else level - params.sat_margin * (level - fr.black) + 0.5)
    return (float(fr.saturation_dn) - fr.black) if fr.saturation_dn is not None else np.inf


def prepare_blob(fr: Frame, c: Crop) -> BlobImage:
    """The crop minus its local background (the median of its surroundings, unless that is
    implausibly bright: another blob's light), its clipped pixels and its stripe axis."""
    ring = ~c.dil
    if not fr.photo:
        base, above = fr.bg, fr.thr - fr.bg
    else:
        _, bgmap, thr_map = fr.photo_maps(c.y0, c.y0 + c.sub.shape[0], c.x0, c.x0 + c.sub.shape[1])
        base, above = float(np.median(bgmap)), float(np.median(thr_map))
    local_bg = float(np.median(c.sub[ring])) if ring.sum() >= 8 else base
    from_ring = ring.sum() >= 8
    if not np.isfinite(local_bg) or local_bg > base + above:
        local_bg, from_ring = base, False
    I = c.sub - local_bg
    sat = ((c.sub + fr.black >= fr.saturation_dn - 0.5) if fr.saturation_dn is not None
           else np.zeros(c.sub.shape, bool))
    sat = sat & c.dil
    region = filled_hull(c.m).astype(bool)
    ax, an = stripe_axis(I, region, fr.sigma_px, fr.peak - fr.bg)
    return BlobImage(c, I, sat, region, ax, an, bool(from_ring))


def stripe_axis(I: np.ndarray, region: np.ndarray, sigma: float, peak: float) -> tuple[int | None, float]:
    """0 (stripes across rows), 1 (across columns) or None; and the anisotropy in [−1, 1]."""
    r = region
    dy = np.diff(I, axis=0)
    my = r[1:] & r[:-1]
    dx = np.diff(I, axis=1)
    mx = r[:, 1:] & r[:, :-1]
    if my.sum() < 2 or mx.sum() < 2:
        return None, 0.0
    ey = float(np.mean(dy[my] ** 2))
    ex = float(np.mean(dx[mx] ** 2))
    an = (ey - ex) / max(ey + ex, 1e-30)
    strong = abs(ey - ex) > 4 * sigma ** 2 + (0.03 * peak) ** 2
    if strong and abs(an) > 0.3:
        return (0 if an > 0 else 1), an
    return None, an


def common_axis(blobs: list[BlobImage]) -> int:
    """Every blob of one photo has its stripes across the same axis: the decided blobs' majority;
    failing that (over-exposed bulbs whose stripes are narrow dips in a clipped disk), the sign
    of the blobs' summed anisotropy; rows by default."""
    decided = [b.axis for b in blobs if b.axis is not None]
    if decided:
        return 0 if decided.count(0) >= decided.count(1) else 1
    lean = float(np.sum([b.anisotropy for b in blobs]))
    return 1 if lean < -0.2 * len(blobs) else 0


# -------------------------------------------------------------------------------- one blob
def measure_blob(b: BlobImage, axis: int, photo: bool, sat_level: float, aspect: float,
                 fast: bool, params: DetectParams, tone: ToneCurve | None = None,
                 gradient: bool = False) -> Measured:
    """A blob's centroid, size, flux and line profile (see the module docstring).  ``tone``: the
    image's tone curve, undone for the flux (its background too) when the image is not linear.
    ``gradient``: also the centroid's derivative by each pixel (:func:`centroid_gradient`)."""
    c, I, sat = b.crop, b.I, b.sat
    if tone is None:
        flux = float(I[c.dil].sum())
    else:
        lit = c.sub[c.dil]
        flux = float((tone(lit) - tone(lit - I[c.dil])).sum())
    um, vm = _weighted_centroid(I, c.m, c.dil)
    init, edge = _start(I, c.m, c.dil, sat, axis, photo, params)
    band = None if edge else _big_blob_band(I, c.dil, b.region, init, params)
    if sat.any():
        band = _without_blooming(sat, axis, band)
    if edge:
        fit = _fit_edge(I, sat, sat_level, axis, init, aspect, band, fast, params)
    else:
        fit = fit_disk(I, sat, sat_level, axis, init, aspect, band, batched=fast)
    striped, prof, dec_w = _line_profile(I, sat, fit, axis, edge, c.pieces, params)
    if striped or (edge and fit.ok):
        # (a big blob's edge fit is the better centroid, stripes or not)
        u, v = fit.u, fit.v
        area = math.pi * fit.a * fit.b
        radius = max(fit.a, fit.b)
    else:
        u, v = um, vm
        area = math.pi * fit.a * fit.b if fit.ok else c.area
        radius = math.sqrt(area / math.pi)
    grad = None
    if gradient:
        fitted = striped or (edge and fit.ok)
        grad = centroid_gradient(b, fit if fitted else None, sat_level, axis, aspect, band,
                                 params.edge_bands[-1] if edge else None)
    disk = (fit.u + c.x0, fit.v + c.y0, fit.a, fit.b, fit.phi) if fit.ok else None
    return Measured(u + c.x0, v + c.y0, float(area), flux, bool(sat.any()),
                    prof if striped else None, dec_w, axis, striped, radius, grad, (c.x0, c.y0), disk)


def centroid_gradient(b: BlobImage, fit: DiskFit | None, sat_level: float, axis: int,
                      aspect: float, band, edge_width: float | None) -> np.ndarray:
    """d(u, v)/d(grey DN) of each crop pixel (2, h, w), to first order: the disk fit's
    (:func:`~benchmark.detect.diskfit.fit_gradient`; an edge fit's last band), or the weighted
    centroid's ((x − u) / flux over the dilated blob); and through the local background, the
    median of the surroundings, which every pixel of the blob has subtracted (the median of n
    pixels varies as a mean of 2n / π: its derivative taken as √(π/2) / n per pixel, so that the
    variance comes out right for pixels of equal noise)."""
    c, I = b.crop, b.I
    if fit is not None:
        if edge_width is not None:      # the last band of _fit_edge
            eb = np.abs(edge_distance(I.shape, (fit.u, fit.v, fit.a, fit.b, fit.phi))) <= edge_width
            band = eb if band is None else (eb & band)
        G = fit_gradient(I, b.sat, sat_level, axis, fit, aspect, band, offsets=edge_width is not None)
    else:
        w = np.where(c.dil, I, 0.0)
        tot = float(w.sum())
        G = np.zeros((2,) + I.shape)
        if tot > 0:
            yy, xx = np.mgrid[0:I.shape[0], 0:I.shape[1]]
            u, v = (w * xx).sum() / tot, (w * yy).sum() / tot
            G[0] = np.where(c.dil, (xx - u) / tot, 0.0)
            G[1] = np.where(c.dil, (yy - v) / tot, 0.0)
    if b.ring_background:
        ring = ~c.dil
        G -= G.sum(axis=(1, 2))[:, None, None] * (math.sqrt(math.pi / 2) / ring.sum()) * ring
    return G


def _weighted_centroid(I: np.ndarray, m: np.ndarray, dil: np.ndarray) -> tuple[float, float]:
    """The background-subtracted intensity-weighted centroid over ``dil`` (the lit pixels' mean
    where nothing is above the background)."""
    wsum = np.where(dil, I, 0.0)
    tot = wsum.sum()
    hh, ww = I.shape
    if tot > 0:
        yy, xx = np.mgrid[0:hh, 0:ww]
        return float((wsum * xx).sum() / tot), float((wsum * yy).sum() / tot)
    ys, xs = np.nonzero(m)
    return float(xs.mean()), float(ys.mean())


def _start(I, m, dil, sat, axis, photo, params) -> tuple[tuple, bool]:
    """(the fit's starting ellipse, whether to fit the edge).  A big blob that is more than a
    flat disk is fitted on its edge, from the disk without its glow: in a photo (a tone curve,
    sharpening, JPEG: never a flat disk), or clipped, or with a glow around it (lit well beyond
    its disk); a flat disk the plain way."""
    init = ellipse_init(m)
    if min(init[2], init[3]) < params.edge_min_radius:
        return init, False
    disk = disk_mask(I, dil, sat, axis, params.disk_level)
    if disk.sum() < params.min_area:
        return init, False
    around = cv2.dilate(filled_hull(disk), np.ones((5, 5), np.uint8)).astype(bool)
    edge = photo or bool(sat.any()) or (m & ~around).sum() > params.halo_min * m.sum()
    return (ellipse_init(disk) if edge else init), edge


def _big_blob_band(I, dil, region, init, params) -> np.ndarray | None:
    """A blob of more than ``fit_max_pixels`` is fitted on a band around its edge only (its
    lit rim and the starting ellipse's anti-aliased edge, widened); smaller ones on all pixels."""
    if I.size <= params.fit_max_pixels:
        return None
    hh, ww = I.shape
    yy, xx = np.mgrid[0:hh, 0:ww]
    covi = coverage(np.array([init[0], init[1], math.log(init[2]), math.log(init[3]), init[4]]),
                    xx.astype(float), yy.astype(float))
    band = dil & ~(cv2.erode(region.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool))
    band |= (covi > 0) & (covi < 1)
    return cv2.dilate(band.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)


def _without_blooming(sat: np.ndarray, axis: int, band: np.ndarray | None) -> np.ndarray:
    """Blooming spills saturated lines' excess charge along the readout, into lines that are not
    lit themselves (dark stripes, beyond the disk's rim): the fit leaves out the unsaturated lines
    near saturated ones."""
    hh, ww = sat.shape
    sat_line = sat.any(axis=1 - axis)
    reach = max(3, int(round(0.03 * max(hh, ww))))
    # ('full', centred: 'same' would return the kernel's length for a short blob)
    near = np.convolve(sat_line.astype(float), np.ones(2 * reach + 1), "full")[
        reach:reach + len(sat_line)] > 0
    drop = near & ~sat_line
    keep = np.broadcast_to(per_line(~drop, axis), sat.shape)
    return keep.copy() if band is None else (band & keep)


def _fit_edge(I, sat, sat_level, axis, init, aspect, band, fast, params) -> DiskFit:
    """The bulb's edge locates it, its glow and core do not: a step per line, fitted on
    narrowing bands around the edge (``edge_bands``), each pass from the last one's ellipse."""
    fit = None
    for k, width in enumerate(params.edge_bands):
        eb = np.abs(edge_distance(I.shape, init)) <= width
        trial = fit_disk(I, sat, sat_level, axis, init, aspect,
                         eb if band is None else (eb & band), batched=fast, offsets=True,
                         tol=1e-7 if k == len(params.edge_bands) - 1 else 1e-4)
        if not trial.ok:
            break
        fit, init = trial, (trial.u, trial.v, trial.a, trial.b, trial.phi)
    return trial if fit is None else fit


def _line_profile(I, sat, fit: DiskFit, axis: int, edge: bool, pieces: int, params: DetectParams):
    """(striped, profile, decoding weights): the disk's lines, or a mostly clipped bulb's glow;
    a blob is striped when its line gains vary by more than ``stripe_min_variation``, or when it
    was merged from pieces."""
    if not fit.ok:
        return False, None, None
    prof, wts, dec_w = fit.gains, fit.chord, line_weights(fit.chord)
    lines = dec_w > 0
    if edge and (sat.any(axis=1 - axis) & lines).sum() >= params.halo_lines * max(lines.sum(), 1):
        prof, wts = halo_profile(I, sat, fit, axis, params.halo)
        dec_w = wts
    sel = wts >= 1.0
    gs = prof[sel]
    striped = False
    if gs.size >= 2 and np.max(gs) > 0:
        mean, sd = weighted_spread(gs, wts[sel])
        striped = (sd / max(mean, 1e-30) > params.stripe_min_variation) or pieces > 1
    return striped, prof, dec_w


def weighted_spread(g: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """(mean, standard deviation) of line gains ``g`` weighted by ``w``: how much a blob's lines
    vary, the test of whether it is striped (disks here, other fixtures in ``shapes``)."""
    mean = np.sum(w * g) / np.sum(w)
    return mean, math.sqrt(np.sum(w * (g - mean) ** 2) / np.sum(w))


def measure_blobs(fr: Frame, crops: list[Crop], sat_level: float, aspect: float, fast: bool,
                  params: DetectParams, tone: ToneCurve | None = None, axis: int | None = None,
                  axis_out: dict | None = None, gradient: bool = False) -> list[Measured]:
    """Every blob's measurement, the stripe axis of those that cannot tell their own taken from
    the others (or ``axis``: a crop's, its whole frame's; ``axis_out["axis"]`` receives it)."""
    prepared = [prepare_blob(fr, c) for c in crops]
    consensus = common_axis(prepared) if axis is None else axis
    if axis_out is not None:
        axis_out["axis"] = consensus
    return [measure_blob(b, consensus if b.axis is None else b.axis, fr.photo, sat_level, aspect,
                         fast, params, tone, gradient) for b in prepared]
