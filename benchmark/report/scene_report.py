"""A scene's report folder: its CSV tables, its plots and its ``summary.md``."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from benchmark.data.store import atomic_write
from benchmark.report.format import csv_text
from benchmark.report.markdown import summary_md
from benchmark.report.plots import draw_plots, scene_plots
from benchmark.score import metrics as evaluate

PER_FRAME_ORDER = ("solver", "frame_id", "pose_id", "led_count", "captured_leds", "ok", "failed",
                   "failure", "reason", "x_m", "y_m", "z_m", "true_x_m", "true_y_m", "true_z_m",
                   "ex", "ey", "ez", "pe_m", "time_ms", "qw", "qx", "qy", "qz", "true_qw", "true_qx",
                   "true_qy", "true_qz")
"""The first columns of ``per_frame.csv``; any others follow in their own order."""


def _per_frame(scored: pd.DataFrame) -> pd.DataFrame:
    cols = [c for c in PER_FRAME_ORDER if c in scored.columns]
    cols += [c for c in scored.columns if c not in cols]
    return scored[cols].sort_values([c for c in ("solver", "led_count", "frame_id") if c in cols], kind="stable")


def _write_csv(path: Path, df: pd.DataFrame) -> Path:
    atomic_write(path, csv_text(df))
    return path


def write_scene_report(scored: pd.DataFrame, metrics_df: pd.DataFrame, scene_name: str,
                       out_dir: str | Path, room_size_m: Sequence[float] | None = None,
                       fail_threshold_m: float = evaluate.DEFAULT_FAIL_THRESHOLD_M) -> list[Path]:
    """Write a scene's tables and plots into ``out_dir``; returns the paths written.

    ``scored``: :func:`evaluate.score_frames` output (with the optional CRLB columns);
    ``metrics_df``: :func:`evaluate.metrics` by ``('solver', 'led_count')``;
    ``room_size_m``: (width, depth[, height]) to draw the PE map over the whole floor.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [_write_csv(out / "metrics.csv", metrics_df), _write_csv(out / "per_frame.csv", _per_frame(scored))]
    by_cap = None
    if "captured_leds" in scored.columns and len(scored):
        by_cap = evaluate.metrics(scored, by=("solver", "captured_leds"))
        written.append(_write_csv(out / "metrics_by_captured.csv", by_cap))

    plots = scene_plots(scored, metrics_df, scene_name, out, room_size_m, fail_threshold_m)
    written += draw_plots(plots)

    n_frames = scored["frame_id"].nunique() if "frame_id" in scored else len(scored)
    solvers = sorted(scored["solver"].astype(str).unique()) if len(scored) else []
    md = summary_md(scene_name, n_frames, solvers, fail_threshold_m, metrics_df, by_cap, plots)
    atomic_write(out / "summary.md", md)
    return written + [out / "summary.md"]
