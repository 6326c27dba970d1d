"""Scoring, metrics and the Cramér–Rao bound (docs/design.md, "Evaluation").

Everything here is a pure function over pandas DataFrames and numpy arrays; nothing reads or writes
files.  The pipeline builds a ``per_frame`` table (one row per solver × frame), scores it with
:func:`score_frames`, adds the bound with :func:`frame_crlb`, and aggregates with :func:`metrics`.

Definitions (the study's equations and the choices the study leaves open)
-------------------------------------------------------------------------
- Error per axis ``ex = x̂ − x`` (estimate minus truth, metres; likewise ``ey``, ``ez``) and the
  positioning error ``PE = sqrt(ex² + ey² + ez²)`` (the study's eq. 1).
- A frame **fails** when the solver says so (``ok`` false), when it gives no finite estimate, or when
  its PE exceeds ``fail_threshold_m``.  The last case is a *wrong root*: view angles, P3P and the
  mirror image in the LED plane all admit solutions that are exactly consistent with the
  measurements and decimetres to metres away from the truth.  The ``failure`` column says why a
  frame failed (``solver``, ``no_estimate``, ``wrong_root``).  The threshold is a per-scene setting
  (the caller passes the scene's value to :func:`score_frames`; 0.25 m by default) and is recorded
  in every scored row and every metrics row (``fail_threshold_m``).
- Two RMSEs, both ``RMSE_x = sqrt(mean(ex²))`` (likewise y and z) and
  ``RMSE_3D = sqrt(mean(PE²)) = sqrt(RMSE_x² + RMSE_y² + RMSE_z²)``, over different frames:

  * ``rmse_eq2_{x,y,z,3d}_m``: the study's eq. 2 exactly, over **every frame with an estimate**,
    wrong roots included (the study's RMSE is over all its test points).  Frames with no estimate
    (``failure`` ``solver`` or ``no_estimate``) cannot enter it; ``n_no_estimate`` counts them.
  * ``rmse_{x,y,z,3d}_m``: over the frames that did **not** fail (success-only).  Pooling a wrong
    root into an RMSE makes the RMSE measure how often a solver picks the wrong root, not how
    accurate it is, so this one reports accuracy and ``fail_rate`` reliability, apart.  It is not
    the study's figure: where the study's RMSE is large because of a few far-off points, this one
    drops exactly those points.  Mean, median, p90 and max PE and the bound are over the same
    success-only frames.

  Percentiles interpolate linearly (numpy's default).  ``median_time_ms`` is over every frame of
  the group with a finite time, failed or not (the time was spent either way).
- The **Cramér–Rao bound** of a frame: the LEDs it captured, seen from the true pose through the
  camera model (distortion included), each image coordinate measured with independent Gaussian
  noise of standard deviation σ (the centroid noise measured by :func:`centroid_sigma`).  The
  Fisher information of the full 6-DoF pose is ``F = Jᵀ J / σ²`` with J the projection Jacobian
  d(u, v)/d(δθ, δC) (:meth:`Camera.pose_jacobian`); the position block of ``F⁻¹`` is the bound on
  the covariance of any unbiased position estimate, and ``crlb_rmse_3d_m = sqrt(trace)`` the bound
  on its RMSE.  Over a set of frames the bound aggregates like an RMSE: ``sqrt(mean(trace))``.
  ``efficiency = crlb_rmse_3d_m / rmse_3d_m`` (1 = the physical limit), with the bound taken over
  the same non-failed frames as the RMSE.  The bound is for a camera-only solver: a solver that
  also uses the IMU prior has more information and may show an efficiency above 1; so may a biased
  solver with a small variance.  Fewer than 3 LEDs (or a degenerate layout) leaves the pose
  unobservable: the bound is infinite, and so is a group's bound when it holds such a frame
  among its successful ones (its efficiency is then NaN: undefined).  A NaN per-frame bound (σ
  unknown) makes the group's bound NaN.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from .camera import Camera
from .geometry import LedMap, Pose, matrix_from_quat

DEFAULT_FAIL_THRESHOLD_M = 0.25

PER_FRAME_COLUMNS = ("frame_id", "pose_id", "led_count", "captured_leds", "solver", "ok", "reason",
                     "x_m", "y_m", "z_m", "true_x_m", "true_y_m", "true_z_m", "time_ms")

METRIC_COLUMNS = ("n_frames", "n_ok", "n_no_estimate", "fail_rate", "fail_threshold_m",
                  "rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_3d_m",
                  "rmse_eq2_x_m", "rmse_eq2_y_m", "rmse_eq2_z_m", "rmse_eq2_3d_m",
                  "mean_m", "median_m", "p90_m", "max_m", "median_time_ms",
                  "crlb_rmse_x_m", "crlb_rmse_y_m", "crlb_rmse_z_m", "crlb_rmse_3d_m",
                  "crlb_rmse_3d_all_m", "efficiency")

#: what :func:`metrics` adds where the scored frames say how many cut LEDs each held (``cut_leds``,
#: :func:`cut_leds`): the frames holding one, and the success-only RMSE and the failure rate over
#: the frames holding none
CUT_COLUMNS = ("n_cut_frames", "rmse_3d_uncut_m", "fail_rate_uncut")

# Only a detection further than this from its projected centre can be a gross outlier (a wrong
# association, a merged blob); see centroid_sigma.
GROSS_OUTLIER_MIN_PX = 3.0
GROSS_OUTLIER_SIGMAS = 5.0


# ------------------------------------------------------------------------------------- scoring
def _require(df: pd.DataFrame, cols: Iterable[str], what: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ValueError(f"{what}: missing column(s) {', '.join(missing)}")


def score_frames(per_frame: pd.DataFrame, fail_threshold_m: float = DEFAULT_FAIL_THRESHOLD_M) -> pd.DataFrame:
    """Add ``ex, ey, ez`` (estimate − truth, m), ``pe_m`` (eq. 1), ``failed``, ``failure`` and
    ``fail_threshold_m``.

    ``failure`` is ``""`` for a good frame, else the first that applies of ``solver`` (``ok`` is
    false), ``no_estimate`` (a coordinate is not finite) and ``wrong_root`` (PE above
    ``fail_threshold_m``, the scene's setting).  PE is kept for failed frames that have an
    estimate.  The input is not modified.
    """
    _require(per_frame, ("ok", "x_m", "y_m", "z_m", "true_x_m", "true_y_m", "true_z_m"), "per_frame")
    if not (fail_threshold_m > 0):
        raise ValueError(f"fail_threshold_m must be positive (got {fail_threshold_m!r})")
    out = per_frame.copy()
    est = out[["x_m", "y_m", "z_m"]].to_numpy(dtype=float)
    tru = out[["true_x_m", "true_y_m", "true_z_m"]].to_numpy(dtype=float)
    e = est - tru
    out["ex"], out["ey"], out["ez"] = e[:, 0], e[:, 1], e[:, 2]
    pe = np.sqrt((e ** 2).sum(axis=1))
    out["pe_m"] = pe
    ok = out["ok"].fillna(False).astype(bool).to_numpy()
    has = np.isfinite(est).all(axis=1)
    wrong = has & ~(pe <= fail_threshold_m)
    failure = np.where(~ok, "solver", np.where(~has, "no_estimate", np.where(wrong, "wrong_root", "")))
    out["failed"] = failure != ""
    out["failure"] = failure
    out["fail_threshold_m"] = float(fail_threshold_m)
    return out


# ------------------------------------------------------------------------------------- metrics
def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def _threshold(g: pd.DataFrame) -> float:
    """The group's fail threshold; NaN when it is not recorded or differs between its frames."""
    t = g["fail_threshold_m"].to_numpy(dtype=float) if "fail_threshold_m" in g else np.zeros(0)
    return float(t[0]) if t.size and np.all(t == t[0]) else float("nan")


def _group_metrics(g: pd.DataFrame) -> dict[str, Any]:
    good = g[~g["failed"].to_numpy(dtype=bool)]
    pe = good["pe_m"].to_numpy(dtype=float)
    n = len(g)
    # eq. 2 over every frame with an estimate: the good ones and the wrong roots
    est = g[np.isin(g["failure"].to_numpy(dtype=str), ("", "wrong_root"))]
    row: dict[str, Any] = {
        "n_frames": n,
        "n_ok": len(good),
        "n_no_estimate": n - len(est),
        "fail_rate": float(g["failed"].mean()) if n else float("nan"),
        "fail_threshold_m": _threshold(g),
        "rmse_x_m": _rms(good["ex"].to_numpy(dtype=float)),
        "rmse_y_m": _rms(good["ey"].to_numpy(dtype=float)),
        "rmse_z_m": _rms(good["ez"].to_numpy(dtype=float)),
        "rmse_3d_m": _rms(pe),
        "rmse_eq2_x_m": _rms(est["ex"].to_numpy(dtype=float)),
        "rmse_eq2_y_m": _rms(est["ey"].to_numpy(dtype=float)),
        "rmse_eq2_z_m": _rms(est["ez"].to_numpy(dtype=float)),
        "rmse_eq2_3d_m": _rms(est["pe_m"].to_numpy(dtype=float)),
        "mean_m": float(pe.mean()) if pe.size else float("nan"),
        "median_m": float(np.median(pe)) if pe.size else float("nan"),
        "p90_m": float(np.percentile(pe, 90)) if pe.size else float("nan"),
        "max_m": float(pe.max()) if pe.size else float("nan"),
    }
    if "cut_leds" in g:
        cut = g["cut_leds"].to_numpy(dtype=float) > 0
        whole = g[~cut]
        ok = ~whole["failed"].to_numpy(dtype=bool)
        row["n_cut_frames"] = int(cut.sum())
        row["rmse_3d_uncut_m"] = _rms(whole["pe_m"].to_numpy(dtype=float)[ok])
        row["fail_rate_uncut"] = float(whole["failed"].mean()) if len(whole) else float("nan")
    t = g["time_ms"].to_numpy(dtype=float) if "time_ms" in g else np.zeros(0)
    t = t[np.isfinite(t)]
    row["median_time_ms"] = float(np.median(t)) if t.size else float("nan")
    for ax in ("x", "y", "z"):
        col = f"crlb_{ax}_m"
        row[f"crlb_rmse_{ax}_m"] = _rms(good[col].to_numpy(dtype=float)) if col in g else float("nan")
    if "crlb_rmse_3d_m" in g:
        row["crlb_rmse_3d_m"] = _rms(good["crlb_rmse_3d_m"].to_numpy(dtype=float))
        allb = g["crlb_rmse_3d_m"].to_numpy(dtype=float)
        row["crlb_rmse_3d_all_m"] = _rms(allb[~np.isnan(allb)])
    else:
        row["crlb_rmse_3d_m"] = row["crlb_rmse_3d_all_m"] = float("nan")
    b, r = row["crlb_rmse_3d_m"], row["rmse_3d_m"]
    # An infinite bound (a frame with < 3 LEDs that the solver still solved, with other information)
    # leaves the efficiency undefined, not zero.
    row["efficiency"] = float(b / r) if np.isfinite(b) and np.isfinite(r) and r > 0 else float("nan")
    return row


def metrics(scored: pd.DataFrame, by: Sequence[str] | str = ("solver", "led_count")) -> pd.DataFrame:
    """Aggregate a scored table per group: one row per value of ``by``, sorted by it.

    Columns: the ``by`` columns, then :data:`METRIC_COLUMNS` (``n_frames`` every frame of the group,
    ``n_ok`` those that did not fail, ``n_no_estimate`` those with no estimate; ``rmse_eq2_*`` over
    the ``n_frames − n_no_estimate`` frames with an estimate (eq. 2); the other RMSEs, mean,
    median, p90 and max PE over the ``n_ok`` frames; ``fail_threshold_m`` the group's threshold
    (NaN if its frames were scored with different ones);
    ``crlb_rmse_3d_m`` the bound over the same frames as the RMSE, ``crlb_rmse_3d_all_m`` over every
    frame of the group with a bound — solver-independent when ``by`` is a frame property;
    ``crlb_rmse_{x,y,z}_m`` per axis where the per-frame ``crlb_{x,y,z}_m`` columns exist; and
    :data:`CUT_COLUMNS` where the frames have ``cut_leds``: results without the frames that hold a
    cut LED beside those over all of them).  Works
    with ``by=('solver', 'captured_leds')`` or with a ``scene`` column just the same.
    """
    by = [by] if isinstance(by, str) else list(by)
    _require(scored, [*by, "failed", "failure", "pe_m", "ex", "ey", "ez"], "metrics (run score_frames first)")
    rows = []
    if len(scored):
        for key, g in scored.groupby(by, sort=True, dropna=False):
            key = key if isinstance(key, tuple) else (key,)
            rows.append({**dict(zip(by, key)), **_group_metrics(g)})
    cut = CUT_COLUMNS if "cut_leds" in scored else ()
    out = pd.DataFrame(rows, columns=[*by, *METRIC_COLUMNS, *cut])
    out["n_frames"] = out["n_frames"].astype(int)
    if cut:
        out["n_cut_frames"] = out["n_cut_frames"].astype(int)
    out["n_ok"] = out["n_ok"].astype(int)
    out["n_no_estimate"] = out["n_no_estimate"].astype(int)
    return out.reset_index(drop=True)


# ------------------------------------------------------------------------------ Cramér–Rao bound
def _pose_parts(pose: Pose | tuple) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(pose, tuple):
        R, C = pose
    else:
        R, C = pose.R_wc, pose.C
    return np.asarray(R, dtype=float), np.asarray(C, dtype=float)


def fisher_information(camera: Camera, pose: Pose | tuple, led_positions: np.ndarray,
                       sigma_px: float | np.ndarray) -> np.ndarray:
    """Fisher information (6, 6) of the pose (δθ, δC) from the LEDs' image points.

    ``sigma_px``: the centroid noise in pixels, a scalar, per axis (2,), per LED (N,) or (N, 2).
    ``pose``: a :class:`Pose` or an ``(R_wc, C)`` tuple.
    """
    R, C = _pose_parts(pose)
    X = np.asarray(led_positions, dtype=float).reshape(-1, 3)
    J = camera.pose_jacobian(X, R, C)                                   # (N, 2, 6)
    s = np.asarray(sigma_px, dtype=float)
    if s.ndim == 1 and s.size == len(X) and s.size != 2:
        s = s[:, None]
    w = np.broadcast_to(1.0 / s ** 2, (len(X), 2))                      # (N, 2)
    return np.einsum("nia,ni,nib->ab", J, w, J)


def crlb_position_cov(camera: Camera, pose: Pose | tuple, led_positions: np.ndarray,
                      sigma_px: float | np.ndarray) -> np.ndarray:
    """The Cramér–Rao bound (3, 3) on the covariance of the camera centre (world frame, m²).

    The position block of the inverse Fisher information of the full 6-DoF pose (rotation as a
    nuisance parameter).  ``sigma_px`` as in :func:`fisher_information`.  Every entry is ``inf``
    where the pose is not observable (fewer than 3 LEDs, or a degenerate layout such as 3 LEDs on
    a line); NaN where σ is NaN; zero for σ = 0 (a perfect measurement).
    """
    X = np.asarray(led_positions, dtype=float).reshape(-1, 3)
    s = np.asarray(sigma_px, dtype=float)
    if np.any(np.isnan(s)):
        return np.full((3, 3), np.nan)
    if np.any(s < 0) or np.any(np.isinf(s)):
        raise ValueError(f"sigma_px must be finite and non-negative (got {sigma_px!r})")
    if len(X) < 3:
        return np.full((3, 3), np.inf)
    scale = 1.0
    if np.all(s == s.flat[0]):                 # isotropic: the bound is σ² times that of σ = 1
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
                 sigma_px: float | np.ndarray) -> float:
    """``sqrt(trace(crlb_position_cov))``: the bound on the 3-D position RMSE (m)."""
    return float(np.sqrt(np.trace(crlb_position_cov(camera, pose, led_positions, sigma_px))))


