"""What the tables hold: their columns, how a cell is shown, and the ranked leaderboard rows.

A column is declared once in :data:`COLUMNS` (key, header, kind) and listed by key in the tables
that show it: :data:`LEADERBOARD_KEYS` (``LEADERBOARD.md``; the page adds a ``scene`` column in
front) and :data:`SUMMARY_METRICS` (each scene's ``summary.md``, after the solver and the LED
count).  A leaderboard row (:func:`leaderboard_rows`) carries every metric either table shows.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from benchmark.report.format import MISSING, fmt_int, fmt_mm, fmt_num, fmt_pct, fmt_sig, short_hash
from benchmark.score import metrics as evaluate

SceneResults = Sequence[tuple[str, pd.DataFrame, Mapping[str, Any]]]
"""``(scene_name, metrics_df, meta)`` per scene: ``metrics_df`` by ``('solver', 'led_count')``,
``meta`` with ``package_version`` and ``dataset_hash`` (also accepted: ``version``,
``dataset_sha256``, ``hash``); any other plain entry of ``meta`` is listed under the scene."""

RANKING_NOTE = ("Ranked within each scene by RMSE_3D at the scene's largest LED count (lower first; "
                "a solver with no successful frame ranks last), ties broken by failure rate, then "
                "by name. RMSE_3D, median and p90 are over the frames that did not fail; a frame fails "
                "when the solver gives up, gives no estimate, or lands more than the failure "
                "threshold from the truth (a wrong root), and the failure rate counts those. "
                "RMSE_3D eq.2 is the study's eq. 2 exactly: over every frame with an estimate, wrong "
                "roots included (the figure to set beside the study's); 'no estimate' counts the "
                "frames that have none. "
                "CRLB_3D is the Cramér–Rao bound on the position RMSE of an unbiased camera-only "
                "solver for the same frames: the true camera and LED positions, the full 6-DoF pose, "
                "and each blob's centroid noise (its 2×2 covariance) as the render measured it. "
                "efficiency = CRLB_3D / RMSE_3D (1 is the physical limit), both over the frames whose "
                "every LED used has a measured noise (a panel cut by the frame edge has none). The bound leaves out "
                "what is not noise: the detector's bias (each blob's mean centroid is not the "
                "projection of the LED's centre; 'bias' is the position error that alone causes) "
                "and, on the realistic track, the calibration and survey errors of the camera and "
                "map the solvers are told. A solver with more than the bearings (the IMU's prior) "
                "or a root rule (3 LEDs) may show an efficiency above 1.")


@dataclass(frozen=True)
class Column:
    """A table column: ``key`` in the metrics table / leaderboard row, ``label`` its header, and
    ``kind`` how a value is shown: ``text``, ``num`` (as is), ``int``, ``mm`` (metres shown in
    millimetres), ``pct`` (a fraction), ``eff`` (2 decimals), ``ms`` (3 significant figures) or
    ``hash`` (a dataset hash, shortened)."""
    key: str
    label: str
    kind: str

    @property
    def is_text(self) -> bool:
        return self.kind in ("text", "hash")

    def header(self, units: bool = True) -> str:
        """The label, with `` (mm)`` after a length where ``units``."""
        return f"{self.label} (mm)" if units and self.kind == "mm" else self.label

    def text(self, v: Any) -> str:
        """The value as shown (a hash shortened, without mark-up)."""
        return _SHOW[self.kind](v)


_SHOW = {"text": lambda v: "" if isinstance(v, float) and v != v else str(v), "num": str, "int": fmt_int, "mm": fmt_mm, "pct": fmt_pct,
         "eff": fmt_num, "ms": fmt_sig, "hash": lambda v: short_hash(str(v))}

COLUMNS: dict[str, Column] = {c.key: c for c in (
    Column("scene", "scene", "text"), Column("rank", "rank", "num"), Column("solver", "solver", "text"),
    Column("led_count", "LEDs", "num"), Column("n_frames", "frames", "int"),
    Column("fail_rate", "failed", "pct"),
    Column("n_solvable", "solvable frames", "int"),
    Column("fail_rate_solvable", "failed of solvable", "pct"),
    Column("rmse_x_m", "RMSE_x", "mm"), Column("rmse_y_m", "RMSE_y", "mm"), Column("rmse_z_m", "RMSE_z", "mm"),
    Column("rmse_3d_m", "RMSE_3D", "mm"), Column("rmse_eq2_3d_m", "RMSE_3D eq.2", "mm"),
    Column("n_no_estimate", "no estimate", "int"), Column("median_m", "median", "mm"), Column("p90_m", "p90", "mm"),
    Column("max_m", "max", "mm"), Column("crlb_rmse_3d_m", "CRLB_3D", "mm"),
    Column("efficiency", "efficiency", "eff"), Column("n_bound_frames", "frames bounded", "int"),
    Column("bound_note", "bound", "text"),
    Column("bias_rmse_3d_m", "bias", "mm"),
    Column("median_time_ms", "time (ms)", "ms"),
    Column("package_version", "version", "text"), Column("dataset_hash", "dataset", "hash"),
    Column("n_cut_frames", "frames with a cut LED", "int"),
    Column("rmse_3d_uncut_m", "RMSE_3D without them", "mm"),
    Column("fail_rate_uncut", "failed without them", "pct"),
    Column("n_mirror_frames", "frames with a mirror image", "int"),
    Column("rmse_3d_unmirrored_m", "RMSE_3D without them", "mm"),
    Column("fail_rate_unmirrored", "failed without them", "pct"),
)}

LEADERBOARD_KEYS = ("rank", "solver", "led_count", "rmse_3d_m", "rmse_x_m", "rmse_y_m", "rmse_z_m",
                    "median_m", "p90_m", "fail_rate", "fail_rate_solvable", "rmse_eq2_3d_m", "n_no_estimate", "crlb_rmse_3d_m",
                    "efficiency", "bound_note", "bias_rmse_3d_m", "median_time_ms", "package_version",
                    "dataset_hash")
PAGE_KEYS = ("scene", *LEADERBOARD_KEYS)
SUMMARY_METRICS = ("n_frames", "fail_rate", "n_solvable", "fail_rate_solvable", "rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_3d_m", "median_m",
                   "p90_m", "max_m", "rmse_eq2_3d_m", "n_no_estimate", "crlb_rmse_3d_m", "efficiency",
                   "n_bound_frames", "bias_rmse_3d_m", "n_cut_frames", "rmse_3d_uncut_m", "n_mirror_frames",
                   "rmse_3d_unmirrored_m", "median_time_ms")
#: a scene's frames that hold a cut LED or a mirror image of one, and the results without them
#: (:data:`benchmark.score.metrics.FRAME_SUBSETS`), where its metrics have them: the leaderboard's
#: second table of the scene, beside the solver's RMSE_3D and failure rate over every frame
SUBSET_KEYS = ("solver", "rmse_3d_m", "fail_rate", "n_cut_frames", "rmse_3d_uncut_m", "fail_rate_uncut",
               "n_mirror_frames", "rmse_3d_unmirrored_m", "fail_rate_unmirrored")

_ROW_IDENTITY = ("scene", "rank", "solver", "led_count", "package_version", "dataset_hash")
ROW_METRICS = tuple(dict.fromkeys(
    [*SUMMARY_METRICS, *(k for k in (*LEADERBOARD_KEYS, *SUBSET_KEYS) if k not in _ROW_IDENTITY)]))


def columns(keys: Sequence[str]) -> list[Column]:
    return [COLUMNS[k] for k in keys]


# ------------------------------------------------------------------------------- a scene's meta
_VERSION_KEYS = ("package_version", "version")
_HASH_KEYS = ("dataset_hash", "dataset_sha256", "hash")


def _first(meta: Mapping[str, Any], keys: Sequence[str]) -> str:
    for k in keys:
        v = meta.get(k)
        if v not in (None, ""):
            return str(v)
    return MISSING


def meta_version(meta: Mapping[str, Any]) -> str:
    return _first(meta, _VERSION_KEYS)


def meta_hash(meta: Mapping[str, Any]) -> str:
    return _first(meta, _HASH_KEYS)


def meta_extras(meta: Mapping[str, Any]) -> list[str]:
    """The other plain entries of a scene's meta, as ``key: value``."""
    return [f"{k}: {v}" for k, v in meta.items()
            if k not in (*_VERSION_KEYS, *_HASH_KEYS, "fail_threshold_m")   # shown in words
            and isinstance(v, (str, int, float)) and not isinstance(v, bool)]


