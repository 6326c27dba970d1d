"""Scoring, metrics and the Cramér–Rao bound (docs/design.md, "Evaluation").

Everything here is a pure function over pandas DataFrames and numpy arrays; nothing reads or writes
files.  The pipeline builds a ``per_frame`` table (one row per solver × frame), scores it with
:func:`score_frames`, adds the bound with :func:`benchmark.score.bound.frame_bound`, and aggregates with
:func:`metrics`.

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
- The **Cramér–Rao bound** of a frame (:mod:`benchmark.score.bound`): the LEDs it captured, seen from
  the true pose through the camera model (distortion included), each blob's centroid measured with
  the 2×2 noise covariance that repeated exposures of the frame measured (``truth/centroid_noise.csv``;
  older datasets: one residual σ per LED count).  The position block of the inverse Fisher
  information of the full 6-DoF pose bounds the covariance of any unbiased position estimate, and
  ``crlb_rmse_3d_m = sqrt(trace)`` its RMSE.  Over a set of frames the bound aggregates like an
  RMSE: ``sqrt(mean(trace))``.  ``efficiency = crlb_rmse_3d_m / rmse_3d_m`` (1 = the physical
  limit), with the bound and the RMSE taken over the same non-failed frames: those whose every
  used LED has a measured noise (``n_bound_frames``; a blob cut by the frame edge has none).  ``bias_rmse_3d_m``:
  the position error that the detector's bias alone causes (per frame, aggregated like an RMSE over
  every frame of the group).  The bound is for a camera-only solver: a solver that
  also uses the IMU prior has more information and may show an efficiency above 1; so may a biased
  solver with a small variance.  Fewer than 3 LEDs (or a degenerate layout) leaves the pose
  unobservable: the bound is infinite, and so is a group's bound when it holds such a frame
  among its successful ones (its efficiency is then NaN: undefined).  A frame whose bound is NaN
  (σ unknown for an LED it used) is left out of the bound and of the efficiency, and counted out
  of ``n_bound_frames``.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import pandas as pd

DEFAULT_FAIL_THRESHOLD_M = 0.25

__all__ = ["DEFAULT_FAIL_THRESHOLD_M", "PER_FRAME_COLUMNS", "METRIC_COLUMNS", "score_frames", "metrics",
           # the bound (benchmark.score.bound), importable from here as before
           "GROSS_OUTLIER_MIN_PX", "GROSS_OUTLIER_SIGMAS", "aggregate_crlb", "centroid_residuals",
           "centroid_sigma", "centroid_sigma_by", "crlb_position_cov", "crlb_rmse_3d",
           "fisher_information", "frame_crlb"]

PER_FRAME_COLUMNS = ("frame_id", "pose_id", "led_count", "captured_leds", "solver", "ok", "reason",
                     "x_m", "y_m", "z_m", "true_x_m", "true_y_m", "true_z_m", "time_ms")

#: a frame can be solved when the truth puts at least this many LEDs (or panels) wholly in its view
#: (``captured_leds``: in the image whole and hidden by nothing): judged from the geometry, never
#: from what a solver made of it
SOLVABLE_MIN_LEDS = 3

METRIC_COLUMNS = ("n_frames", "n_ok", "n_no_estimate", "fail_rate", "n_solvable", "fail_rate_solvable",
                  "fail_threshold_m",
                  "rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_3d_m",
                  "rmse_eq2_x_m", "rmse_eq2_y_m", "rmse_eq2_z_m", "rmse_eq2_3d_m",
                  "mean_m", "median_m", "p90_m", "max_m", "median_time_ms",
                  "crlb_rmse_x_m", "crlb_rmse_y_m", "crlb_rmse_z_m", "crlb_rmse_3d_m",
                  "crlb_rmse_3d_all_m", "efficiency", "n_bound_frames", "bias_rmse_3d_m")

#: what :func:`metrics` adds where the scored frames say how many cut LEDs each held (``cut_leds``,
#: :func:`cut_leds`): the frames holding one, and the success-only RMSE and the failure rate over
#: the frames holding none
CUT_COLUMNS = ("n_cut_frames", "rmse_3d_uncut_m", "fail_rate_uncut")
#: likewise where they say how many mirror images of the LEDs each showed (``mirror_images``,
#: :func:`mirror_images`, from the ground truth's mirror geometry: :mod:`benchmark.world.mirrors`)
MIRROR_COLUMNS = ("n_mirror_frames", "rmse_3d_unmirrored_m", "fail_rate_unmirrored")
#: the per-frame count each of those reads, and its columns
FRAME_SUBSETS = {"cut_leds": CUT_COLUMNS, "mirror_images": MIRROR_COLUMNS}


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


def _solvable(g: pd.DataFrame) -> dict[str, Any]:
    """``n_solvable`` frames (:data:`SOLVABLE_MIN_LEDS` or more whole in view) and the failure
    rate over them: what tells a solver that fails from frames that no solver can solve."""
    if "captured_leds" not in g:
        return {"n_solvable": np.nan, "fail_rate_solvable": float("nan")}
    can = g["captured_leds"].to_numpy(dtype=float) >= SOLVABLE_MIN_LEDS
    failed = g["failed"].to_numpy(dtype=bool)[can]
    return {"n_solvable": int(can.sum()), "fail_rate_solvable": float(failed.mean()) if can.any() else float("nan")}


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
        **_solvable(g),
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
    for flag, (n_col, rmse_col, fail_col) in FRAME_SUBSETS.items():
        if flag in g:
            has = g[flag].to_numpy(dtype=float) > 0
            rest = g[~has]
            ok = ~rest["failed"].to_numpy(dtype=bool)
            row[n_col] = int(has.sum())
            row[rmse_col] = _rms(rest["pe_m"].to_numpy(dtype=float)[ok])
            row[fail_col] = float(rest["failed"].mean()) if len(rest) else float("nan")
    t = g["time_ms"].to_numpy(dtype=float) if "time_ms" in g else np.zeros(0)
    t = t[np.isfinite(t)]
    row["median_time_ms"] = float(np.median(t)) if t.size else float("nan")
    # the bound over the good frames whose every used LED has a measured noise (a panel cut by the
    # frame edge has none), and the efficiency against the RMSE over those same frames
    known = ~np.isnan(good["crlb_rmse_3d_m"].to_numpy(dtype=float)) if "crlb_rmse_3d_m" in g else \
        np.zeros(len(good), dtype=bool)
    for ax in ("x", "y", "z"):
        col = f"crlb_{ax}_m"
        row[f"crlb_rmse_{ax}_m"] = _rms(good[col].to_numpy(dtype=float)[known]) if col in g else float("nan")
    if "crlb_rmse_3d_m" in g:
        row["crlb_rmse_3d_m"] = _rms(good["crlb_rmse_3d_m"].to_numpy(dtype=float)[known])
        allb = g["crlb_rmse_3d_m"].to_numpy(dtype=float)
        row["crlb_rmse_3d_all_m"] = _rms(allb[~np.isnan(allb)])
    else:
        row["crlb_rmse_3d_m"] = row["crlb_rmse_3d_all_m"] = float("nan")
    row["n_bound_frames"] = int(known.sum())
    b, r = row["crlb_rmse_3d_m"], _rms(pe[known])
    # An infinite bound (a frame with < 3 LEDs that the solver still solved, with other information)
    # leaves the efficiency undefined, not zero.
    row["efficiency"] = float(b / r) if np.isfinite(b) and np.isfinite(r) and r > 0 else float("nan")
    # what the detector's bias alone costs: over every frame of the group (solver-independent)
    bias = g["bias_rmse_3d_m"].to_numpy(dtype=float) if "bias_rmse_3d_m" in g else np.zeros(0)
    row["bias_rmse_3d_m"] = _rms(bias[np.isfinite(bias)])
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
    cut LED beside those over all of them; :data:`MIRROR_COLUMNS` likewise where they have
    ``mirror_images``; ``n_solvable`` and ``fail_rate_solvable`` over the frames with at least
    :data:`SOLVABLE_MIN_LEDS` LEDs whole in view, NaN without ``captured_leds``).  Works
    with ``by=('solver', 'captured_leds')`` or with a ``scene`` column just the same.
    """
    by = [by] if isinstance(by, str) else list(by)
    _require(scored, [*by, "failed", "failure", "pe_m", "ex", "ey", "ez"], "metrics (run score_frames first)")
    rows = []
    if len(scored):
        for key, g in scored.groupby(by, sort=True, dropna=False):
            key = key if isinstance(key, tuple) else (key,)
            rows.append({**dict(zip(by, key)), **_group_metrics(g)})
    subsets = [cols for flag, cols in FRAME_SUBSETS.items() if flag in scored]
    out = pd.DataFrame(rows, columns=[*by, *METRIC_COLUMNS, *(c for cols in subsets for c in cols)])
    out["n_frames"] = out["n_frames"].astype(int)
    for cols in subsets:
        out[cols[0]] = out[cols[0]].astype(int)
    out["n_ok"] = out["n_ok"].astype(int)
    out["n_no_estimate"] = out["n_no_estimate"].astype(int)
    return out.reset_index(drop=True)


