"""Luxapose-style angle of arrival (Kuo et al., MobiCom 2014): ranges, then Procrustes.

The LED i lies at an unknown range ``d_i`` along its unit bearing ``b_i`` (camera frame), so the
camera-frame LED points are ``P_i = d_i b_i``.  The ranges are fitted, by Levenberg–Marquardt
(scipy, analytic Jacobian), to the known LED-to-LED distances:

    min_d Σ_{i<j} (|d_i b_i − d_j b_j| − |L_i − L_j|)²

Then the rigid motion mapping the camera-frame points onto the world points (Kabsch / orthogonal
Procrustes, proper rotation) gives ``R_wc`` and ``C = mean(L) − R_wc mean(P)``.

Initialisation: the ranges implied by each Lambda Twist P3P root of the three LEDs with the widest
bearings (a closed form), and the equal-range least-squares guess; the lowest cost wins.
Exactly 3 LEDs: the range equations *are* Grunert's P3P system; its roots are the P3P roots and the
shared rule (``solvers._common``: most upright) picks one.

Parameters: ``max_rms_px`` (bearing residual, as pixels at the mean focal length, above which the
frame fails), ``max_nfev``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.optimize import least_squares

from benchmark.core.records import Estimate, Observation
from solvers import _common as cm
from solvers.view_angle import best_triple


def _residual(d, b, i, j, D):
    P = d[:, None] * b
    return np.linalg.norm(P[i] - P[j], axis=1) - D


def _jacobian(d, b, i, j, D):
    P = d[:, None] * b
    diff = P[i] - P[j]
    nrm = np.maximum(np.linalg.norm(diff, axis=1), 1e-15)
    J = np.zeros((len(i), len(d)))
    k = np.arange(len(i))
    J[k, i] = (diff * b[i]).sum(1) / nrm
    J[k, j] = -(diff * b[j]).sum(1) / nrm
    return J


def procrustes(P: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, C) with L ≈ R P + C, R proper."""
    mp, ml = P.mean(0), L.mean(0)
    R = cm.kabsch(P - mp, L - ml)
    return R, ml - R @ mp


@dataclass
class AoaDistances:
    """Ranges along the bearings fitted to the LED-to-LED distances, then Procrustes (Luxapose)."""
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {"max_rms_px": (0.0, None), "max_nfev": (1, 1_000_000)}

    name: ClassVar[str] = "aoa_distances"
    description: ClassVar[str] = "Luxapose AoA: ranges fitted to LED-to-LED distances, then Procrustes"
    inputs: ClassVar[str] = "bearings"

    max_rms_px: float = 5.0
    max_nfev: int = 200

    def solve(self, obs: Observation) -> Estimate:
        try:
            prep = cm.prepare(obs, 3, solver=self.name)
        except cm.Degenerate as e:
            return cm.fail(str(e))
        b, X = prep.bearings, prep.X
        n = len(prep)
        i, j = np.triu_indices(n, 1)
        D = np.linalg.norm(X[i] - X[j], axis=1)
        if n == 3:
            cands = cm.three_led_candidates(b, X, cm.angle_tolerance(obs.camera, self.max_rms_px))
            k, rinfo = cm.choose_root(cands, X, dedupe_m=1e-4)
            if k is None:
                return cm.fail("no P3P root lies below the LEDs with every LED in front", prep, **rinfo)
            starts = [np.linalg.norm(X - cands[k][0], axis=1)]
        else:
            rinfo = {}
            tri = list(best_triple(b))
            starts = [np.linalg.norm(X - C, axis=1) for C, _ in cm.three_led_roots(b[tri], X[tri])
                      if C[2] < X[:, 2].min()]
            c2 = 2 - 2 * (b[i] * b[j]).sum(1)
            starts.append(np.full(n, np.sqrt(max((D ** 2 @ c2) / max(c2 @ c2, 1e-300), 1e-12))))
        best, nfev = None, 0
        for d0 in starts:
            r = least_squares(_residual, d0, jac=_jacobian, method="lm", args=(b, i, j, D),
                              xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=self.max_nfev)
            nfev += int(r.nfev)
            if np.all(r.x > 0) and (best is None or r.cost < best.cost):
                best = r
        if best is None:
            return cm.fail("no fit of the ranges is positive (LEDs behind the camera)", prep, **rinfo)
        d = best.x
        R, C = procrustes(d[:, None] * b, X)
        info = {"iterations": nfev, "starts": len(starts), "cost": float(2 * best.cost),
                "ranges_m": np.round(d, 9).tolist(), **rinfo}
        why = cm.check_pose(C, R, X, b, cm.angle_tolerance(obs.camera, self.max_rms_px))
        if why:
            return cm.fail(why, prep, **info)
        return cm.estimate(C, R, prep, **info)
