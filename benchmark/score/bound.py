"""The Cramér–Rao bound on the camera position, from each blob's measured centroid noise.

Everything here is a pure function of tables and arrays except :func:`frame_bound`, which reads a
dataset's truth.

The bound of a frame
--------------------
The LEDs it captured (detected with an id), seen from the true pose through the camera model
(distortion included); LED i's image point measured with Gaussian noise of covariance Σ_i (2×2,
pixels², independent between LEDs).  The Fisher information of the full 6-DoF pose (δθ, δC) is
``F = Σ_i J_iᵀ Σ_i⁻¹ J_i`` with J_i = d(u, v)/d(δθ, δC) (:meth:`Camera.pose_jacobian`, the
distortion Jacobian included); the rotation is a nuisance parameter: the position block of ``F⁻¹``
bounds the covariance of any unbiased position estimate, and ``crlb_rmse_3d_m = sqrt(trace)`` its
RMSE.  For other than Gaussian noise of the same covariances this is the covariance of the best
estimator that is linear in the centroids (Gauss–Markov), so every least-squares solver is bound
by it; an estimator that exploited heavy tails could in principle do better.

Σ_i comes from ``truth/centroid_noise.csv`` (:mod:`benchmark.detect.noise_table`: the frame exposed
again and again, each blob detected each time), which excludes each blob's deterministic bias
(the disk's image centroid is not the projection of its centre, the stripes pull it, the fixed
patterns shift it).  What that bias costs is reported beside the bound: ``bias_rmse_3d_m``, the
position error of the maximum-likelihood pose solved from the noise-free biased centroids
(projected centre + bias), started at the true pose.  A dataset without the table (rendered before
it existed) falls back to one σ per LED count from the detections' residuals against the projected
centres (:func:`centroid_sigma_by`), which includes the bias: ``sigma_source`` says which.

Over a set of frames the bound aggregates like an RMSE, ``sqrt(mean(trace))`` (:func:`aggregate_crlb`),
and ``efficiency = crlb_rmse_3d_m / rmse_3d_m``, both over the frames whose every used LED has a
measured noise (``n_bound_frames``; :func:`benchmark.evaluate.metrics`).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from benchmark.core.camera import Camera
from benchmark.core.frames import LedMap, Pose, matrix_from_quat

# Only a detection further than this from its projected centre can be a gross outlier (a wrong
# association, a merged blob); see centroid_sigma.
GROSS_OUTLIER_MIN_PX = 3.0
GROSS_OUTLIER_SIGMAS = 5.0
BOUND_COLUMNS = ["frame_id", "n_leds_bound", "sigma_px", "crlb_x_m", "crlb_y_m", "crlb_z_m",
                 "crlb_rmse_3d_m", "bias_rmse_3d_m", "sigma_source"]
#: what ``sigma_source`` says, in words
SIGMA_SOURCES = {"exposures": "each blob's 2x2 centroid covariance, measured by the render "
                              "(truth/centroid_noise.csv)",
                 "residuals": "one residual sigma per LED count (the dataset has no "
                              "truth/centroid_noise.csv; it includes each blob's bias)"}
#: solver inputs beyond the bearings that the bound assumes (solvers/__init__.py INPUTS)
CAMERA_ONLY_INPUTS = ("bearings",)
#: :func:`bound_note` of a row the bound applies to
BOUND_APPLIES = "applies"
#: up to this many LEDs a bearings solver picks among exactly consistent roots by a root rule
ROOT_RULE_MAX_LEDS = 3


def _require(df: pd.DataFrame, cols: Iterable[str], what: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ValueError(f"{what}: missing column(s) {', '.join(missing)}")


def _pose_parts(pose: Pose | tuple) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(pose, tuple):
        R, C = pose
    else:
        R, C = pose.R_wc, pose.C
    return np.asarray(R, dtype=float), np.asarray(C, dtype=float)


# ---------------------------------------------------------------------------- Fisher information
def fisher_information(camera: Camera, pose: Pose | tuple, led_positions: np.ndarray,
                       sigma_px: float | np.ndarray | None = None, *,
                       cov_px: np.ndarray | None = None) -> np.ndarray:
    """Fisher information (6, 6) of the pose (δθ, δC) from the LEDs' image points.

    The noise: ``sigma_px`` in pixels, a scalar, per axis (2,), per LED (N,) or (N, 2)
    (independent axes); or ``cov_px`` (N, 2, 2), each LED's covariance.
    ``pose``: a :class:`Pose` or an ``(R_wc, C)`` tuple.
    """
    R, C = _pose_parts(pose)
    X = np.asarray(led_positions, dtype=float).reshape(-1, 3)
    J = camera.pose_jacobian(X, R, C)                                   # (N, 2, 6)
    if cov_px is not None:
        W = np.linalg.inv(np.asarray(cov_px, dtype=float).reshape(len(X), 2, 2))
        return np.einsum("nia,nij,njb->ab", J, W, J)
    s = np.asarray(sigma_px, dtype=float)
    if s.ndim == 1 and s.size == len(X) and s.size != 2:
        s = s[:, None]
    w = np.broadcast_to(1.0 / s ** 2, (len(X), 2))                      # (N, 2)
    return np.einsum("nia,ni,nib->ab", J, w, J)


def covariances(sigma_u: np.ndarray, sigma_v: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """(N, 2, 2) covariances from ``truth/centroid_noise.csv``'s columns, exactly as the table
    states them: its reader (:func:`benchmark.detect.noise_table.read_table`) refuses σ ≤ 0 and
    |ρ| ≥ 1, and its writer never writes them, so nothing here moves a value."""
    su, sv = np.asarray(sigma_u, dtype=float), np.asarray(sigma_v, dtype=float)
    c = np.asarray(rho, dtype=float) * su * sv
    return np.stack([np.stack([su * su, c], -1), np.stack([c, sv * sv], -1)], -2)


def crlb_position_cov(camera: Camera, pose: Pose | tuple, led_positions: np.ndarray,
                      sigma_px: float | np.ndarray | None = None, *,
                      cov_px: np.ndarray | None = None) -> np.ndarray:
    """The Cramér–Rao bound (3, 3) on the covariance of the camera centre (world frame, m²).

    The position block of the inverse Fisher information of the full 6-DoF pose (rotation as a
    nuisance parameter).  The noise as in :func:`fisher_information`.  Every entry is ``inf``
    where the pose is not observable (fewer than 3 LEDs, or a degenerate layout such as 3 LEDs on
    a line); NaN where the noise is NaN; zero for σ = 0 (a perfect measurement).
    """
    X = np.asarray(led_positions, dtype=float).reshape(-1, 3)
    if cov_px is not None:
        s = np.asarray(cov_px, dtype=float).reshape(len(X), 2, 2)
        if np.any(np.isnan(s)):
            return np.full((3, 3), np.nan)
        if not np.all(np.isfinite(s)) or np.any(np.linalg.eigvalsh(0.5 * (s + s.swapaxes(1, 2))) <= 0):
            raise ValueError("cov_px must be finite and positive definite")
    else:
        s = np.asarray(sigma_px, dtype=float)
        if np.any(np.isnan(s)):
            return np.full((3, 3), np.nan)
        if np.any(s < 0) or np.any(np.isinf(s)):
            raise ValueError(f"sigma_px must be finite and non-negative (got {sigma_px!r})")
    if len(X) < 3:
        return np.full((3, 3), np.inf)
    scale = 1.0
    if cov_px is not None:
        F = fisher_information(camera, pose, X, cov_px=s)
    else:
        if np.all(s == s.flat[0]):             # isotropic: the bound is σ² times that of σ = 1
            scale, s = float(s.flat[0]) ** 2, np.ones(1)
        elif np.any(s == 0):
            raise ValueError("sigma_px: zero noise on some coordinates only is not supported")
        F = fisher_information(camera, pose, X, s)
    d = np.sqrt(np.diag(F))
    if not np.all(np.isfinite(F)) or np.any(d == 0):
        return np.full((3, 3), np.inf)
    Fn = F / np.outer(d, d)                    # Jacobi scaling: radians and metres comparable
    ev = np.linalg.eigvalsh(Fn)
    if ev[0] <= ev[-1] * 1e-12:
        return np.full((3, 3), np.inf)
    cov = np.linalg.inv(Fn) / np.outer(d, d)
    cov = 0.5 * (cov + cov.T)
    return cov[3:, 3:] * scale


def crlb_rmse_3d(camera: Camera, pose: Pose | tuple, led_positions: np.ndarray,
                 sigma_px: float | np.ndarray | None = None, *, cov_px: np.ndarray | None = None) -> float:
    """``sqrt(trace(crlb_position_cov))``: the bound on the 3-D position RMSE (m)."""
    return float(np.sqrt(np.trace(crlb_position_cov(camera, pose, led_positions, sigma_px, cov_px=cov_px))))


def aggregate_crlb(crlb_rmse_3d_m: Iterable[float]) -> float:
    """The bound over a set of frames, aggregated like an RMSE: ``sqrt(mean(trace))``."""
    a = np.asarray(list(crlb_rmse_3d_m), dtype=float)
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


# ---------------------------------------------------------------- maximum-likelihood pose solve
def ml_pose(camera: Camera, X: np.ndarray, uv: np.ndarray, cov_px: np.ndarray,
            R0: np.ndarray, C0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The maximum-likelihood pose (R_wc, C) of image points ``uv`` (N, 2) with Gaussian errors of
    covariances ``cov_px`` (N, 2, 2): LM on the whitened pixel residuals from (R0, C0).  (poselib's
    LM takes no weights: the numpy LM of the solvers, whitened.)"""
    from solvers._common import refine_pose_pixels_numpy

    A = np.linalg.cholesky(np.asarray(cov_px, dtype=float))        # Σ = A Aᵀ → Σ⁻¹ = A⁻ᵀ A⁻¹
    L = np.linalg.inv(A)
    R, C, _, _ = refine_pose_pixels_numpy(camera, np.asarray(X, float), np.asarray(uv, float), R0, C0,
                                          max_iter=100, whiten=L)
    return R, C