# ----------------------------------------------------------------------------------- ranking
def ranked(m: pd.DataFrame, led_count: Any) -> pd.DataFrame:
    """The rows of ``m`` at ``led_count``, best first: RMSE_3D (none last), fail rate, name."""
    top = m[m["led_count"] == led_count].copy()
    top["_r"] = top["rmse_3d_m"].astype(float).fillna(np.inf)
    top["_f"] = top["fail_rate"].astype(float).fillna(np.inf)
    top["_s"] = top["solver"].astype(str)
    return top.sort_values(["_r", "_f", "_s"], kind="stable")


def leaderboard_rows(scene_results: SceneResults) -> list[dict[str, Any]]:
    """Every scene × solver at the scene's largest LED count, ranked within the scene (see the
    package's docstring), as plain dicts (numbers in metres, rates as fractions)."""
    out: list[dict[str, Any]] = []
    for scene, m, meta in scene_results:
        if not len(m):
            continue
        evaluate._require(m, ("solver", "led_count", "rmse_3d_m", "fail_rate"), f"metrics of {scene}")
        kmax = m["led_count"].max()
        version, dhash = meta_version(meta), meta_hash(meta)
        for rank, (_, r) in enumerate(ranked(m, kmax).iterrows(), start=1):
            row = {"scene": str(scene), "rank": rank, "solver": str(r["solver"]), "led_count": int(kmax)}
            for c in ROW_METRICS:
                row[c] = r[c] if c in r else float("nan")
            row["package_version"], row["dataset_hash"] = version, dhash
            out.append(row)
    return out
