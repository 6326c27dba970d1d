"""Step 4 of :func:`benchmark.detect.detect`: the lit-disk model and its least-squares fit.

The model: an ellipse with anti-aliased edges (coverage ``clip(½ − d, 0, 1)``, d the signed
distance to the boundary) times a free gain **per line** (row or column across the stripes),
fitted to the background-subtracted pixels.  The per-line gains take whatever the modulation did
to each line, so the centre comes from the shape of the lit disk, not from the stripe-weighted
intensity; saturated pixels count only as "at least saturation".  With ``offsets`` each line is a
step (a gain and a base level of its own): a bright bulb's glow, striped like it, is the base, and
only the edge places the ellipse.

The forward-difference Jacobian evaluates all its perturbed parameter vectors in one batch, and
on the pixels near the ellipse's edge only (elsewhere a step leaves the coverage at exactly 0 or
1): the same numbers as scipy's ``2-point`` scheme, several times faster.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares, leastsq

from benchmark.detect import _kernels as _k
from benchmark.detect.params import DEFAULT_PARAMS

_EPS_2POINT = float(np.finfo(float).eps) ** 0.5


@dataclass
class DiskFit:
    u: float
    v: float
    a: float
    b: float
    phi: float
    gains: np.ndarray          # per line of the bbox (lines along ``axis``)
    chord: np.ndarray          # Σ coverage per line (pixels)
    cost: float                # normalised residual
    ok: bool


def coverage(p, xs, ys):
    """Fraction of each pixel (xs, ys) inside the ellipse p = (u0, v0, log a, log b, phi)."""
    return coverage_rows(np.asarray(p, dtype=float)[None, :], np.asarray(xs), np.asarray(ys))[0]


def coverage_rows(P, xs, ys, with_d: bool = False):
    """:func:`coverage` for each row of P (k, ≥5) at once: (k, N) (and the signed distances:
    ``d = (ρ − 1) / |∇ρ|``, ρ the pixel's elliptical radius, so ``clip(½ − d, 0, 1)``; the
    loop is :func:`benchmark.detect._kernels.coverage`)."""
    P = np.ascontiguousarray(P, dtype=float)
    a, b, c, s = _k.ellipse_rows(P)
    xs, ys = np.broadcast_arrays(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float))
    cov, d = _k.coverage(np.ascontiguousarray(P[:, 0]), np.ascontiguousarray(P[:, 1]), a, b, c, s,
                         np.ascontiguousarray(xs).ravel(), np.ascontiguousarray(ys).ravel())
    shape = (len(P),) + xs.shape          # (pixels given as an image: its shape)
    return (cov.reshape(shape), d.reshape(shape)) if with_d else cov.reshape(shape)


class _DiskModel:
    """The residuals of the disk model on a set of pixels, and their batched Jacobian.

    Parameters p = (u, v, log a, log b, phi[, log G]): G the one shared gain of the lines with
    saturated pixels (the LED's fully-on lines, which the unsaturated rim pixels of every such
    line pin down together); each other line's gain (and base, with ``offsets``) is solved for in
    closed form.  Values are scaled by the brightest pixel."""

    def __init__(self, I, sat, sat_level, axis, aspect, band_mask, offsets):
        h, w = I.shape
        self.w, self.h_img = w, h
        if band_mask is None:
            ys, xs = np.mgrid[0:h, 0:w]
            ys, xs = ys.ravel().astype(float), xs.ravel().astype(float)
            vals, sats = I.ravel().astype(float), sat.ravel()
        else:
            ys, xs = np.nonzero(band_mask)
            ys, xs = ys.astype(float), xs.astype(float)
            vals, sats = I[band_mask].astype(float), sat[band_mask]
        self.xs, self.ys = np.ascontiguousarray(xs), np.ascontiguousarray(ys)
        self.line = line = (ys if axis == 0 else xs).astype(np.int64)
        self.n_lines = n_lines = h if axis == 0 else w
        self.unsat = ~sats
        peak = float(np.max(vals)) if vals.size else 1.0
        self.scale = max(peak, 1e-30)
        self.v = vals / self.scale
        self.satl = sat_level / self.scale
        self.log_aspect = math.log(aspect)
        self.prior_w = 0.05
        self.sat_line = np.bincount(line, weights=sats.astype(float), minlength=n_lines) > 0
        self.has_sat = bool(self.sat_line.any()) and np.isfinite(self.satl)
        self.n_pix = len(vals)
        self.v_unsat = np.where(self.unsat, self.v, 0.0)
        self.any_sat = bool(sats.any())
        self.offsets = offsets
        self.n1 = self.sv = np.zeros(0)
        if offsets:
            self.n1 = np.bincount(line, weights=self.unsat.astype(float), minlength=n_lines)
            self.sv = np.bincount(line, weights=self.v_unsat, minlength=n_lines)
        self.last = {}                 # the coverage of the last single evaluation (for jac)
        self.last_jac: tuple = (None, None)

    def _gains(self, P, num, den, sc):
        """Each line's gain (k, n_lines) and, with ``offsets``, base (else None), from the sums
        of :func:`~benchmark.detect._kernels.line_sums` (:func:`~benchmark.detect._kernels.line_gains`)."""
        g, b = _k.line_gains(np.ascontiguousarray(P, dtype=float), num, den, sc, self.sat_line,
                             self.has_sat, self.offsets, self.n1, self.sv)
        return g, (b if self.offsets else None)

    def residuals(self, P, cov):
        """Residuals of k parameter vectors (rows of P) given their coverages: (k, n_pix + 1),
        each row equal to what one vector alone gives (the same elementwise operations, the same
        sums): each pixel's under its line's gain, and last a weak prior for nearly degenerate
        blobs, the axis ratio of a fronto-parallel disk (fy/fx)
        (:func:`~benchmark.detect._kernels.residual_rows`)."""
        return _k.residual_rows(np.ascontiguousarray(P, dtype=float), np.ascontiguousarray(cov),
                                *self._arrays())

    def _arrays(self) -> tuple:
        """What the compiled residuals (:func:`~benchmark.detect._kernels.residual_rows`) take of
        the model, after the parameters and coverages."""
        return (self.line, self.n_lines, self.v, self.v_unsat, self.unsat, self.satl, self.sat_line,
                self.has_sat, self.offsets, self.n1, self.sv, self.log_aspect, self.prior_w)

    def resid(self, p):
        P = np.asarray(p, dtype=float)[None, :]
        hit = self.last.get(P.tobytes())
        if hit is not None:          # (leastsq checks the start point before MINPACK starts there)
            return hit[2].copy()
        cov, d = coverage_rows(P, self.xs, self.ys, with_d=True)
        r = self.residuals(P, cov)[0]
        self.last.clear()
        self.last[P.tobytes()] = (cov, d, r.copy())
        return r

    def jac(self, p):
        # forward differences with the steps of scipy's '2-point' scheme at diff_step=1e-4, all
        # perturbed vectors evaluated in one batch
        p = np.asarray(p, dtype=float)
        if self.last_jac[0] == p.tobytes():      # (the start point: checked, then started from)
            return self.last_jac[1]
        sign = (p >= 0).astype(float) * 2 - 1
        h = 1e-4 * sign * np.abs(p)
        h = np.where((p + h) - p == 0, _EPS_2POINT * sign * np.maximum(1.0, np.abs(p)), h)
        P = np.repeat(p[None, :], len(p) + 1, axis=0)
        P[1 + np.arange(len(p)), np.arange(len(p))] += h
        # A step moves the ellipse's edge by far less than a pixel: the pixels well inside or
        # outside keep their coverage (exactly 1 or 0), and only a band around the edge needs
        # the model evaluated again; the rest is the base point's (the same numbers as the full
        # evaluation, at a fraction of its cost).
        # (least squares asks for the Jacobian where it has just had the residuals: those are
        # the base point's row, kept from then)
        hit = self.last.get(P[:1].tobytes())
        if hit is None:
            (cov0, d0), R0 = coverage_rows(P[:1], self.xs, self.ys, with_d=True), None
        else:
            cov0, d0, R0 = hit
        first = 0 if R0 is None else 1         # the first row to evaluate
        reach = math.hypot(self.w, self.h_img) + math.hypot(p[0], p[1])
        shift = (abs(h[0]) + abs(h[1]) + reach * (abs(math.expm1(h[2])) + abs(math.expm1(h[3]))
                                                  + abs(h[4])))
        R = _k.jac_rows(P, first, np.ascontiguousarray(cov0[0]), np.ascontiguousarray(d0[0]),
                        1.5 + 4.0 * shift, self.xs, self.ys, *self._arrays())
        if R0 is None:
            R0, R = R[0], R[1:]
        dx = (p + h) - p
        J = ((R - R0) / dx[:, None]).T
        self.last_jac = (p.tobytes(), J)
        return J


def _solve(model: _DiskModel, init: tuple, batched: bool, tol: float):
    """Levenberg–Marquardt from ``init`` (u, v, a, b, phi): (parameters, residuals, converged)."""
    u, vv, a, b, phi = init
    p0 = [u, vv, math.log(max(a, 0.5)), math.log(max(b, 0.5)), phi]
    xs_ = [1, 1, 0.1, 0.1, 0.1]
    if model.has_sat:
        p0.append(math.log(1.5 * model.satl))
        xs_.append(0.1)
    p0 = np.array(p0, dtype=float)
    try:
        if not batched:       # the yardstick: scipy's own finite differences
            sol = least_squares(model.resid, p0, jac="2-point", method="lm", x_scale=np.array(xs_),
                                diff_step=1e-4, max_nfev=400, ftol=tol, xtol=tol)
            return sol.x, sol.fun, bool(sol.status >= 0)   # 0: budget spent; the sanity check decides
        # MINPACK's lmder as least_squares(method="lm") calls it, the same arguments, the same
        # steps, the same numbers, without its wrappers and its closing Jacobian (a fifth of a
        # photo's fits' time)
        x, _, info, _, ier = leastsq(model.resid, p0, Dfun=model.jac, full_output=True, ftol=tol,
                                     xtol=tol, gtol=1e-8, maxfev=400, factor=100.0,
                                     diag=1.0 / np.array(xs_))
        return x, info["fvec"], ier != 0
    except Exception:
        return p0, model.resid(p0), False


def _line_profile(I: np.ndarray, p: np.ndarray, axis: int, n_lines: int, scale: float):
    """(gains, chords) of every line of the bbox (also those outside the fitted band) under the
    fitted ellipse: the profile to decode, each line's level as its pixels show it, clipped ones
    included (a clipped line reads as bright as the clip allows, a line dipping below it reads
    lower; the decoder's harmonics absorb the clipping)."""
    h, w = I.shape
    ysf, xsf = np.mgrid[0:h, 0:w]
    covf = coverage(p[:5], xsf.ravel().astype(float), ysf.ravel().astype(float))
    linef = (ysf if axis == 0 else xsf).ravel()
    vf = I.ravel().astype(float) / scale
    num = np.bincount(linef, weights=vf * covf, minlength=n_lines)
    den = np.bincount(linef, weights=covf * covf, minlength=n_lines)
    chord = np.bincount(linef, weights=covf, minlength=n_lines)
    g = np.maximum(np.where(den > 1e-9, num / np.maximum(den, 1e-9), 0.0), 0.0) * scale
    return g, chord


def fit_disk(I: np.ndarray, sat: np.ndarray, sat_level: float, axis: int, init: tuple,
             aspect: float, band_mask: np.ndarray | None = None, batched: bool = True,
             offsets: bool = False, tol: float = 1e-7) -> DiskFit:
    """Fit the lit-disk model (ellipse × per-line gain) to a background-subtracted bbox image.

    ``axis`` 0: lines are rows (stripes across rows); 1: lines are columns.  ``init`` is
    (u, v, a, b, phi) in bbox pixels.  Returns bbox-local results.  ``batched``: the Jacobian's
    forward differences evaluated in one vectorised batch (else by scipy, one vector at a time;
    the same steps, the same result, several times slower).  ``offsets``: each line also has its
    own base level (the model is a step per line: the glow around a bright bulb, striped like the
    bulb, is the base, and only the disk's edge locates the ellipse); meant for a band of pixels
    around the edge, where a base is a fair model of the glow.  ``tol``: least squares' ``ftol``
    and ``xtol`` (a pass that only places the next one's band can stop early).
    """
    model = _DiskModel(I, sat, sat_level, axis, aspect, band_mask, offsets)
    p, r, ok = _solve(model, init, batched, tol)
    g, chord = _line_profile(I, p, axis, model.n_lines, model.scale)
    cost = float(np.sqrt(np.mean(r * r))) if r.size else float("inf")
    h, w = I.shape
    a, b = math.exp(p[2]), math.exp(p[3])
    good = (ok and np.all(np.isfinite(p)) and -2 < p[0] < w + 1 and -2 < p[1] < h + 1
            and a < 2 * max(h, w) and b < 2 * max(h, w))
    return DiskFit(float(p[0]), float(p[1]), a, b, float(p[4]), g, chord, cost, bool(good))


# ------------------------------------------------------------------------ shapes around the fit
def filled_hull(mask: np.ndarray) -> np.ndarray:
    """(uint8) the mask's convex hull, filled (stripes leave gaps inside a blob)."""
    # the hull of each line's two end pixels is the hull of them all (every vertex is one), at a
    # tenth of the cost for a big blob: the same vertices, in the same order
    m = mask.astype(bool)
    rows = np.flatnonzero(m.any(axis=1))
    left = m[rows].argmax(axis=1)
    right = m.shape[1] - 1 - m[rows, ::-1].argmax(axis=1)
    ends = np.stack([np.stack([left, rows], 1), np.stack([right, rows], 1)], 1).astype(np.int32)
    filled = np.zeros(mask.shape, np.uint8)
    cv2.fillConvexPoly(filled, cv2.convexHull(ends.reshape(-1, 1, 2)), 1)
    return filled


def ellipse_init(mask: np.ndarray) -> tuple:
    """(u, v, a, b, phi) from the second moments of the blob's filled convex hull."""
    filled = filled_hull(mask) | mask.astype(np.uint8)
    m = cv2.moments(filled, binaryImage=True)
    if m["m00"] <= 0:
        ys, xs = np.nonzero(mask)
        return float(xs.mean()), float(ys.mean()), 1.0, 1.0, 0.0
    u, v = m["m10"] / m["m00"], m["m01"] / m["m00"]
    c = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]
    ev, evec = np.linalg.eigh(c)
    ev = np.maximum(ev, 1 / 12)
    # moments of a uniform ellipse: variance = (semi-axis)² / 4 (+ pixel-size term)
    b_, a_ = 2 * np.sqrt(np.maximum(ev - 1 / 12, 1e-3) + 1 / 12)
    phi = math.atan2(evec[1, 1], evec[0, 1])
    return u, v, float(a_) + 0.5, float(b_) + 0.5, phi


