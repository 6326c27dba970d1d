"""The centre of a fixture that is not a disk (``leds.shape``: a panel, a linear fixture, a ring),
without a shape model, robust to the rolling shutter's stripes.

The disk fit (:mod:`~benchmark.detect.diskfit`) models a blob as an ellipse times a free gain per
line; a rectangle or a ring is no ellipse, and the fit's centre is then off by pixels.  Here the
same idea is kept without the ellipse: each line across the stripes has one gain (the LED's mean
output over that line's exposure), so a pixel's value over its line's gain is the fraction of it
the fixture covers.  Per line: the gain is the mean of the line's pixels at or above
``disk_level`` of its brightest (its plateau; the outermost lines, which the fixture only
partly covers, take their inner neighbour's where that is higher), the line's coverage ``W`` is its
sum over its gain, and its centre along the line is its intensity-weighted mean, which no gain
changes.  Lines in a dark stripe (gain below :data:`DARK` of the brightest line's) say nothing; their
coverage and centre are interpolated from the lit lines either side.  The blob's centre is then the
coverage-weighted mean of the lines' positions and centres: the centroid of the fixture's image
(a ring's hole is in no line's coverage, and its centre is the hole's).  Its limits: where the
fixture's first or last lines fall in a dark stripe, its extent across the stripes is not seen,
and the centre moves by up to half a stripe's width (it averages out over the stripes' phase);
the partly covered pixels of the lines' ends count as their coverage, so blooming along a line
would bias it (not along the readout, which spills into other lines).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .diskfit import line_weights
from .measure import Measured, prepare_blob
from .params import DetectParams

DARK = 0.25        # a line below this fraction of the brightest line's gain is in a dark stripe


def line_centroid(I: np.ndarray, dil: np.ndarray, axis: int, level: float) -> tuple[float, float,
                                                                                     np.ndarray, np.ndarray]:
    """(u, v, gains, coverage) of a blob (crop pixels; gains and coverage per line, 0 where
    unknown) from its background-subtracted crop ``I`` over ``dil`` (see the module)."""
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
    cols = np.arange(A.shape[1], dtype=float)
    W_lit = s / g[lines]
    c_lit = (A[lines] * cols).sum(axis=1) / s
    idx = np.arange(first, last + 1)
    W = np.interp(idx, lines, W_lit)
    c = np.interp(idx, lines, c_lit)
    across = float((W * idx).sum() / W.sum())
    along = float((W * c).sum() / W.sum())
    cover = np.zeros(len(g))
    cover[idx] = W
    gains = np.where(lit, g, 0.0)
    return (along, across, gains, cover) if axis == 0 else (across, along, gains, cover)


def recentre(fr, crops, found: list[Measured], params: DetectParams) -> list[Measured]:
    """``found`` with each blob's centre from :func:`line_centroid` (and a striped blob's line
    profile from its gains, weighted by its lines' coverage) instead of the disk fit's: for
    fixtures that are not disks (``params.shape_model == 'any'``)."""
    out = []
    for c, m in zip(crops, found):
        b = prepare_blob(fr, c)
        u, v, gains, cover = line_centroid(b.I, c.dil, m.axis, params.disk_level)
        if not np.isfinite(u):
            out.append(m)
            continue
        prof = (gains, line_weights(cover)) if m.striped else (m.profile, m.weights)
        out.append(replace(m, u=u + c.x0, v=v + c.y0, profile=prof[0], weights=prof[1]))
    return out