# ------------------------------------------------------------------------------ Cramér–Rao bound
# The bound lives in benchmark.score.bound; these names stay importable from here.
from benchmark.score.bound import (GROSS_OUTLIER_MIN_PX, GROSS_OUTLIER_SIGMAS, aggregate_crlb,
                                   centroid_residuals, centroid_sigma, centroid_sigma_by, crlb_position_cov,
                                   crlb_rmse_3d, fisher_information, frame_crlb)


def cut_leds(detections: pd.DataFrame, frame_ids) -> pd.DataFrame:
    """``frame_id, cut_leds``: how many detections with an id each frame of ``frame_ids`` holds
    that are cut by the frame edge (the detections' ``truncated``; 0 where it has none)."""
    d = detections[detections["led_id"] >= 0] if len(detections) else detections
    n = d[d["truncated"].astype(bool)].groupby("frame_id").size() if len(d) else pd.Series(dtype=int)
    fids = pd.Series(list(frame_ids), name="frame_id")
    return pd.DataFrame({"frame_id": fids, "cut_leds": fids.map(n).fillna(0).astype(int)})


def mirror_images(images: pd.DataFrame, frame_ids) -> pd.DataFrame:
    """``frame_id, mirror_images``: how many mirror images of the LEDs switched on each frame of
    ``frame_ids`` shows (rows of ``truth/mirror_images.csv``; 0 where it has none)."""
    n = images.groupby("frame_id").size() if len(images) else pd.Series(dtype=int)
    fids = pd.Series(list(frame_ids), name="frame_id")
    return pd.DataFrame({"frame_id": fids, "mirror_images": fids.map(n).fillna(0).astype(int)})