# --------------------------------------------------------------------------------- per frame
def _led_table(leds: LedMap | pd.DataFrame) -> dict[int, np.ndarray]:
    if isinstance(leds, LedMap):
        return {int(i): np.asarray(p, dtype=float) for i, p in zip(leds.ids, leds.positions)}
    _require(leds, ("led_id", "x_m", "y_m", "z_m"), "leds")
    return {int(r.led_id): np.array([r.x_m, r.y_m, r.z_m], dtype=float) for r in leds.itertuples()}


def _used_groups(used_leds: pd.DataFrame) -> dict[str, np.ndarray]:
    """frame id (as a string) → the LED ids that enter its bound (ids >= 0, visible where said)."""
    _require(used_leds, ("frame_id", "led_id"), "used_leds")
    u = used_leds[used_leds["led_id"].astype(int) >= 0]
    if "visible" in u.columns:
        u = u[u["visible"].astype(bool)]
    return {str(k): g["led_id"].astype(int).to_numpy() for k, g in u.groupby(u["frame_id"].astype(str))}


def _truth_pose(r) -> tuple[np.ndarray, np.ndarray]:
    return matrix_from_quat([r.qw, r.qx, r.qy, r.qz]), np.array([r.x_m, r.y_m, r.z_m], dtype=float)