def per_line(a: np.ndarray, axis: int) -> np.ndarray:
    """A per-line array shaped to broadcast over the bbox (lines are rows for axis 0)."""
    return a[:, None] if axis == 0 else a[None, :]


def disk_mask(I: np.ndarray, dil: np.ndarray, sat: np.ndarray, axis: int,
              level: float = DEFAULT_PARAMS.disk_level) -> np.ndarray:
    """The lit disk without its glow, to start the fit from.

    In a line that is not clipped, the pixels above ``level`` (``disk_level``) of the line's brightest: gamma
    lifts the glow to some 40 % of the rim's level, and the rim stays above 75 % of the core.
    Lines whose brightest stays under half the blob's (glow beyond the rim, dark stripes) have
    none.  In a clipped blob a line's glow can come close to its clipped disk, but the glow is
    not clipped: the clipped pixels, and those of the unclipped lines between clipped ones."""
    lm = np.where(dil, I, -np.inf).max(axis=1 - axis)
    top = float(lm.max()) if lm.size else 0.0
    disk = (I >= level * per_line(lm, axis)) & dil & per_line(lm >= 0.5 * top, axis)
    sat_line = sat.any(axis=1 - axis)
    # only a largely clipped disk (a quarter of it, say) is bright enough for glow near the clip
    if sat.sum() >= 0.25 * disk.sum() and sat_line.any():
        idx = np.nonzero(sat_line)[0]
        between = np.zeros_like(sat_line)
        between[idx[0]:idx[-1] + 1] = True
        disk = (disk & per_line(between & ~sat_line, axis)) | sat
    return disk


