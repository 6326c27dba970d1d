"""Pieces every built-in solver shares: input checks, pose checks, the 3-LED root rule, LM in pixels.

Input preparation (:func:`prepare`)
    Detections whose id is −1 or not on the LED map, or whose pixel is not finite, are dropped and
    listed in ``info['dropped']``; a solver that then has fewer LEDs than it needs fails with a
    reason that says so.  A blob cut by the frame edge (``Detections.truncated``) has a centroid
    biased towards the inside of the frame: by default (``truncated='spare'``) such blobs are
    dropped (and listed) when at least ``min_leds`` others remain, and used otherwise, so that a
    cut LED costs accuracy only where the frame would fail without it; ``'skip'`` always drops
    them, ``'keep'`` always uses them.  LEDs whose world points are collinear (or coincident) fail: the camera
    could then be anywhere on a circle about the line.

Pose checks (:func:`check_pose`)
    An estimate is returned only when it is physically possible and explains the bearings: the
    camera is below every LED it uses (the LEDs face down), every LED is in front of it, and the
    bearings' RMS angular residual is within the solver's tolerance.  "All LEDs behind the camera"
    (the projections of points with negative depth, which a pinhole maps to ordinary pixels) fails
    here: view angles cannot tell such a frame from a real one, but no proper rotation maps the
    bearings onto the LED directions.

The 3-LED ambiguity (:func:`three_led_candidates`, :func:`choose_root`)
    Three bearings to three known points have up to four poses (P3P; Lambda Twist via poselib), and
    every view-angle or distance formulation has the same zeros, plus their mirror images above the
    LED plane.  Every bearings-only built-in but ``va_ica_paper`` (the study's method alone, which
    returns whichever zero its ICA found) takes the same candidates (the P3P roots, plus the local
    minima of the reprojection error, which survive where noise turns a root near the danger
    cylinder complex) and applies the same rule:

    1. keep candidates that are finite, below the LEDs, with every LED in front, and inside the
       solver's search box when it has one (this removes the mirror images);
    2. if one remains, it is returned (``root_rule = 'unique'``);
    3. else, when the solver uses the IMU and ``obs.imu`` is present: the root whose gravity
       ``R_wcᵀ (0, 0, −1)`` is closest to the IMU's (``'imu-gravity'``);
    4. else the root whose optical axis is closest to the world's up (``'most-upright'``): a
       phone that sees ceiling LEDs is held looking up, and the false P3P roots are strongly
       tilted.  ``info['root_margin_deg']`` says how clear the choice was.

    ``info`` then carries ``roots`` (the number of candidates), ``root_rule``, ``root_candidates``
    (their positions) and ``root_chosen`` (the index).

Refinement in pixels (:func:`refine_pose_pixels`)
    Levenberg–Marquardt on the distorted-pixel reprojection error through the real camera model.
    With isotropic Gaussian centroid noise this is the maximum-likelihood pose; refining on
    undistorted normalised points (K = I) instead would weight x and y by 1/fx² and 1/fy² (the
    paper's camera has fx = 500, fy = 1000) and is not.  poselib's compiled LM does it (OpenCV's
    model is its ``FULL_OPENCV`` with k4..k6 = 0); :func:`refine_pose_pixels_numpy` (analytic
    Jacobian, :meth:`Camera.pose_jacobian`) takes over where poselib does not converge or the K is
    skewed.  The two reach the same minimum to 1e-8 m (``tests/test_solvers.py``).

Speed
    A solver's frame is a few dozen small-array steps, where numpy's per-call cost (about a
    microsecond) is the time: the hot paths here avoid calls that do not pay for themselves at
    n ≤ 100 (``python -m benchmarks solvers`` measures them).
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Sequence

import numpy as np
import poselib

from benchmark.core.camera import Camera, world_to_camera
from benchmark.core.frames import ImuPrior, rotvec_to_matrix
from benchmark.core.records import Estimate, Observation
from benchmark.core.seeds import rng
from solvers import _kernels

#: second / first singular value of the centred LED points below which they count as collinear
MIN_SPREAD = 1e-2


def require_positive(solver: Any, *keys: str) -> None:
    """A solver's options that must be positive: one-line SolverError naming the first that is not."""
    from benchmark.core.exceptions import SolverError

    for key in keys:
        if not getattr(solver, key) > 0:
            raise SolverError(f"{solver.name}: {key} must be positive, got {getattr(solver, key)!r}")