def _bound_row(frame_id: Any, n: int, sigma: float, cov: np.ndarray, bias: float, source: str) -> dict:
    dg = np.diag(cov)
    return {"frame_id": frame_id, "n_leds_bound": n, "sigma_px": sigma,
            "crlb_x_m": float(np.sqrt(dg[0])), "crlb_y_m": float(np.sqrt(dg[1])),
            "crlb_z_m": float(np.sqrt(dg[2])), "crlb_rmse_3d_m": float(np.sqrt(dg.sum())),
            "bias_rmse_3d_m": bias, "sigma_source": source}


def frame_crlb(camera: Camera, truth: pd.DataFrame, used_leds: pd.DataFrame,
               leds: LedMap | pd.DataFrame,
               sigma_px: float | Mapping[str, float] | pd.Series) -> pd.DataFrame:
    """The bound of every frame of ``truth`` with one σ per frame (the residual-based fallback).

    - ``truth``: ``frame_id, x_m, y_m, z_m, qw, qx, qy, qz`` (``truth/ground_truth.csv``);
    - ``used_leds``: ``frame_id, led_id``: the LEDs that enter each frame's bound — the ones the
      detector captured with an id (rows with ``led_id < 0`` are ignored; where a ``visible``
      column exists, only rows with it true count);
    - ``leds``: the LED map (a :class:`LedMap` or ``leds.csv``'s ``led_id, x_m, y_m, z_m``);
    - ``sigma_px``: the centroid noise, one value, or per ``frame_id`` (a mapping or a Series —
      e.g. ``frames.led_count.map(centroid_sigma_by(...))`` indexed by frame id).

    Frame ids match across tables by their string form.  Returns ``frame_id`` (as in ``truth``),
    ``n_leds_bound, sigma_px, crlb_x_m, crlb_y_m, crlb_z_m, crlb_rmse_3d_m`` (per-axis standard
    deviations and the 3-D RMSE bound, metres), to merge into ``per_frame`` on ``frame_id``.
    """
    _require(truth, ("frame_id", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"), "truth")
    table = _led_table(leds)
    groups = _used_groups(used_leds)
    if isinstance(sigma_px, (pd.Series, Mapping)):
        sigma_px = {str(k): float(v) for k, v in sigma_px.items()}
    rows = []
    for r in truth.itertuples(index=False):
        fid = str(r.frame_id)
        s = float(sigma_px.get(fid, np.nan)) if isinstance(sigma_px, dict) else float(sigma_px)
        ids = [i for i in dict.fromkeys(groups.get(fid, np.zeros(0, int)).tolist()) if i in table]
        if not np.isfinite(s):
            cov = np.full((3, 3), np.nan)
        else:
            X = np.array([table[i] for i in ids]).reshape(-1, 3)
            cov = crlb_position_cov(camera, _truth_pose(r), X, s)
        rows.append({k: v for k, v in _bound_row(r.frame_id, len(ids), s, cov, np.nan, "").items()
                     if k in BOUND_COLUMNS[:7]})
    return pd.DataFrame(rows, columns=BOUND_COLUMNS[:7])


def frame_bound_tables(camera: Camera, truth: pd.DataFrame, used_leds: pd.DataFrame,
                       leds: LedMap | pd.DataFrame, noise: pd.DataFrame,
                       led_pixels: pd.DataFrame) -> pd.DataFrame:
    """The bound of every frame of ``truth`` from the per-blob covariances of ``noise``
    (``truth/centroid_noise.csv``), and ``bias_rmse_3d_m``: the distance from the true centre of
    the ML pose of the noise-free biased centroids (``led_pixels``' projected centre + bias).

    Tables as in :func:`frame_crlb`.  A frame whose used LEDs lack a measured covariance (NaN: a
    blob that the exposures did not find often enough) has a NaN bound; fewer than 3 LEDs an
    infinite one (and a NaN ``bias_rmse_3d_m``).  Returns :data:`BOUND_COLUMNS`
    (``sigma_px``: the RMS over the frame's blobs of sqrt((σ_u² + σ_v²) / 2); ``sigma_source``
    ``exposures``)."""
    _require(truth, ("frame_id", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"), "truth")
    _require(noise, ("frame_id", "led_id", "sigma_u_px", "sigma_v_px", "rho", "bias_u_px", "bias_v_px"),
             "centroid noise")
    _require(led_pixels, ("frame_id", "led_id", "u_px", "v_px"), "led_pixels")
    table = _led_table(leds)
    groups = _used_groups(used_leds)
    key = lambda df: list(zip(df["frame_id"].astype(str), df["led_id"].astype(int)))  # noqa: E731
    nz = dict(zip(key(noise), noise[["sigma_u_px", "sigma_v_px", "rho", "bias_u_px", "bias_v_px"]]
                  .to_numpy(dtype=float)))
    centre = dict(zip(key(led_pixels), led_pixels[["u_px", "v_px"]].to_numpy(dtype=float)))
    rows = []
    for r in truth.itertuples(index=False):
        fid = str(r.frame_id)
        ids = [i for i in dict.fromkeys(groups.get(fid, np.zeros(0, int)).tolist()) if i in table]
        st = np.array([nz.get((fid, i), np.full(5, np.nan)) for i in ids]).reshape(-1, 5)
        cov = covariances(st[:, 0], st[:, 1], st[:, 2])
        sigma = float(np.sqrt(np.mean((st[:, 0] ** 2 + st[:, 1] ** 2) / 2))) if len(ids) else np.nan
        X = np.array([table[i] for i in ids]).reshape(-1, 3)
        R, C = _truth_pose(r)
        bias = np.nan
        if not np.all(np.isfinite(st)):
            pcov = np.full((3, 3), np.nan)
        else:
            pcov = crlb_position_cov(camera, (R, C), X, cov_px=cov)
            uv = np.array([centre.get((fid, i), np.full(2, np.nan)) for i in ids]).reshape(-1, 2)
            if len(ids) >= 3 and np.all(np.isfinite(pcov)) and np.all(np.isfinite(uv)):
                _, Cb = ml_pose(camera, X, uv + st[:, 3:5], cov, R, C)
                bias = float(np.linalg.norm(Cb - C))
        rows.append(_bound_row(r.frame_id, len(ids), sigma, pcov, bias, "exposures"))
    return pd.DataFrame(rows, columns=BOUND_COLUMNS)


#: whole blobs with an id from which every built-in solver leaves a frame's cut blobs out (the
#: default ``truncated='spare'`` of ``solvers._common.prepare``; the most any needs is 4)
SPARE_CUT_LEDS = 4


def whole_where_enough(detections: pd.DataFrame) -> pd.DataFrame:
    """The detections with an id that a camera-only solver uses under the default policy for
    blobs cut by the frame edge: a frame's cut blobs left out where :data:`SPARE_CUT_LEDS` whole
    ones remain (the noise table has no rows for cut blobs, so such a frame gets a bound from its
    whole ones; a frame with fewer keeps them, and its bound is unknown)."""
    d = detections[detections["led_id"] >= 0]
    if "truncated" not in d or not len(d):
        return d
    cut = d["truncated"].astype(bool).to_numpy()
    whole = d[~cut].groupby("frame_id")["led_id"].nunique()
    enough = d["frame_id"].map(whole).fillna(0).to_numpy() >= SPARE_CUT_LEDS
    return d[~(cut & enough)]


def frame_bound(ds, detections: pd.DataFrame) -> pd.DataFrame:
    """The bound of each frame of dataset ``ds`` for the LEDs ``detections`` captured with an id
    (without its cut blobs where enough whole ones remain: :func:`whole_where_enough`):
    from ``truth/centroid_noise.csv`` (:func:`frame_bound_tables`), or where the dataset has none
    (rendered before it existed) from the residual σ per LED count (:func:`frame_crlb`;
    ``bias_rmse_3d_m`` NaN, ``sigma_source`` ``residuals``, and a warning says so).  The world as
    it is: the true camera and LED map (``truth/``), which on the realistic track differ from the
    calibrated camera and surveyed map the solvers are told.  Columns :data:`BOUND_COLUMNS`."""
    import logging

    from benchmark.detect import noise_table as centroid_noise

    gt, led_pixels = ds.truth()
    camera, leds = ds.truth_camera(), ds.truth_leds()
    noise = centroid_noise.read_table(ds)
    if noise is not None:
        return frame_bound_tables(camera, gt, whole_where_enough(detections), leds, noise, led_pixels)
    logging.getLogger("occbench").warning(
        "%s: no %s (rendered before it existed): the bound uses one residual σ per LED count, "
        "which includes each blob's bias; `occbench render %s` measures it", ds.root,
        centroid_noise.TABLE, ds.root)
    sigma = centroid_sigma_by(detections, led_pixels, ds.frames)
    out = frame_crlb(camera, gt, detections, leds, ds.frames.set_index("frame_id").led_count.map(sigma))
    return out.assign(bias_rmse_3d_m=np.nan, sigma_source="residuals")[BOUND_COLUMNS]


# ------------------------------------------------------------------ residual-based centroid noise
def centroid_residuals(detections: pd.DataFrame, led_pixels: pd.DataFrame) -> pd.DataFrame:
    """Detections matched to their projected centres on (frame_id, led_id): ``du, dv`` in pixels.

    Detections without an id (``led_id < 0``) and projected centres marked not visible (where a
    ``visible`` column exists) are left out.
    """
    _require(detections, ("frame_id", "led_id", "u_px", "v_px"), "detections")
    _require(led_pixels, ("frame_id", "led_id", "u_px", "v_px"), "led_pixels")
    d = detections[["frame_id", "led_id", "u_px", "v_px"]].copy()
    t = led_pixels.copy()
    if "visible" in t.columns:
        t = t[t["visible"].astype(bool)]
    t = t[["frame_id", "led_id", "u_px", "v_px"]]
    for df in (d, t):
        df["frame_id"] = df["frame_id"].astype(str)
        df["led_id"] = df["led_id"].astype(int)
    d = d[d["led_id"] >= 0]
    m = d.merge(t, on=["frame_id", "led_id"], suffixes=("", "_true"), how="inner")
    m["du"] = m["u_px"] - m["u_px_true"]
    m["dv"] = m["v_px"] - m["v_px_true"]
    return m


def centroid_sigma(detections: pd.DataFrame, led_pixels: pd.DataFrame,
                   gross_px: float = GROSS_OUTLIER_MIN_PX) -> float:
    """The residual centroid σ (pixels, per axis) of detections against projected truth: the
    fallback for datasets without ``truth/centroid_noise.csv`` (it includes each blob's bias).

    Robust to gross outliers only: a detection is dropped when either residual lies more than
    ``max(5 σ_MAD, gross_px)`` from that axis's median (``σ_MAD = 1.4826 · MAD`` per axis) — a
    wrong association or two blobs merged, tens of pixels off.  The rest give
    ``σ = sqrt((RMS(du)² + RMS(dv)²) / 2)``: the per-axis RMS about the truth, pooled over both
    axes.  NaN when nothing matches.
    """
    m = centroid_residuals(detections, led_pixels)
    r = m[["du", "dv"]].to_numpy(dtype=float)
    r = r[np.isfinite(r).all(axis=1)]
    if not len(r):
        return float("nan")
    med = np.median(r, axis=0)
    mad = 1.4826 * np.median(np.abs(r - med), axis=0)
    lim = np.maximum(GROSS_OUTLIER_SIGMAS * mad, gross_px)
    keep = (np.abs(r - med) <= lim).all(axis=1)
    r = r[keep]
    return float(np.sqrt(np.mean(r ** 2))) if len(r) else float("nan")


def centroid_sigma_by(detections: pd.DataFrame, led_pixels: pd.DataFrame, frames: pd.DataFrame,
                      by: str = "led_count", gross_px: float = GROSS_OUTLIER_MIN_PX) -> dict[Any, float]:
    """:func:`centroid_sigma` per value of a frame property (``frames``: ``frame_id`` and ``by``,
    e.g. ``frames.csv``): ``{led_count: σ}``."""
    _require(frames, ("frame_id", by), "frames")
    key = frames[["frame_id", by]].copy()
    key["frame_id"] = key["frame_id"].astype(str)
    det = detections.copy()
    det["frame_id"] = det["frame_id"].astype(str)
    det = det.drop(columns=[by], errors="ignore").merge(key, on="frame_id", how="inner")
    return {k: centroid_sigma(g, led_pixels, gross_px) for k, g in det.groupby(by, sort=True)}


# ------------------------------------------------------------- is the bound beaten? (results/)
def efficiency_se(n_ok: int | np.ndarray) -> np.ndarray:
    """The standard error of ``efficiency`` for a solver at the bound, over ``n_ok`` frames.

    At the bound, a frame's error e_f has the bound's covariance B_f, so |e_f|² has mean tr B_f
    and variance 2 tr(B_f²) ≤ 2 (tr B_f)² (all of it along one direction: the worst case).  The
    mean of n such frames (RMSE²) then has a relative standard error of at most sqrt(2 / n)
    (frames of equal bounds; unequal ones weigh less), the RMSE half that, and
    efficiency = bound / RMSE the same: ``1 / sqrt(2 n)``.  (The bound's own uncertainty, from
    the finite exposures, is a few per cent of that and left out.)"""
    n = np.asarray(n_ok, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(n > 0, 1.0 / np.sqrt(2.0 * np.maximum(n, 1.0)), np.inf)


def bound_note(inputs: str | None, led_count: Any) -> str:
    """Whether the bound applies to a row (``applies``), or why its efficiency may exceed 1
    without beating it: a solver with more than the bearings (its ``inputs``: the IMU's prior, the LEDs'
    fluxes), or at most :data:`ROOT_RULE_MAX_LEDS` LEDs (a root rule picks among exactly
    consistent poses)."""
    if inputs is not None and inputs not in CAMERA_ONLY_INPUTS:
        return f"uses {inputs.replace('bearings+', '')}"
    try:
        if float(led_count) <= ROOT_RULE_MAX_LEDS:
            return "root rule"
    except (TypeError, ValueError):
        pass
    return BOUND_APPLIES


def bound_notes(table: pd.DataFrame) -> pd.Series:
    """:func:`bound_note` of each row of a metrics table (``solver``, ``led_count`` where it has
    one); solvers not installed here count as camera-only."""
    from benchmark.solve.registry import available_solvers

    inputs = {n: i.inputs for n, i in available_solvers().items()}
    k = table["led_count"] if "led_count" in table else pd.Series(math.inf, index=table.index)
    return pd.Series([bound_note(inputs.get(sv), n) for sv, n in zip(table["solver"], k)],
                     index=table.index, dtype=object)


def efficiency_violations(results: str | Path = "results", sigmas: float = 3.0) -> list[str]:
    """Rows of ``results/*/metrics.csv`` where a camera-only solver beats the bound:
    ``efficiency > 1 + sigmas · efficiency_se(n)``, n the frames it is over (``n_bound_frames``).  Rows whose :func:`bound_note` is not
    ``applies`` (the IMU, fluxes, a root rule) are marked, not checked.  One line per violation; [] when there is none."""
    out = []
    for path in sorted(Path(results).glob("*/metrics.csv")):
        m = pd.read_csv(path)
        if not {"solver", "n_ok", "efficiency"} <= set(m.columns):
            continue
        for r, note in zip(m.itertuples(index=False), bound_notes(m)):
            if note != BOUND_APPLIES:
                continue
            n = int(getattr(r, "n_bound_frames", r.n_ok))     # the frames the efficiency is over
            lim = 1.0 + sigmas * float(efficiency_se(n))
            if np.isfinite(r.efficiency) and r.efficiency > lim:
                k = getattr(r, "led_count", "all")
                out.append(f"{path}: {r.solver}, {k} LEDs: efficiency {r.efficiency:.3f} > "
                           f"{lim:.3f} (1 + {sigmas:g} s.e., over {n} frames)")
    return out
