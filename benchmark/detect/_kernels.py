"""The disk fit's per-pixel loops, compiled (numba).

Why: a fit evaluates its model some ten to thirty times, each time on a few thousand pixels for
up to seven parameter vectors at once (the batched Jacobian), and as numpy expressions that was
some forty passes over (7, n) temporaries per evaluation: most of a big photo's detection time.
These loops do the same arithmetic, operation by operation in the same order (no fused
multiply-adds, sums accumulated pixel by pixel as ``np.bincount`` does), so every number is the
one the numpy expressions gave.  They are compiled when this module is first imported (to
numba's cache beside it, so later imports load them), never in the middle of a timed frame.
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
_OUT2 = types.float64[:, :]


@nb.njit(types.UniTuple(types.float64[:, :], 2)(_F1, _F1, _F1, _F1, _F1, _F1, _F1, _F1), cache=True)
def coverage(u0, v0, a, b, c, s, xs, ys):
    """(coverage, signed distance) (k, n) of pixels (xs, ys) for k ellipses (centre u0, v0,
    semi-axes a, b, cos c and sin s of the angle): see :func:`~benchmark.detect.diskfit.coverage_rows`."""
    k, n = u0.shape[0], xs.shape[0]
    cov = np.empty((k, n))
    dist = np.empty((k, n))
    for j in range(k):
        aa, bb = a[j] * a[j], b[j] * b[j]
        for i in range(n):
            dx, dy = xs[i] - u0[j], ys[i] - v0[j]
            xr = c[j] * dx + s[j] * dy
            yr = -s[j] * dx + c[j] * dy
            qa, qb = xr / a[j], yr / b[j]
            rho = math.sqrt(qa * qa + qb * qb) + 1e-12
            ga, gb = xr / aa, yr / bb
            grad = math.sqrt(ga * ga + gb * gb) / rho + 1e-12
            d = (rho - 1.0) / grad
            x = 0.5 - d
            # np.clip(x, 0, 1), NaN kept
            cov[j, i] = x if x != x else min(max(x, 0.0), 1.0)
            dist[j, i] = d
    return cov, dist


@nb.njit(types.UniTuple(types.float64[:, :], 3)(_F2, _I1, types.int64, _F1, _B1), cache=True)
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


@nb.njit(types.void(_F2, _F2, _F2, types.boolean, _I1, _F1, _B1, types.float64, _OUT2), cache=True)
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