def edge_distance(shape: tuple[int, int], p: tuple) -> np.ndarray:
    """Signed distance (px, negative inside) of each bbox pixel from the ellipse p = (u, v, a, b,
    phi)'s boundary."""
    hh, ww = shape
    yy, xx = np.mgrid[0:hh, 0:ww]
    q = np.array([[p[0], p[1], math.log(max(p[2], 0.5)), math.log(max(p[3], 0.5)), p[4]]])
    _, d = coverage_rows(q, xx.ravel().astype(float), yy.ravel().astype(float), with_d=True)
    return d[0].reshape(shape)


def halo_profile(I: np.ndarray, sat: np.ndarray, fit: DiskFit, axis: int,
                 halo: tuple[float, float] = DEFAULT_PARAMS.halo) -> tuple[np.ndarray, np.ndarray]:
    """A clipped bulb's line profile from its glow: each line's mean over the unclipped pixels
    ``halo`` px outside the fitted edge (the glow is the bulb's light, striped like it, and far
    from clipping where the disk is clipped), weighted by their number."""
    d = edge_distance(I.shape, (fit.u, fit.v, fit.a, fit.b, fit.phi))
    ring = (d >= halo[0]) & (d <= halo[1]) & ~sat
    n = ring.sum(axis=1 - axis).astype(float)
    tot = np.where(ring, I, 0.0).sum(axis=1 - axis)
    return np.where(n > 0, tot / np.maximum(n, 1.0), 0.0), np.where(n >= 2, n, 0.0)