def aggregate_crlb(crlb_rmse_3d_m: Iterable[float]) -> float:
    """The bound over a set of frames, aggregated like an RMSE: ``sqrt(mean(trace))``."""
    return _rms(np.asarray(list(crlb_rmse_3d_m), dtype=float))


def _led_table(leds: LedMap | pd.DataFrame) -> dict[int, np.ndarray]:
    if isinstance(leds, LedMap):
        return {int(i): np.asarray(p, dtype=float) for i, p in zip(leds.ids, leds.positions)}
    _require(leds, ("led_id", "x_m", "y_m", "z_m"), "leds")
    return {int(r.led_id): np.array([r.x_m, r.y_m, r.z_m], dtype=float) for r in leds.itertuples()}


def frame_crlb(camera: Camera, truth: pd.DataFrame, used_leds: pd.DataFrame,
               leds: LedMap | pd.DataFrame,
               sigma_px: float | Mapping[str, float] | pd.Series) -> pd.DataFrame:
    """The bound of every frame of ``truth``.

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
    _require(used_leds, ("frame_id", "led_id"), "used_leds")
    table = _led_table(leds)
    u = used_leds[used_leds["led_id"].astype(int) >= 0]
    if "visible" in u.columns:
        u = u[u["visible"].astype(bool)]
    groups = {str(k): g["led_id"].astype(int).to_numpy() for k, g in u.groupby(u["frame_id"].astype(str))}
    if isinstance(sigma_px, (pd.Series, Mapping)):
        sigma_px = {str(k): float(v) for k, v in sigma_px.items()}
    rows = []
    for r in truth.itertuples(index=False):
        fid = str(r.frame_id)
        s = float(sigma_px.get(fid, np.nan)) if isinstance(sigma_px, dict) else float(sigma_px)
        ids = [i for i in dict.fromkeys(groups.get(fid, np.zeros(0, int)).tolist()) if i in table]
        R = matrix_from_quat([r.qw, r.qx, r.qy, r.qz])
        C = np.array([r.x_m, r.y_m, r.z_m], dtype=float)
        if not np.isfinite(s):
            cov = np.full((3, 3), np.nan)
        else:
            X = np.array([table[i] for i in ids]).reshape(-1, 3)
            cov = crlb_position_cov(camera, (R, C), X, s)
        dg = np.diag(cov)
        rows.append({"frame_id": r.frame_id, "n_leds_bound": len(ids), "sigma_px": s,
                     "crlb_x_m": float(np.sqrt(dg[0])), "crlb_y_m": float(np.sqrt(dg[1])),
                     "crlb_z_m": float(np.sqrt(dg[2])), "crlb_rmse_3d_m": float(np.sqrt(dg.sum()))})
    return pd.DataFrame(rows, columns=["frame_id", "n_leds_bound", "sigma_px", "crlb_x_m", "crlb_y_m",
                                       "crlb_z_m", "crlb_rmse_3d_m"])


# ------------------------------------------------------------------------------ centroid noise
def cut_leds(detections: pd.DataFrame, frame_ids) -> pd.DataFrame:
    """``frame_id, cut_leds``: how many detections with an id each frame of ``frame_ids`` holds
    that are cut by the frame edge (the detections' ``truncated``; 0 where it has none)."""
    d = detections[detections["led_id"] >= 0] if len(detections) else detections
    n = d[d["truncated"].astype(bool)].groupby("frame_id").size() if len(d) else pd.Series(dtype=int)
    fids = pd.Series(list(frame_ids), name="frame_id")
    return pd.DataFrame({"frame_id": fids, "cut_leds": fids.map(n).fillna(0).astype(int)})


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
    """The measured centroid noise σ (pixels, per axis) of detections against projected truth.

    Robust to gross outliers only: a detection is dropped when either residual lies more than
    ``max(5 σ_MAD, gross_px)`` from that axis's median (``σ_MAD = 1.4826 · MAD`` per axis) — a
    wrong association or two blobs merged, tens of pixels off.  The rest give
    ``σ = sqrt((RMS(du)² + RMS(dv)²) / 2)``: the per-axis RMS about the truth, pooled over both
    axes.  Deliberately not a MAD: the centroid errors are heavy-tailed (a blob cut by rolling-shutter
    stripes, a dim or saturated LED is biased by up to a few pixels), those errors are real and
    every solver sees them, so a bound built on the Gaussian core alone would be optimistic and
    make every solver look inefficient.  NaN when nothing matches.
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