class Degenerate(Exception):
    """The input cannot determine the pose; ``str()`` is the reason."""


@dataclass(frozen=True, eq=False)
class Prepared:
    """The usable detections of one frame, in the solvers' terms.

    ``xn`` and ``bearings`` are computed when first asked for: the pixel-space solvers never need
    them for most frames, and a frame is a few tens of microseconds of work in all."""

    ids: np.ndarray          # (n,) LED ids
    uv: np.ndarray           # (n, 2) distorted pixels
    X: np.ndarray            # (n, 3) LED world positions
    index: np.ndarray        # (n,) row of each in obs.detections
    camera: Camera
    info: dict = field(default_factory=dict)   # 'dropped', 'duplicate_ids'
    xn_known: np.ndarray | None = None         # xn, where prepare had to compute it anyway

    def __len__(self) -> int:
        return len(self.ids)

    @cached_property
    def xn(self) -> np.ndarray:
        """(n, 2) undistorted normalised image points (K = I)."""
        return self.camera.undistort_normalized(self.uv) if self.xn_known is None else self.xn_known

    @cached_property
    def bearings(self) -> np.ndarray:
        """(n, 3) unit bearings, camera frame."""
        b = np.ones((len(self), 3))
        b[:, :2] = self.xn
        b /= np.sqrt((b * b).sum(1))[:, None]
        return b

    def take(self, k: np.ndarray) -> "Prepared":
        xn = self.__dict__.get("xn", self.xn_known)
        return Prepared(self.ids[k], self.uv[k], self.X[k], self.index[k], self.camera, dict(self.info),
                        None if xn is None else xn[k])


TRUNCATED = ("spare", "skip", "keep")


def prepare(obs: Observation, min_leds: int, *, solver: str, check_collinear: bool = True,
            truncated: str = "spare") -> Prepared:
    """Usable detections of ``obs`` (see the module docstring); raises :class:`Degenerate`."""
    det = obs.detections
    cut = None if det.truncated is None else np.asarray(det.truncated, dtype=bool)
    if cut is None or truncated == "keep" or not cut.any():
        return _prepare(obs, det, min_leds, solver, check_collinear)
    if truncated not in TRUNCATED:
        raise ValueError(f"truncated: {truncated!r} is not one of {', '.join(TRUNCATED)}")
    keep = np.nonzero(~cut)[0]
    try:
        prep = _prepare(obs, det.take(keep), min_leds, solver, check_collinear)
    except Degenerate as exc:
        if truncated == "skip":
            raise Degenerate(f"{exc}; {int(cut.sum())} cut by the frame edge skipped") from None
        return _prepare(obs, det, min_leds, solver, check_collinear)
    info = dict(prep.info)
    info["dropped"] = {**info.get("dropped", {}),
                       "cut by the frame edge": np.asarray(det.led_id)[cut].astype(int).tolist()}
    return Prepared(prep.ids, prep.uv, prep.X, keep[prep.index], prep.camera, info, prep.xn_known)


def _prepare(obs: Observation, det, min_leds: int, solver: str, check_collinear: bool) -> Prepared:
    """:func:`prepare` on the detections ``det`` (those of ``obs``, or some of them)."""
    n0 = len(det)
    if n0 == 0:
        raise Degenerate("no LEDs detected")
    cam = obs.camera
    ids = np.asarray(det.led_id, dtype=np.int64)
    X, uv, all_good = _kernels.gather(ids, np.asarray(det.u, dtype=float), np.asarray(det.v, dtype=float),
                                      obs.leds.row_of_id, np.asarray(obs.leds.positions, dtype=float))
    dropped: dict[str, list[int]] = {}
    xn = None
    if all_good and cam._lens is None:
        idx = np.arange(n0)     # the common case, kept cheap: every detection usable, no lens to invert
    else:
        unknown = (ids < 0) | ~np.isfinite(X).all(1)
        keep = ~unknown & np.isfinite(uv).all(1)
        if unknown.any():
            dropped["id not on the LED map"] = ids[unknown].tolist()
        if (~keep & ~unknown).any():
            dropped["pixel not finite"] = ids[~keep & ~unknown].tolist()
        xn = np.full((n0, 2), np.nan)
        if keep.any():
            xn[keep] = cam.undistort_normalized(uv[keep])
            # Newton must have converged onto the lens model's invertible zone
            back = cam.distort(xn[keep])
            err = np.hypot(*(back - cam.to_normalized_distorted(uv[keep])).T)
            r2 = (xn[keep] ** 2).sum(1)
            lost = ~np.isfinite(err) | (err > 1e-9) | (r2 >= cam._valid_radius2)
            if lost.any():
                kk = np.nonzero(keep)[0][lost]
                dropped["pixel outside the lens model's invertible zone"] = ids[kk].tolist()
                keep[kk] = False
        idx = np.nonzero(keep)[0]
        ids, uv, xn, X = ids[idx], uv[idx], xn[idx], X[idx]
    info: dict[str, Any] = {}
    if dropped:
        info["dropped"] = dropped
    n = len(idx)
    if len(set(ids.tolist())) < n:
        uniq, counts = np.unique(ids, return_counts=True)
        info["duplicate_ids"] = uniq[counts > 1].tolist()
    if n < min_leds:
        why = "; ".join(f"{k}: {v}" for k, v in dropped.items())
        raise Degenerate(f"{n} usable LED{'s' if n != 1 else ''} of {n0} detected; {solver} needs "
                         f"at least {min_leds}" + (f" (dropped — {why})" if why else ""))
    if check_collinear and n >= 2:
        collinear_reason(X)
    return Prepared(ids, uv, X, idx, cam, info, xn)


