"""Small, clipped bulbs: a line profile from the core *and* its glow, and a bulb's pieces back together.

A bulb in a phone photo is a small clipped core inside a wide glow (the lens's point-spread
function, :mod:`benchmark.render.optics`, and the bulb's diffuser).  The lens spreads the light of each
instant; the rolling shutter then weights what a pixel receives by its *own* line's exposure
window.  So the image of an LED is, pixel by pixel, in light (linear units),

    L(p) = G(p) · w(line of p) + background,

G the bulb's unmodulated image (its disk convolved with the PSF) and w the waveform's exposure
mean per line: the glow is striped with the phase of its own lines, far beyond the core.

:func:`glow_profile` fits that product to the unclipped pixels of a bulb's region: G a smooth
function of the distance d from the bulb's edge (hat functions of d), w one value per line, the
background a constant; by weighted least squares (variable projection, :func:`_fit_product`).
The profile is w, a line's weight its information.  Left out: clipped pixels (lower bounds only)
and their neighbours, more of them along the readout (blooming spills into the next lines).  A
core of one or two stripe periods becomes a profile of as many periods as the glow spans, and
dividing G out removes the multiplicative envelope (bright core, dim rim) that an additive
baseline cannot take and that biases a frequency fit over few periods (:mod:`benchmark.world.occ`).

A photo is fitted in light, through its tone curve's inverse (sRGB: its toe and offset break the
product in encoded values), with every pixel's noise the same in the photo's values (JPEG
quantises its blocks' frequencies, the ISP works on values) and so worth the curve's slope in
light.  Measured on independent synthetic photos (tests/test_small_bulbs.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GLOW_ITERATIONS = 12         # Gauss–Newton steps at most
GLOW_TOL = 1e-5              # ... or until the profile moves less than this (relative)
GLOW_KNOT_PX = 1.0           # hat-function spacing of G near the edge (px of edge distance)
GLOW_KNOT_FAR_PX = 6.0       # ... beyond this, growing by GLOW_KNOT_GROWTH (the glow flattens)
GLOW_KNOT_GROWTH = 1.12
GLOW_GUARD_PX = 4            # clipped pixels' neighbours left out (px; along the readout: 2x)
GLOW_REL_NOISE = 0.01        # a pixel's noise is at least this fraction of its level
GLOW_LINE_FLOOR = 0.02       # the product model's own error per line (fraction of the mean level)
GLOW_MIN_PIXELS = 2          # a line needs this many usable pixels to count
GLOW_MIN_INFO = 4.0          # ... and w known to ±1/√this of the mean level (information Σ ωG²)


@dataclass(frozen=True)
class GlowProfile:
    profile: np.ndarray      # w per line of the crop, mean 1 (NaN: no value)
    weights: np.ndarray      # 1 / variance of each line's w (0: no value)
    pixels: np.ndarray       # usable pixels per line
    rms: float               # the fit's residual per pixel (light units: the image's, linearised)


# ------------------------------------------------------------------------------ tone curves
def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """The sRGB transfer function's inverse (IEC 61966-2-1), v in [0, 1]."""
    v = np.clip(np.asarray(v, dtype=float), 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def _linearised(image: np.ndarray, tone: str | None, full_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """(light, d light / d value): a photo's values through its tone curve's inverse, and what a
    step of one value is worth there (scaled so that light runs 0..full_scale)."""
    if tone is None:
        return image, np.ones_like(image)
    if tone != "srgb":
        raise ValueError(f"tone must be None or 'srgb', got {tone!r}")
    inv = srgb_to_linear
    v = image / full_scale
    eps = 0.5 / full_scale
    slope = (inv(v + eps) - inv(np.maximum(v - eps, 0.0))) / (v + eps - np.maximum(v - eps, 0.0))
    return inv(v) * full_scale, np.maximum(slope, 1e-3)


def image_noise(image: np.ndarray, axis: int, where: np.ndarray | None = None) -> float:
    """A crop's pixel noise σ (its values) from second differences along the lines (a stripe is
    the same along a whole line, and the glow's slope cancels): 1.4826 MAD / √6 over the pixels
    ``where`` (default: all), never below an 8-bit step's 1/√12."""
    a = np.asarray(image, dtype=float)
    a = a if axis == 0 else a.T
    m = np.ones(a.shape, bool) if where is None else np.asarray(where if axis == 0 else where.T, bool)
    d2 = (a[:, :-2] - 2 * a[:, 1:-1] + a[:, 2:])[m[:, :-2] & m[:, 1:-1] & m[:, 2:]]
    if d2.size == 0:
        return 1.0 / math.sqrt(12.0)
    return max(float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0)),
               1.0 / math.sqrt(12.0))