def line_weights(chord: np.ndarray) -> np.ndarray:
    """Decoding weight of each line: its chord length, dropping the disk's rim lines (chord below
    a third of the widest, where anti-aliasing, gamma and blooming distort the lit level)."""
    c = np.asarray(chord, dtype=float)
    top = float(c.max()) if c.size else 0.0
    return np.where((c >= 1.0) & (c >= top / 3.0), c, 0.0)


# ---------------------------------------------------------------- the fit's linear sensitivity
def fit_gradient(I: np.ndarray, sat: np.ndarray, sat_level: float, axis: int, fit: DiskFit,
                 aspect: float, band_mask: np.ndarray | None = None,
                 offsets: bool = False) -> np.ndarray:
    """d(u, v)/dI of a converged :func:`fit_disk` (2, h, w): how its centre moves per DN of each
    bbox pixel (0 outside the fitted pixels and on clipped ones).

    The implicit function theorem on the least-squares optimum, Gauss–Newton form: with J the
    model's Jacobian d r/d p at the fit and A = d r/d v (the residuals are affine in the pixel
    values v for fixed p: each line's gain, and base, is their least-squares fit, so A is the
    identity minus each line's projection onto its coverage, and base), dp/dv = −(JᵀJ)⁻¹ JᵀA.
    A is symmetric, so JᵀA = (AJ)ᵀ.  The second-order terms (the residuals times the model's
    curvature) are dropped: small where the model fits (tests/test_centroid_noise.py holds the
    result to a Monte Carlo over exposures)."""
    model = _DiskModel(I, sat, sat_level, axis, aspect, band_mask, offsets)
    p = [fit.u, fit.v, math.log(max(fit.a, 1e-9)), math.log(max(fit.b, 1e-9)), fit.phi]
    if model.has_sat:       # the clipped lines' shared gain: at its optimum, as the fit left it
        p.append(_saturated_gain(model, np.array(p)))
    p = np.asarray(p, dtype=float)
    model.resid(p)
    J = model.jac(p)[: model.n_pix]                      # (the prior's row does not see the pixels)
    cov = coverage_rows(p[None, :], model.xs, model.ys)[0]
    AJ = _project_out_lines(model, p, cov, J)
    H = J.T @ J
    G = -np.linalg.solve(H + 1e-12 * np.trace(H) * np.eye(len(p)), AJ.T)[:2] / model.scale
    out = np.zeros((2,) + I.shape)
    out[:, model.ys.astype(int), model.xs.astype(int)] = G
    return out