def collinear_reason(X: np.ndarray) -> None:
    """Raise :class:`Degenerate` when the points are coincident or on one line."""
    c = X - X.sum(0) / len(X)
    # singular values of the centred points from their 3×3 scatter
    s = [math.sqrt(max(v, 0.0)) for v in sym3_eigenvalues(c.T @ c)]
    if s[0] < 1e-9:
        raise Degenerate("the LEDs' world positions coincide")
    if s[1] / s[0] < MIN_SPREAD:
        raise Degenerate(f"the {len(X)} LEDs are collinear (spread ratio {s[1] / s[0]:.1e} "
                         f"< {MIN_SPREAD:g}): the camera could be anywhere on a circle about their line")


def sym3_eigenvalues(M: np.ndarray) -> tuple[float, float, float]:
    """Eigenvalues of a symmetric 3×3 matrix, largest first, in closed form (Smith 1961):
    in plain floats, a tenth of the time ``np.linalg.eigvalsh`` takes for one small matrix."""
    (a, b, c), (_, d, e), (_, _, f) = M.tolist()
    q = (a + d + f) / 3.0
    p1 = b * b + c * c + e * e
    p2 = (a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * p1
    if p2 <= 1e-300:
        return q, q, q
    p = math.sqrt(p2 / 6.0)
    # det((M − q I) / p) / 2, clipped against rounding
    A, D, F = (a - q) / p, (d - q) / p, (f - q) / p
    B, Cc, E = b / p, c / p, e / p
    r = (A * (D * F - E * E) - B * (B * F - E * Cc) + Cc * (B * E - D * Cc)) / 2.0
    phi = math.acos(min(1.0, max(-1.0, r))) / 3.0
    l0 = q + 2.0 * p * math.cos(phi)
    l2 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return l0, 3.0 * q - l0 - l2, l2


def fail(reason: str, prep: Prepared | None = None, **info: Any) -> Estimate:
    extra = dict(prep.info) if prep is not None else {}
    return Estimate.fail(reason, **extra, **info)


# ------------------------------------------------------------------------------------ rotations
def kabsch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The proper rotation R minimising Σ |B_i − R A_i|² (rows are vectors)."""
    M = B.T @ A
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def rotation_from_position(C: np.ndarray, bearings: np.ndarray, X: np.ndarray) -> np.ndarray:
    """R_wc that best maps the camera-frame bearings onto the world directions from C to the LEDs."""
    W = X - C
    W = W / np.linalg.norm(W, axis=1, keepdims=True)
    return kabsch(bearings, W)


def bearing_rms(C: np.ndarray, R_wc: np.ndarray, bearings: np.ndarray, X: np.ndarray) -> float:
    """RMS angle (rad) between the measured bearings and those the pose predicts."""
    P = (X - C) @ R_wc
    d = P / np.sqrt((P * P).sum(1))[:, None] - bearings
    # the chord between two unit vectors is 2 sin(θ/2): exact to rounding at every angle but π
    ang = 2.0 * np.arcsin(np.minimum(np.sqrt((d * d).sum(1)) * 0.5, 1.0))
    return math.sqrt(float((ang * ang).sum()) / len(ang))


def angle_tolerance(camera: Camera, max_rms_px: float) -> float:
    """A pixel tolerance as an angle: divided by the geometric-mean focal length."""
    return float(max_rms_px / np.sqrt(camera.fx * camera.fy))


def check_pose(C: np.ndarray, R_wc: np.ndarray | None, X: np.ndarray, bearings: np.ndarray | None = None,
               tol_rad: float | None = None) -> str | None:
    """The reason the pose is impossible or does not explain the bearings (when ``tol_rad`` is
    given), or None when it is fine."""
    C = np.asarray(C, dtype=float)
    if C.shape != (3,) or not math.isfinite(float(C.sum())):
        return "the estimate is not a finite position"
    zmin = float(X[:, 2].min())
    if not C[2] < zmin:
        return (f"the estimate ({C[2]:.3f} m) is not below the LEDs ({zmin:.3f} m); LEDs face down, "
                "so no camera there sees them")
    if R_wc is None:
        return None
    if not math.isfinite(float(R_wc.sum())):
        return "the rotation is not finite"
    depth = (X - C) @ R_wc[:, 2]
    if depth.min() <= 0:
        return (f"{int(np.sum(depth <= 0))} of {len(X)} LEDs would be behind the camera: "
                "no proper rotation maps the bearings onto the LED directions")
    if tol_rad is not None:
        rms = bearing_rms(C, R_wc, bearings, X)
        if rms > tol_rad:
            return (f"the bearings' RMS residual {np.degrees(rms):.3g} deg exceeds the tolerance "
                    f"{np.degrees(tol_rad):.3g} deg (inconsistent input: mislabelled LEDs, LEDs behind "
                    "the camera, or a wrong root)")
    return None


# ------------------------------------------------------------------------------- 3 LEDs: roots
def three_led_roots(bearings: np.ndarray, X: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """All P3P poses (C, R_wc) of three bearings to three world points (Lambda Twist, poselib)."""
    m = X.mean(0)
    out = []
    for p in poselib.p3p(np.ascontiguousarray(bearings[:3]), np.ascontiguousarray(X[:3] - m)):
        C, R = from_poselib(p, m)
        if np.all(np.isfinite(C)) and np.all(np.isfinite(R)):
            out.append((C, R))
    return out


def three_led_candidates(bearings: np.ndarray, X: np.ndarray, tol_rad: float,
                         extra: Sequence[tuple[np.ndarray, np.ndarray]] = ()) -> list[tuple[np.ndarray, np.ndarray]]:
    """Candidate poses for exactly 3 LEDs: the P3P roots, ``extra``, and the local minima of the
    reprojection error (on the normalised image plane) reached by LM from points below the LEDs.
    With noise, a root near the danger cylinder can turn complex and vanish from P3P; the cost then
    still has a minimum there.  Minima whose bearing residual exceeds ``tol_rad`` are left out.

    (The LM is poselib's: on 400 noisy frames on the danger cylinder it found the same minima as
    LM on the view-angle cost did, median best candidate 144 mm from the truth against P3P's 463 mm,
    in a tenth of the time.)"""
    cands = three_led_roots(bearings, X) + list(extra)
    m = X.sum(0) / len(X)
    xn = np.ascontiguousarray(bearings[:, :2] / bearings[:, 2:])
    zmin = float(X[:, 2].min())
    for depth in (0.5, 1.5, 3.0):
        C0 = np.array([m[0], m[1], zmin - depth])
        pose = to_poselib(rotation_from_position(C0, bearings, X), C0, m)
        out, _ = poselib.refine_absolute_pose(xn, X - m, pose, _NORMALISED, {**POSELIB_LM, "max_iterations": 50})
        C, R = from_poselib(out, m)
        if math.isfinite(float(C.sum() + R.sum())) and C[2] < zmin and bearing_rms(C, R, bearings, X) <= tol_rad:
            cands.append((C, R))
    return cands


def in_box(C: np.ndarray, box: np.ndarray | None, tol: float = 1e-9) -> bool:
    return box is None or bool(np.all(C >= box[:, 0] - tol) and np.all(C <= box[:, 1] + tol))


def choose_root(cands: Sequence[tuple[np.ndarray, np.ndarray]], X: np.ndarray, *,
                imu: ImuPrior | None = None, box: np.ndarray | None = None,
                dedupe_m: float = 1e-6) -> tuple[int | None, dict]:
    """The 3-LED rule of the module docstring.  Returns (index into cands or None, info)."""
    zmin = float(np.min(X[:, 2]))
    valid: list[int] = []
    for k, (C, R) in enumerate(cands):
        if not (np.all(np.isfinite(C)) and C[2] < zmin and in_box(C, box)):
            continue
        if R is not None and np.any(world_to_camera(X, R, C)[:, 2] <= 0):
            continue
        if any(np.linalg.norm(C - cands[j][0]) < dedupe_m for j in valid):
            continue
        valid.append(k)
    info: dict[str, Any] = {"roots": len(valid),
                            "root_candidates": [np.round(cands[k][0], 6).tolist() for k in valid]}
    if not valid:
        info["root_rule"] = "none"
        return None, info
    if len(valid) == 1:
        info.update(root_rule="unique", root_chosen=0)
        return valid[0], info
    if imu is not None:
        g = np.asarray(imu.gravity_c, dtype=float)
        g = g / np.linalg.norm(g)
        score = np.array([np.degrees(np.arccos(np.clip(cands[k][1].T @ np.array([0, 0, -1.0]) @ g, -1, 1)))
                          for k in valid])
        info["root_rule"] = "imu-gravity"
        info["root_gravity_error_deg"] = np.round(score, 3).tolist()
    else:
        score = np.array([np.degrees(np.arccos(np.clip(cands[k][1][2, 2], -1, 1))) for k in valid])
        info["root_rule"] = "most-upright"
        info["root_tilt_deg"] = np.round(score, 3).tolist()
    order = np.argsort(score)
    info["root_chosen"] = int(order[0])
    info["root_margin_deg"] = float(score[order[1]] - score[order[0]])
    return valid[int(order[0])], info


# ------------------------------------------------------------------------------ pixel-space LM
def reprojection_errors(camera: Camera, X: np.ndarray, uv: np.ndarray, R_wc: np.ndarray,
                        C: np.ndarray) -> np.ndarray:
    """Each point's reprojection error (px) at the pose (R_wc, C); infinite behind the camera."""
    return _kernels.reprojection_errors(X, uv, np.asarray(R_wc, dtype=float), np.asarray(C, dtype=float),
                                        np.asarray(camera.K, dtype=float), camera.dist5)


def rms(err: np.ndarray) -> float:
    """The RMS of a few values (plain floats: for a handful, numpy's calls cost more than the sums)."""
    e = err.tolist()
    return math.sqrt(sum(x * x for x in e) / len(e)) if e else float("nan")


_POSELIB_CAMERAS: "weakref.WeakKeyDictionary[Camera, poselib.Camera | None]" = weakref.WeakKeyDictionary()


def poselib_camera(camera: Camera) -> "poselib.Camera | None":
    """OpenCV's model as poselib's FULL_OPENCV (k4..k6 = 0); None for a skewed K, which it lacks."""
    if camera not in _POSELIB_CAMERAS:
        K, d = camera.K, camera.dist5
        _POSELIB_CAMERAS[camera] = None if K[0, 1] != 0 else poselib.Camera(
            "FULL_OPENCV", [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d, 0.0, 0.0, 0.0], camera.width, camera.height)
    return _POSELIB_CAMERAS[camera]


def refine_pose_pixels(camera: Camera, X: np.ndarray, uv: np.ndarray, R_wc: np.ndarray, C: np.ndarray,
                       max_iter: int = 50) -> tuple[np.ndarray, np.ndarray, float, int]:
    """LM on the distorted-pixel reprojection error.  Returns (R_wc, C, rms_px, iterations).

    poselib's compiled LM (about 10 µs) minimises the same cost as :func:`refine_pose_pixels_numpy`
    (the same minimum to 1e-8 m, ``tests/test_solvers.py``); where it stops without converging (a
    poor start, where its damping gives up sooner) or the camera is skewed, the numpy LM runs from
    the same start instead."""
    pc = poselib_camera(camera)
    if pc is not None and len(X) >= 3:
        m = X.mean(0)
        out, info = poselib.refine_absolute_pose(np.ascontiguousarray(uv, dtype=float), X - m, to_poselib(R_wc, C, m),
                                                 pc, {**POSELIB_LM, "max_iterations": int(max_iter)})
        if info["iterations"] < max_iter and math.isfinite(info["cost"]):
            Cn, R = from_poselib(out, m)
            err = reprojection_errors(camera, X, uv, R, Cn)
            if math.isfinite(err.max()):
                return R, Cn, rms(err), int(info["iterations"])
    return refine_pose_pixels_numpy(camera, X, uv, R_wc, C, max_iter)


#: squared loss (poselib defaults to Cauchy) and tolerances that stop where the numpy LM does
POSELIB_LM = {"loss_type": "TRIVIAL", "gradient_tol": 1e-12, "step_tol": 1e-12}
#: the normalised image plane as a poselib camera (K = I)
_NORMALISED = poselib.Camera("PINHOLE", [1.0, 1.0, 0.0, 0.0], 2, 2)


def to_poselib(R_wc: np.ndarray, C: np.ndarray, m: np.ndarray) -> "poselib.CameraPose":
    """The pose (R_wc, C) as poselib's (R_cw, t), for world points given relative to ``m``."""
    pose = poselib.CameraPose()
    pose.R = np.asarray(R_wc, dtype=float).T
    pose.t = -pose.R @ (np.asarray(C, dtype=float) - m)
    return pose


def from_poselib(pose: "poselib.CameraPose", m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(C, R_wc) of a poselib pose found for world points given relative to ``m``."""
    return np.asarray(pose.center()) + m, np.asarray(pose.R).T


def refine_pose_pixels_numpy(camera: Camera, X: np.ndarray, uv: np.ndarray, R_wc: np.ndarray, C: np.ndarray,
                             max_iter: int = 50, whiten: np.ndarray | None = None
                             ) -> tuple[np.ndarray, np.ndarray, float, int]:
    """LM on the distorted-pixel reprojection error in numpy, with :meth:`Camera.pose_jacobian`.

    ``whiten`` (N, 2, 2): per point, a matrix L with Lᵀ L the inverse covariance of its pixel
    error; the cost is then Σ |L (proj − uv)|², the maximum-likelihood one for Gaussian errors of
    those covariances (and the returned RMS is in those units)."""
    R = np.asarray(R_wc, dtype=float).copy()
    C = np.asarray(C, dtype=float).copy()
    Lw = None if whiten is None else np.asarray(whiten, dtype=float)

    def residual(R, C):
        Xc = world_to_camera(X, R, C)
        if np.any(Xc[:, 2] <= 1e-9):
            return None
        r = camera.project_cam(Xc) - uv
        return (r if Lw is None else np.einsum("nij,nj->ni", Lw, r)).ravel()

    r = residual(R, C)
    if r is None:
        return R, C, float("inf"), 0
    cost = float(r @ r)
    lam = 1e-4
    it = 0
    for it in range(1, max_iter + 1):
        J = camera.pose_jacobian(X, R, C)
        J = (J if Lw is None else np.einsum("nij,njk->nik", Lw, J)).reshape(-1, 6)
        H = J.T @ J
        g = J.T @ r
        D = np.diag(np.maximum(np.diag(H), 1e-12))
        accepted = converged = False
        for _ in range(12):
            try:
                step = np.linalg.solve(H + lam * D, -g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            # decrease of |r|² that the linear model predicts; nothing left to gain: converged
            pred = -(2 * g @ step + step @ H @ step)
            if not pred > 1e-14 * cost + 1e-300:
                converged = True
                break
            Rn = R @ rotvec_to_matrix(step[:3])
            Cn = C + step[3:]
            rn = residual(Rn, Cn)
            if rn is not None and float(rn @ rn) < cost:
                R, C, r, cost = Rn, Cn, rn, float(rn @ rn)
                lam = max(lam * 0.1, 1e-12)
                accepted = True
                break
            lam *= 10
        if converged or not accepted or np.linalg.norm(step) < 1e-13:
            break
    # re-orthonormalise (products of many small rotations drift at the 1e-16 level)
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    return R, C, float(np.sqrt(cost / len(X))), it


def frame_rng(seed: int, solver: str, frame_id: Any) -> np.random.Generator:
    """The solver's random stream for one frame: hashed from (seed, solver name, frame id)."""
    return rng(int(seed), "solver", solver, str(frame_id))


def estimate(C: np.ndarray, R_wc: np.ndarray | None, prep: Prepared, **info: Any) -> Estimate:
    return Estimate(np.asarray(C, dtype=float).copy(), None if R_wc is None else np.asarray(R_wc, float).copy(),
                    True, {"reason": "", "n_leds": len(prep), **prep.info, **info})
