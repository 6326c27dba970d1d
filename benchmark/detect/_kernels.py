"""The disk fit's per-pixel loops and a photo's running minima and maxima, compiled (numba).

Why: a fit evaluates its model some ten to thirty times, each time on a few thousand pixels for
up to seven parameter vectors at once (the batched Jacobian), and as numpy expressions that was
some forty passes over (7, n) temporaries per evaluation: most of a big photo's detection time.
The Python between those loops then cost as much as the loops (a tenth of a millisecond per
evaluation, some thirty evaluations per fit), so an evaluation is one call: :func:`residual_rows`,
and for the Jacobian :func:`jac_rows`.
These loops do the same arithmetic, operation by operation in the same order (no fused
multiply-adds, sums accumulated pixel by pixel as ``np.bincount`` does; minima and maxima are
exact in any order), so every number is the one the numpy expressions gave.  They are compiled
when this module is first imported (to numba's cache beside it, so later imports load them),
never in the middle of a timed frame; loading them costs a process some 0.8 s of CPU once
(numba's import and its compiler's start, measured on a busy two-core machine), which a single
``occbench detect`` pays and a run over many frames does not notice.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import types

# inputs are read-only views: a writable array converts to these
_I1 = types.Array(types.int64, 1, "A", readonly=True)
_B1 = types.Array(types.boolean, 1, "A", readonly=True)
_F1 = types.Array(types.float64, 1, "A", readonly=True)
_F2 = types.Array(types.float64, 2, "A", readonly=True)
_C1 = types.Array(types.float64, 1, "C", readonly=True)
_C2 = types.Array(types.float64, 2, "C", readonly=True)
_B, _I, _F = types.boolean, types.int64, types.float64
_OUT2 = types.float64[:, :]


@nb.njit(types.UniTuple(types.float64[:, ::1], 2)(_C1, _C1, _C1, _C1, _C1, _C1, _C1, _C1),
         cache=True, error_model="numpy")
def coverage(u0, v0, a, b, c, s, xs, ys):
    """(coverage, signed distance) (k, n) of pixels (xs, ys) for k ellipses (centre u0, v0,
    semi-axes a, b, cos c and sin s of the angle): see :func:`~benchmark.detect.diskfit.coverage_rows`.
    (Contiguous inputs, each output row written through its own view, and numpy's error model,
    IEEE infinities for a division by zero as numpy gives them and no check in the loop: it
    vectorises.)"""
    k, n = u0.shape[0], xs.shape[0]
    cov = np.empty((k, n))
    dist = np.empty((k, n))
    for j in range(k):
        uj, vj, aj, bj, cj, sj = u0[j], v0[j], a[j], b[j], c[j], s[j]
        aa, bb, ns = aj * aj, bj * bj, -sj
        cr, dr = cov[j], dist[j]
        for i in range(n):
            dx = xs[i] - uj
            dy = ys[i] - vj
            xr = cj * dx + sj * dy
            yr = ns * dx + cj * dy
            qa = xr / aj
            qb = yr / bj
            rho = math.sqrt(qa * qa + qb * qb) + 1e-12
            ga = xr / aa
            gb = yr / bb
            grad = math.sqrt(ga * ga + gb * gb) / rho + 1e-12
            d = (rho - 1.0) / grad
            x = 0.5 - d
            # np.clip(x, 0, 1), NaN kept
            x = 0.0 if x < 0.0 else x
            x = 1.0 if x > 1.0 else x
            cr[i] = x
            dr[i] = d
    return cov, dist


@nb.njit(types.UniTuple(types.float64[:, :], 3)(_F2, _I1, types.int64, _F1, _B1), cache=True,
         error_model="numpy")
def line_sums(cov, line, n_lines, v_unsat, unsat):
    """Per parameter vector and line, Σ v·c, Σ c_u·c and Σ c_u over the line's pixels in pixel
    order (``np.bincount``'s), c a pixel's coverage and c_u the same where it is not clipped."""
    k, n = cov.shape
    num = np.zeros((k, n_lines))
    den = np.zeros((k, n_lines))
    sc = np.zeros((k, n_lines))
    for j in range(k):
        for i in range(n):
            c = cov[j, i]
            cu = c if unsat[i] else 0.0
            ln = line[i]
            num[j, ln] += v_unsat[i] * c
            den[j, ln] += cu * c
            sc[j, ln] += cu
    return num, den, sc


@nb.njit(types.void(_F2, _F2, _F2, types.boolean, _I1, _F1, _B1, types.float64, _OUT2), cache=True,
         error_model="numpy")
def pixel_residuals(cov, g, base, with_base, line, v, unsat, satl, out):
    """``out[:, :n]``: each pixel's residual under its line's gain ``g`` (and ``base``): the value
    minus the prediction, or for a clipped pixel min(prediction − clip level, 0) (it is only
    known to be at least the clip level)."""
    k, n = cov.shape
    for j in range(k):
        for i in range(n):
            pred = g[j, line[i]] * cov[j, i]
            if with_base:
                pred = pred + base[j, line[i]]
            if unsat[i]:
                out[j, i] = v[i] - pred
            else:
                r = pred - satl
                out[j, i] = r if (r <= 0.0 or r != r) else 0.0


@nb.njit(types.UniTuple(types.float64[::1], 4)(_C2), cache=True, error_model="numpy")
def ellipse_rows(P):
    """(a, b, cos φ, sin φ) of each parameter vector (u, v, log a, log b, φ, ...) of P (k, ≥5),
    by the C library's exp, cos and sin as Python's math module calls them (the same numbers)."""
    k = P.shape[0]
    a, b, c, s = np.empty(k), np.empty(k), np.empty(k), np.empty(k)
    for j in range(k):
        a[j] = math.exp(P[j, 2])
        b[j] = math.exp(P[j, 3])
        c[j] = math.cos(P[j, 4])
        s[j] = math.sin(P[j, 4])
    return a, b, c, s


@nb.njit(inline="always")
def _max0(x, y):
    # np.maximum(x, y): NaN wins
    return x if (x > y or x != x) else y


@nb.njit(types.UniTuple(types.float64[:, ::1], 2)(_C2, _F2, _F2, _F2, _B1, _B, _B, _F1, _F1),
         cache=True, error_model="numpy")
def line_gains(P, num, den, sc, sat_line, has_sat, offsets, n1, sv):
    """Each line's gain (k, n_lines) and, with ``offsets``, base (else zeros) from the sums of
    :func:`line_sums`: g = Σ v·c / Σ c_u·c (clamped at 0); a line with clipped pixels takes the
    shared gain exp(P[:, 5]); with ``offsets`` each line's least squares of v ≈ g·c + b over its
    unclipped pixels.  The arithmetic of numpy's ``where`` expressions, element by element."""
    k, n_lines = num.shape
    if has_sat and P.shape[1] < 6:
        raise ValueError("a clipped blob's parameters end with its shared gain (log G)")
    g = np.zeros((k, n_lines))
    base = np.zeros((k, n_lines))
    for j in range(k):
        G = math.exp(P[j, 5]) if has_sat else 0.0
        for ln in range(n_lines):
            if not offsets:
                gl = num[j, ln] / _max0(den[j, ln], 1e-9) if den[j, ln] > 1e-9 else 0.0
            else:
                nd = n1[ln] * den[j, ln]
                det = nd - sc[j, ln] * sc[j, ln]
                if det > 1e-9 * _max0(nd, 1e-30):
                    gl = (n1[ln] * num[j, ln] - sc[j, ln] * sv[ln]) / det
                else:
                    gl = 0.0
            if has_sat and sat_line[ln]:
                gl = G
            gl = _max0(gl, 0.0)
            g[j, ln] = gl
            if offsets:
                base[j, ln] = (sv[ln] - gl * sc[j, ln]) / _max0(n1[ln], 1e-30) if n1[ln] > 0 else 0.0
    return g, base


_MODEL = (_I1, _I, _F1, _F1, _B1, _F, _B1, _B, _B, _F1, _F1, _F, _F)   # (see _DiskModel._arrays)


@nb.njit(types.float64[:, ::1](_C2, _F2, *_MODEL), cache=True, error_model="numpy")
def residual_rows(P, cov, line, n_lines, v, v_unsat, unsat, satl, sat_line, has_sat, offsets,
                  n1, sv, log_aspect, prior_w):
    """The disk model's residuals (k, n + 1) of the k parameter vectors of P given their
    coverages (k, n): :func:`line_sums`, :func:`line_gains` and :func:`pixel_residuals` in one
    pass, and last the weak prior on the axis ratio (see
    :meth:`benchmark.detect.diskfit._DiskModel.residuals`)."""
    k, n = cov.shape
    num, den, sc = line_sums(cov, line, n_lines, v_unsat, unsat)
    g, base = line_gains(P, num, den, sc, sat_line, has_sat, offsets, n1, sv)
    out = np.empty((k, n + 1))
    pixel_residuals(cov, g, base, offsets, line, v, unsat, satl, out)
    for j in range(k):
        want = log_aspect if abs(math.cos(P[j, 4])) >= abs(math.sin(P[j, 4])) else -log_aspect
        out[j, n] = prior_w * ((P[j, 3] - P[j, 2]) - want)
    return out


@nb.njit(types.float64[:, ::1](_C2, _I, _C1, _C1, _F, _C1, _C1, *_MODEL), cache=True,
         error_model="numpy")
def jac_rows(P, first, cov0, d0, reach, xs, ys, line, n_lines, v, v_unsat, unsat, satl, sat_line,
             has_sat, offsets, n1, sv, log_aspect, prior_w):
    """:func:`residual_rows` of ``P[first:]`` (P: the base vector, then one step of each
    parameter) where the base point's coverage ``cov0`` and signed distances ``d0`` (n,) are
    known: the steps' coverage is evaluated again only on the pixels within ``reach`` of the
    base point's edge (the others keep exactly 0 or 1), or on all pixels where that band holds
    most of them or a distance is not finite."""
    n = xs.shape[0]
    band = np.abs(d0) < reach
    Q = np.ascontiguousarray(P[first:])
    if band.sum() > 0.7 * n or not np.isfinite(d0).all():
        a, b, c, s = ellipse_rows(Q)
        cov = coverage(Q[:, 0].copy(), Q[:, 1].copy(), a, b, c, s, xs, ys)[0]
    else:
        bi = np.flatnonzero(band)
        S = np.ascontiguousarray(P[1:])
        a, b, c, s = ellipse_rows(S)
        cb = coverage(S[:, 0].copy(), S[:, 1].copy(), a, b, c, s, xs[bi], ys[bi])[0]
        cov = np.empty((Q.shape[0], n))
        for j in range(Q.shape[0]):
            cov[j, :] = cov0
        for j in range(S.shape[0]):
            for t in range(bi.shape[0]):
                cov[1 - first + j, bi[t]] = cb[j, t]
    return residual_rows(Q, cov, line, n_lines, v, v_unsat, unsat, satl, sat_line, has_sat,
                         offsets, n1, sv, log_aspect, prior_w)


# ------------------------------------------------------------- a photo's opening (opening.py)
_F32_2 = types.Array(types.float32, 2, "C", readonly=True)


@nb.njit(inline="always")
def _pick(x, y, take_min):
    # np.minimum / np.maximum: x where it wins, or where it is NaN
    if take_min:
        return x if (x < y or x != x) else y
    return x if (x > y or x != x) else y


@nb.njit(types.void(_F32_2, types.int64, types.boolean, types.float32[:, ::1]), cache=True)
def running_rows(a, k, take_min, out):
    """``out`` (n − k + 1, m): the smallest (``take_min``) or largest value of each k consecutive
    rows of ``a``.  van Herk / Gil–Werman, three comparisons a pixel whatever k: the window
    starting at row i of a block of k rows is the block's suffix from i and the next block's
    prefix to i + k − 1; the suffixes are written into ``out`` and the prefixes, one running
    row, taken into them (no (n, m) buffers)."""
    n, m = a.shape
    n_out = n - k + 1
    s = np.empty(m, np.float32)
    p = np.empty(m, np.float32)
    for lo in range(0, n_out, k):
        hi = min(lo + k, n)
        s[:] = a[hi - 1]
        if hi - 1 < n_out:
            out[hi - 1] = s
        for i in range(hi - 2, lo - 1, -1):
            for j in range(m):
                s[j] = _pick(s[j], a[i, j], take_min)
            if i < n_out:
                out[i] = s
        for t in range(1, min(k, n_out - lo)):
            r = lo + k - 1 + t
            if t == 1:
                p[:] = a[r]
            else:
                for j in range(m):
                    p[j] = _pick(p[j], a[r, j], take_min)
            for j in range(m):
                out[lo + t, j] = _pick(out[lo + t, j], p[j], take_min)