def _saturated_gain(model: _DiskModel, p5: np.ndarray) -> float:
    """log G of the clipped lines that minimises the residuals at ellipse ``p5`` (a 1-D search)."""
    from scipy.optimize import minimize_scalar
    f = lambda lg: float(np.sum(model.resid(np.r_[p5, lg]) ** 2))      # noqa: E731
    x0 = math.log(1.5 * model.satl)
    return float(minimize_scalar(f, bracket=(x0 - 0.5, x0 + 0.5)).x)


def _project_out_lines(model: _DiskModel, p: np.ndarray, cov: np.ndarray, W: np.ndarray) -> np.ndarray:
    """A W for the columns of W (n_pix, k): each unclipped line's least-squares part (its
    coverage, and base) taken out of the unclipped pixels, the clipped pixels zero; the lines of
    a clipped blob's shared gain keep their pixels (their gain is a parameter)."""
    unsat, line, n_lines = model.unsat, model.line, model.n_lines
    W = np.where(unsat[:, None], W, 0.0)
    cu = np.where(unsat, cov, 0.0)
    g, _ = model._gains(p[None, :], *_k.line_sums(cov[None, :], line, n_lines, model.v_unsat, unsat))
    free = (g[0] > 0) & ~(model.sat_line if model.has_sat else np.zeros(n_lines, bool))
    bases = [cu, unsat.astype(float)] if model.offsets else [cu]
    X = np.stack(bases, axis=-1)                                       # (n_pix, m)
    XtX = np.zeros((n_lines, len(bases), len(bases)))
    XtW = np.zeros((n_lines, len(bases), W.shape[1]))
    for a in range(len(bases)):
        for b in range(len(bases)):
            XtX[:, a, b] = np.bincount(line, weights=X[:, a] * X[:, b], minlength=n_lines)
        for k in range(W.shape[1]):
            XtW[:, a, k] = np.bincount(line, weights=X[:, a] * W[:, k], minlength=n_lines)
    ok = free & (np.abs(np.linalg.det(XtX)) > 1e-12)
    coef = np.zeros_like(XtW)
    coef[ok] = np.linalg.solve(XtX[ok], XtW[ok])
    out = W - np.einsum("nm,nmk->nk", X, coef[line])
    if model.offsets and model.has_sat:     # a clipped line's base is still its pixels' fit
        n1 = np.maximum(XtX[:, -1, -1], 1e-30)
        mean = np.where(model.sat_line[:, None], XtW[:, -1, :] / n1[:, None], 0.0)
        out -= np.where(unsat[:, None], mean[line], 0.0)
    return out