# ----------------------------------------------------------------------------- the profile
def usable_pixels(sat: np.ndarray, axis: int, guard_px: int = GLOW_GUARD_PX) -> np.ndarray:
    """Pixels whose level is the product G·w: not clipped, not next to a clipped pixel (JPEG
    ringing, the tone curve's shoulder) and not within twice that along the readout (blooming
    spills a clipped pixel's excess charge into the neighbouring lines)."""
    import cv2

    sat = np.asarray(sat, bool)
    if not sat.any() or guard_px <= 0:
        return ~sat
    g = int(guard_px)
    ker = np.ones((4 * g + 1, 2 * g + 1) if axis == 0 else (2 * g + 1, 4 * g + 1), np.uint8)
    return ~cv2.dilate(sat.astype(np.uint8), ker).astype(bool)


def glow_profile(image: np.ndarray, sat: np.ndarray, ellipse: tuple, axis: int, *,
                 tone: str | None = None, full_scale: float = 255.0,
                 region: np.ndarray | None = None, noise: float | None = None,
                 guard_px: int | None = None) -> GlowProfile:
    """The line profile of one bulb from its core and glow (see the module docstring).

    ``image``: the grey crop around the bulb as read (a raw frame less its black level), wide
    enough to hold the glow down to the noise; no background subtraction needed (a constant is
    fitted).  ``tone``: ``"srgb"`` for a photo (8-bit values, ``full_scale`` 255), None for a
    linear frame.  ``sat``: the crop's clipped pixels.  ``ellipse``: the bulb's edge
    ``(u, v, a, b, phi)`` in crop pixels (the disk fit's; its centre matters, its size does not:
    G's shape takes a size error).  ``axis``: 0 when the stripes run across rows (a line is a
    row), 1 across columns.  ``region``: the bulb's pixels (default: the whole crop; pass the
    blob and its glow without other lights, e.g. the filled hull of the lightly blurred crop above
    its background plus a few noise σ).  ``noise``: the image's noise σ in its values (default:
    :func:`image_noise`, a floor only).  Returns w per line of the crop (its mean 1) with
    weights, for :func:`benchmark.world.occ.decode_frequency_fit`; the lines kept are the run through
    the bulb's centre line, clipped-through lines bridging it."""
    raw = np.asarray(image, dtype=float)
    light, slope = _linearised(raw, tone, full_scale)
    n_lines = raw.shape[axis]
    use = usable_pixels(sat, axis, GLOW_GUARD_PX if guard_px is None else guard_px)
    use &= np.isfinite(light)
    if region is not None:
        use &= np.asarray(region, bool)
    empty = GlowProfile(np.full(n_lines, np.nan), np.zeros(n_lines), np.zeros(n_lines, int), float("nan"))
    if use.sum() < 8:
        return empty
    py, px = np.nonzero(use)
    ln = py if axis == 0 else px
    s2_min = (image_noise(raw, axis, use) if noise is None else float(noise)) ** 2
    fit = _glow_fit(light[use], slope[use], px.astype(float), py.astype(float), ln, n_lines,
                    ellipse, s2_min)
    if fit is None:
        return empty
    w, den, npix, rms = fit
    clipped = (np.asarray(sat, bool) & (True if region is None else np.asarray(region, bool))
               ).any(axis=1 - axis)
    good = (npix >= GLOW_MIN_PIXELS) & (den >= GLOW_MIN_INFO)
    good = _contiguous(good, clipped, float(ellipse[1] if axis == 0 else ellipse[0]))
    # a line's variance: its pixels' noise (1 / information) plus what the product model leaves
    # over, a fixed fraction of the mean level (the dark lines through an unclipped core are
    # known to a hair from their noise alone, not from the model)
    var = 1.0 / np.where(good, den, 1.0) + GLOW_LINE_FLOOR ** 2
    return GlowProfile(np.where(good, w, np.nan), np.where(good, 1.0 / var, 0.0), npix, rms)


def _contiguous(good: np.ndarray, clipped: np.ndarray, centre: float) -> np.ndarray:
    """The good lines of the run through the bulb's centre line.  Lines beyond a gap are the rim
    of the region, a few pixels where G is least known, and sit where a line's error moves the
    frequency most; a line clipped all across (a bright stripe of a heavily over-exposed bulb)
    has no value but is no gap."""
    if not good.any():
        return good
    idx = np.nonzero(good)[0]
    i = int(idx[np.argmin(np.abs(idx - centre))])
    bad = np.nonzero(~(good | clipped))[0]
    lo = bad[bad < i].max() + 1 if (bad < i).any() else 0
    hi = bad[bad > i].min() if (bad > i).any() else len(good)
    out = np.zeros_like(good)
    out[lo:hi] = good[lo:hi]
    return out


def _knots(d_min: float, d_max: float) -> np.ndarray:
    out = [d_min]
    while out[-1] < d_max:
        k = out[-1]
        grow = (k - min(d_min, 0.0)) * (GLOW_KNOT_GROWTH - 1.0) if k > GLOW_KNOT_FAR_PX else 0.0
        out.append(k + max(GLOW_KNOT_PX, grow))
    return np.asarray(out)


