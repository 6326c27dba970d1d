"""The centre of a fixture that is not a disk (``leds.shape``: a panel, a linear fixture, a ring),
without a shape model, robust to the rolling shutter's stripes.

The disk fit (:mod:`~benchmark.detect.diskfit`) models a blob as an ellipse times a free gain per
line; a rectangle or a ring is no ellipse, and the fit's centre is then off by pixels.  Here the
same idea is kept without the ellipse: each line across the stripes has one gain (the LED's mean
output over that line's exposure), so a pixel's value over its line's gain is the fraction of it
the fixture covers.  Per line: the gain is the mean of the line's pixels at or above
``disk_level`` of its brightest (its plateau; the outermost lines, which the fixture only
partly covers, take their inner neighbour's where that is higher), the line's coverage ``W`` is its
sum over its gain, and its centre along the line is its chord's middle (:func:`_chord_centre`:
no gain moves it, nor the lens' falloff along the line, which moves an intensity-weighted
mean).  Lines in a dark stripe (gain below :data:`DARK` of the brightest line's) say nothing; their
coverage and centre are interpolated from the lit lines either side.  The blob's centre is then the
coverage-weighted mean of the lines' positions and centres: the centroid of the fixture's image
(a ring's hole is in no line's coverage, and its centre is the hole's).  Its limits: where the
fixture's first or last lines fall in a dark stripe, its extent across the stripes is not seen,
and the centre moves by up to half a stripe's width (it averages out over the stripes' phase);
the partly covered pixels of the lines' ends count as their coverage, so blooming along a line
would bias it (not along the readout, which spills into other lines).

The line profile that is decoded is each line's level (its sum over its coverage, so that a dark
line's noise does not lift it), without the outermost two lines (their plateau is low from
partial cover or from a dim stripe: no telling which); the blob is striped when those levels
vary by more than ``stripe_min_variation`` (or it was merged from pieces): the disk fit's verdict
is no guide, as an ellipse often fails to fit a panel at all.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from benchmark.detect.background import diff_sigma, use_levels
from benchmark.detect.diskfit import line_weights
from benchmark.detect.measure import Measured, prepare_blob, weighted_spread
from benchmark.detect.params import DetectParams

DARK = 0.25        # a line below this fraction of the brightest line's gain is in a dark stripe
# a line's chord: its pixels at this fraction of its brightest or more; low enough to keep the
# whole chord of a corner panel that the lens' falloff dims 2 to 1 from end to end, high enough
# to stay ~4 noise sigma above the dimmest panels' background (office-panels: 45 DN, sigma 3.5)
CHORD_LEVEL = 0.35


def line_centroid(I: np.ndarray, dil: np.ndarray, axis: int, level: float) -> tuple[float, float,
                                                                                     np.ndarray, np.ndarray]:
    """(u, v, gains, coverage) of a blob (crop pixels; each line's lit level and coverage, 0
    where unknown) from its background-subtracted crop ``I`` over ``dil`` (see the module)."""
    A = np.where(dil, np.maximum(I, 0.0), 0.0)
    if axis == 1:
        A = A.T
    top = A.max(axis=1)
    g = np.zeros(len(A))
    for r in np.nonzero(top > 0)[0]:
        row = A[r]
        g[r] = row[row >= level * top[r]].mean()
    lit = g > DARK * g.max() if g.max() > 0 else np.zeros(len(g), bool)
    lines = np.nonzero(lit)[0]
    if len(lines) == 0:
        return float("nan"), float("nan"), g, np.zeros(len(g))
    first, last = lines[0], lines[-1]
    if last > first:      # the outermost lines are partly covered: their plateau is low
        g[first] = max(g[first], g[first + 1] if lit[first + 1] else 0.0)
        g[last] = max(g[last], g[last - 1] if lit[last - 1] else 0.0)
    s = A[lines].sum(axis=1)
    W_lit = s / g[lines]
    c_lit = np.array([_chord_centre(A[r], CHORD_LEVEL) for r in lines])
    idx = np.arange(first, last + 1)
    W = np.interp(idx, lines, W_lit)
    c = np.interp(idx, lines, c_lit)
    across = float((W * idx).sum() / W.sum())
    along = float((W * c).sum() / W.sum())
    cover = np.zeros(len(g))
    cover[idx] = W
    # each line's level: its sum over its coverage (a lit line's plateau; a dark line's unbiased
    # by the noise, which a plateau of its brightest pixels is not); the outermost lines' is
    # unknown (their low plateau may be partial cover or a dim stripe: the centroid takes the
    # former, the profile neither)
    gains = np.zeros(len(g))
    raw = np.where(dil, I, 0.0).T if axis == 1 else np.where(dil, I, 0.0)
    gains[idx] = raw[idx].sum(axis=1) / np.maximum(W, 1e-12)
    gains[[first, last]] = 0.0
    return (along, across, gains, cover) if axis == 0 else (across, along, gains, cover)


def _chord_centre(row: np.ndarray, level: float) -> float:
    """The middle of a line's chord: from its first to its last pixel at ``level`` of its
    brightest or more (:data:`CHORD_LEVEL`), each end widened by the partly covered pixels beyond
    it (their sum over the level of the chord's nearest three pixels).  Unlike the line's intensity-weighted mean
    it does not move with a gradient along the line (the lens' cos^4 falloff, 4 to 1 from the
    centre to the corner of a 97-degree camera, makes one of up to 2 along a panel's line)."""
    on = np.nonzero(row >= level * row.max())[0]
    i0, i1 = int(on[0]), int(on[-1])
    a = i0 - 0.5 - row[:i0].sum() / row[i0:min(i0 + 3, i1 + 1)].mean()
    b = i1 + 0.5 + row[i1 + 1:].sum() / row[max(i1 - 2, i0):i1 + 1].mean()
    return 0.5 * (a + b)


def recentre(fr, crops, found: list[Measured], params: DetectParams) -> list[Measured]:
    """``found`` with each blob's centre from :func:`line_centroid` and its line profile from its
    gains, weighted by its lines' coverage (striped: the gains vary by more than
    ``stripe_min_variation``, or the blob was merged from pieces), instead of the disk fit's: for
    fixtures that are not disks (``params.shape_model == 'any'``)."""
    out = []
    for c, m in zip(crops, found):
        b = prepare_blob(fr, c)
        u, v, gains, cover = line_centroid(b.I, c.dil, m.axis, params.disk_level)
        if not np.isfinite(u):
            out.append(m)
            continue
        # striped or not by the fixture's own lines: the disk fit's verdict (none where an
        # ellipse does not fit a panel) says nothing of a rectangle's stripes
        wts = line_weights(cover)
        ends = np.nonzero(cover)[0][[0, -1]]
        wts[ends] = 0.0             # (their level is unknown: line_centroid)
        striped = _varies(gains, wts, params.stripe_min_variation) or c.pieces > 1
        out.append(replace(m, u=u + c.x0, v=v + c.y0, striped=striped,
                           profile=gains if striped else None, weights=wts))
    return out


def _varies(gains: np.ndarray, wts: np.ndarray, rel: float) -> bool:
    """Whether the line gains' weighted spread exceeds ``rel`` of their mean (a striped blob)."""
    sel = wts > 0
    if sel.sum() < 2:
        return False
    mean, sd = weighted_spread(gains[sel], wts[sel])
    return mean > 0 and sd > rel * mean


def steady_noise(fr, params: DetectParams) -> None:
    """A raw frame's noise σ (and its threshold) from differences of nearby pixels where that is
    less than the MAD's: a room lit unevenly (a window's wall beside a dark ceiling) widens the
    MAD of the whole frame, and with it the threshold, until a panel in the dim corner of a wide
    lens (its cos^4 falloff) is partly below it and its centre moves."""
    if fr.photo or fr.img is None:
        return
    sigma = diff_sigma(fr.img)
    if 0 < sigma < fr.sigma_px:
        use_levels(fr, {"background": fr.bg, "sigma": sigma, "peak": fr.peak}, params)
        fr.seg = fr.img