def _hat_matrix(d: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """(n_pix, n_knots) piecewise-linear interpolation weights of each d between the knots."""
    k = np.clip(np.searchsorted(knots, d, side="right") - 1, 0, len(knots) - 2)
    t = np.clip((d - knots[k]) / (knots[k + 1] - knots[k]), 0.0, 1.0)
    H = np.zeros((len(d), len(knots)))
    rows = np.arange(len(d))
    H[rows, k] = 1.0 - t
    H[rows, k + 1] += t
    return H


def _glow_fit(y, sl, x, yy, ln, n_lines: int, ellipse: tuple, s2_min: float):
    """The product fit (see :func:`glow_profile`) on the usable pixels: light ``y``, the tone
    curve's slope ``sl``, positions ``(x, yy)``, lines ``ln``.  Returns (w, information per line,
    pixels per line, rms) or None."""
    u, v, a, b, phi = (float(q) for q in ellipse)
    dx, dy = x - u, yy - v
    c, s = math.cos(phi), math.sin(phi)
    th = np.arctan2(-s * dx + c * dy, c * dx + s * dy)
    r_edge = 1.0 / np.sqrt((np.cos(th) / max(a, 1e-3)) ** 2 + (np.sin(th) / max(b, 1e-3)) ** 2)
    d = np.hypot(dx, dy) - r_edge                      # px outside the edge, along the ray
    knots = _knots(float(d.min()), float(d.max()))
    if len(knots) < 2:
        return None
    H = _hat_matrix(d, knots)
    m = H.shape[1]
    omega = 1.0 / (sl * sl)
    theta = None
    for _ in range(3):
        w, theta = _fit_product(y, H, ln, n_lines, omega, theta)
        if w is None:
            return None
        Gp = H @ theta[:m]
        res = y - w[ln] * Gp - theta[m]
        # the pixels' noise, the same in the image's values (worth ``slope`` in light): its level
        # from the residuals, robustly (0.455: a normal variable's median square), plus a small
        # part proportional to the level
        s2 = max(float(np.median((res / sl) ** 2)) / 0.455, s2_min)
        omega = 1.0 / (s2 * sl * sl + GLOW_REL_NOISE ** 2 * (w[ln] * Gp) ** 2)
    den = np.bincount(ln, weights=omega * Gp * Gp, minlength=n_lines)
    return w, den, np.bincount(ln, minlength=n_lines), float(np.sqrt(np.mean(res * res)))


def _fit_product(y: np.ndarray, H: np.ndarray, ln: np.ndarray, n_lines: int,
                 omega: np.ndarray, theta: np.ndarray | None = None):
    """Weighted least squares of y_p ≈ w[ln_p] · (H g)_p + c (pixel weights ``omega``).
    Variable projection: w, given G = H g, is each line's own linear fit, so only θ = (g, c) is
    iterated, by Gauss–Newton with Kaufman's Jacobian (the model's derivative with each line's
    direction G projected out) and Levenberg–Marquardt damping.  (Alternating between G and w
    crawls along the valley where the two trade; Gauss–Newton on all of them overshoots.)  The
    scale gauge (κ·g, w/κ) is held by a penalty along g.  Returns (w, θ), w normalised to a
    mean of 1 over the lines with a value (its sign too is a gauge), or (None, None)."""
    from scipy import sparse

    n_pix, m = H.shape
    D = np.concatenate([H, np.ones((n_pix, 1))], axis=1)   # d model / d θ at w = 1
    is_g = np.r_[np.ones(m, bool), False]
    sq = np.sqrt(omega)
    Lt = sparse.csr_matrix((np.ones(n_pix), (ln, np.arange(n_pix))), shape=(n_lines, n_pix))

    def solve_w(th):
        Gp = H @ th[:m]
        yc = y - th[m]
        den = Lt @ (omega * Gp * Gp)
        # (a line whose pixels all lie where G is ~0 says little about w: 0, not num / ~0)
        den = np.where(den > 1e-9 * den.max(), den, 0.0)
        w = np.where(den > 0, Lt @ (omega * yc * Gp), 0.0) / np.where(den > 0, den, 1.0)
        r = sq * (yc - w[ln] * Gp)
        return w, Gp, den, r, float(r @ r)

    if theta is None:        # start: G alone, w = 1 (a plain linear fit, no background)
        theta = np.zeros(m + 1)
        theta[:m] = np.linalg.lstsq(H * sq[:, None], y * sq, rcond=None)[0]
    w, Gp, den, r, f0 = solve_w(theta)
    lam = 1e-4
    for _ in range(GLOW_ITERATIONS):
        A = D * np.where(is_g, w[ln, None], 1.0)
        proj = (Lt @ ((omega * Gp)[:, None] * A)) / np.where(den > 0, den, 1.0)[:, None]
        J = sq[:, None] * (A - Gp[:, None] * proj[ln])
        N = J.T @ J
        rhs = J.T @ r
        gauge = np.where(is_g, theta, 0.0) / max(np.linalg.norm(theta[:m]), 1e-300)
        dN = np.diag(N).copy()
        N += (np.trace(N) / (m + 1)) * np.outer(gauge, gauge)
        for _ in range(12):
            step = np.linalg.solve(N + np.diag(lam * dN + 1e-12 * dN.max() + 1e-300), rhs)
            w1, Gp1, den1, r1, f1 = solve_w(theta + step)
            if f1 <= f0:
                break
            lam *= 10.0
        else:
            break
        theta = theta + step
        moved = np.max(np.abs(w1 - w)) / max(np.max(np.abs(w1)), 1e-300)
        w, Gp, den, r, f_prev, f0 = w1, Gp1, den1, r1, f0, f1
        lam = max(lam / 10.0, 1e-9)
        if moved < GLOW_TOL or f_prev - f1 <= 1e-9 * f_prev:
            break
    # (the plain mean over the lines with a value: a weighted one would be the dark lines')
    scale = float(np.mean(w[den > 0])) if (den > 0).any() else 0.0
    if not np.isfinite(scale) or scale == 0:
        return None, None
    theta = theta.copy()
    theta[:m] *= scale
    return w / scale, theta


# ------------------------------------------------------------------------ for the detector
GLOW_BELOW_PERIODS = 3.0     # a disk spanning fewer periods of the highest frequency: core + glow
GLOW_CROP_REACH = 4.0        # the crop reaches this many disk radii from the centre (40 px at least)
GLOW_REGION_SIGMA = 3.0      # the region: where the lightly blurred crop is this many noise σ up


def glow_crop_box(ellipse: tuple, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1) of the crop :func:`decode_bulb` wants around a disk ``(u, v, a, b,
    phi)`` (image pixels) in an image of ``shape``: the glow's reach, clipped to the image."""
    u, v, a, b = (float(q) for q in ellipse[:4])
    pad = int(max(40.0, GLOW_CROP_REACH * max(a, b)))
    H, W = shape
    return max(int(v) - pad, 0), min(int(v) + pad + 1, H), max(int(u) - pad, 0), min(int(u) + pad + 1, W)


def few_periods(ellipse: tuple, axis: int, line_time_s: float, candidates_hz) -> bool:
    """Whether a disk ``(u, v, a, b, phi)`` spans fewer than ``GLOW_BELOW_PERIODS`` periods of the
    highest candidate frequency across its lines: too few for its own profile, a case for
    :func:`decode_bulb`."""
    a, b, phi = (float(q) for q in ellipse[2:5])
    c, s = math.cos(phi), math.sin(phi)
    half = math.hypot(a * s, b * c) if axis == 0 else math.hypot(a * c, b * s)
    return 2 * half * line_time_s * float(np.max(candidates_hz)) < GLOW_BELOW_PERIODS


def decode_bulb(crop: np.ndarray, sat: np.ndarray, ellipse: tuple, axis: int, noise: float,
                line_time_s: float, candidates_hz, *, tone: str | None = None):
    """The frequency id of a small bulb (:func:`few_periods`) from its core and glow.
    ``crop``: the grey image over :func:`glow_crop_box` as read; ``sat``: its clipped pixels;
    ``ellipse``: the disk fit's, in crop pixels; ``noise``: the image's noise σ (its values).
    The region is the filled hull of the crop (blurred by 3 px) ``GLOW_REGION_SIGMA`` σ above
    its border's median.  Returns a :class:`benchmark.world.occ.FrequencyDecode` (``index`` −1: no
    id)."""
    import cv2

    from benchmark.world.occ import FrequencyDecode, decode_frequency_fit

    crop = np.asarray(crop, dtype=float)
    border = np.r_[crop[:3].ravel(), crop[-3:].ravel(), crop[:, :3].ravel(), crop[:, -3:].ravel()]
    lit = cv2.GaussianBlur(crop - np.median(border), (0, 0), 3.0) >= GLOW_REGION_SIGMA * max(noise, 0.3)
    if not lit.any():
        return FrequencyDecode(-1, float("nan"), 0.0, 0.0, float("nan"))
    region = np.zeros(crop.shape, np.uint8)
    cv2.fillConvexPoly(region, cv2.convexHull(cv2.findNonZero(lit.astype(np.uint8))), 1)
    gp = glow_profile(crop, sat, ellipse, axis, tone=tone, region=region.astype(bool), noise=noise)
    return decode_frequency_fit(gp.profile, gp.weights, line_time_s, candidates_hz)
