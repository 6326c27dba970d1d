"""A scene's figures (PNG): RMSE against the LED count, the PE map per solver, the PE CDF.

Every figure is saved with fixed metadata (no software version, no timestamp) at a fixed DPI, so
the same inputs give the same bytes; :func:`draw_plots` draws them in a pool of forked workers.
"""
from __future__ import annotations

import io
import math
import os
import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.cm  # noqa: E402
import matplotlib.colors  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from benchmark.core import proc  # noqa: E402
from benchmark.core.lifetime import die_with_parent  # noqa: E402
from benchmark.core.names import safe_name  # noqa: E402
from benchmark.data.store import atomic_write  # noqa: E402
from benchmark.score import metrics as evaluate

RMSE_PNG = "rmse_vs_leds.png"
CDF_PNG = "pe_cdf.png"
PE_MAP_PREFIX = "pe_map_"

_PNG_META = {"Software": None}
_DPI = 110


def pe_map_png(solver: str) -> str:
    return f"{PE_MAP_PREFIX}{safe_name(solver)}.png"


def save_png(fig, path: Path) -> Path:
    """Save and close ``fig`` as ``path``, atomically, with fixed metadata."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, metadata=_PNG_META)
    plt.close(fig)
    atomic_write(path, buf.getvalue())
    return Path(path)


def _figure_grid(nrows: int, ncols: int, width: float, height: float, *, left: float, right: float,
                 bottom: float, top: float, wspace: float, hspace: float, **subplot_kw):
    """A figure of ``width`` × ``height`` inches with a grid of axes whose margins and gaps are
    given in inches.  A fixed layout because constrained_layout measured every text of the figure
    again on each save: more than half of a plot's time (0.6 of the 1.1 s of a PE map)."""
    cell_w = (width - left - right - (ncols - 1) * wspace) / ncols
    cell_h = (height - bottom - top - (nrows - 1) * hspace) / nrows
    fig = plt.figure(figsize=(width, height))
    gs = fig.add_gridspec(nrows, ncols, left=left / width, right=1 - right / width, bottom=bottom / height,
                          top=1 - top / height, wspace=wspace / cell_w, hspace=hspace / cell_h)
    return fig, gs.subplots(squeeze=False, **subplot_kw)


def _solver_colors(solvers: Sequence[str]) -> dict[str, Any]:
    cmap = plt.get_cmap("tab10")
    return {s: cmap(i % 10) for i, s in enumerate(sorted(map(str, solvers)))}


def _of_solver(df: pd.DataFrame, solver: str) -> pd.DataFrame:
    return df[df["solver"].astype(str) == str(solver)]


# ----------------------------------------------------------------------------- RMSE vs LEDs
def _crlb_curve(scored: pd.DataFrame, col: str) -> pd.Series:
    """The solver-independent bound per LED count: RMS over every frame (once) with a bound."""
    if col not in scored or "led_count" not in scored:
        return pd.Series(dtype=float)
    f = scored.drop_duplicates("frame_id") if "frame_id" in scored else scored
    f = f[~np.isnan(f[col].to_numpy(dtype=float))]
    return f.groupby("led_count")[col].apply(lambda s: evaluate._rms(s.to_numpy(dtype=float))).sort_index()


def _scale_y(ax, vals: list[np.ndarray]) -> None:
    """Log scale where the values span more than a decade, else linear from 0."""
    v = np.concatenate(vals) if vals else np.zeros(0)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size and v.max() / v.min() > 10:
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda t, _: f"{t:g}"))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.FuncFormatter(
            lambda t, _: f"{t:g}" if f"{t:.0e}"[0] in "25" else ""))
    else:
        ax.set_ylim(bottom=0)


def _rmse_panel(ax, scored, metrics_df, solvers, colors, col: str, bcol: str) -> None:
    vals = []
    for s in solvers:
        m = _of_solver(metrics_df, s).sort_values("led_count")
        y = m[col].to_numpy(dtype=float) * 1e3
        ax.plot(m["led_count"], y, marker="o", lw=1.8, color=colors[s], label=s)
        vals.append(y)
    b = _crlb_curve(scored, bcol)
    if len(b):
        yb = b.to_numpy(dtype=float) * 1e3
        ax.plot(b.index, yb, ls="--", color="black", lw=1.5, marker="_", ms=10,
                label="CRLB (camera-only limit)")
        vals.append(yb)
    _scale_y(ax, vals)


def plot_rmse_vs_leds(scored: pd.DataFrame, metrics_df: pd.DataFrame, scene_name: str, path: Path) -> Path:
    """RMSE_x, RMSE_y, RMSE_z and RMSE_3D against the number of LEDs switched on, one line per
    solver, with the Cramér–Rao bound (the study's Fig. 5)."""
    panels = [("rmse_x_m", "crlb_x_m", "RMSE$_x$"), ("rmse_y_m", "crlb_y_m", "RMSE$_y$"),
              ("rmse_z_m", "crlb_z_m", "RMSE$_z$"), ("rmse_3d_m", "crlb_rmse_3d_m", "RMSE$_{3D}$")]
    solvers = sorted(metrics_df["solver"].astype(str).unique()) if len(metrics_df) else []
    colors = _solver_colors(solvers)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), sharex=True, constrained_layout=True)
    counts = sorted(int(c) for c in metrics_df["led_count"].unique()) if len(metrics_df) else []
    for ax, (col, bcol, label) in zip(axes.ravel(), panels):
        _rmse_panel(ax, scored, metrics_df, solvers, colors, col, bcol)
        ax.set_title(label)
        ax.set_ylabel(f"{label} (mm)")
        ax.grid(True, which="both", alpha=0.3)
        if counts:
            ax.set_xticks(counts)
    for ax in axes[1]:
        ax.set_xlabel("LEDs switched on")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=min(5, len(handles)), frameon=False)
    fig.suptitle(f"{scene_name}: position RMSE against the number of LEDs (successful frames)")
    return save_png(fig, path)


# ------------------------------------------------------------------------------------ PE map
def _is_full_grid(x: np.ndarray, y: np.ndarray) -> bool:
    ux, uy = np.unique(np.round(x, 9)), np.unique(np.round(y, 9))
    pairs = {(a, b) for a, b in zip(np.round(x, 9), np.round(y, 9))}
    return len(ux) >= 2 and len(uy) >= 2 and len(pairs) == len(x) == len(ux) * len(uy)


def _edges(u: np.ndarray) -> np.ndarray:
    mid = (u[1:] + u[:-1]) / 2
    return np.concatenate([[u[0] - (mid[0] - u[0])], mid, [u[-1] + (u[-1] - mid[-1])]])


def _pe_per_point(dk: pd.DataFrame, key) -> pd.DataFrame:
    """Per test point: its position, the RMS of its PE over its successful frames, and whether
    every frame there failed."""
    rows = []
    for _, g in dk.groupby(key, sort=True):
        good = g[~g["failed"].astype(bool)]
        rows.append({"x": g["true_x_m"].mean(), "y": g["true_y_m"].mean(),
                     "pe": evaluate._rms(good["pe_m"].to_numpy(dtype=float)),
                     "all_failed": len(good) == 0})
    return pd.DataFrame(rows, columns=["x", "y", "pe", "all_failed"])


def _pe_panel(ax, p: pd.DataFrame, norm, cmap) -> None:
    """One LED count's PE map: cells on a full grid, dots otherwise, red crosses where every
    frame failed, values written in when there are few points."""
    x, y = p["x"].to_numpy(dtype=float), p["y"].to_numpy(dtype=float)
    pe = p["pe"].to_numpy(dtype=float) * 1e3
    bad = p["all_failed"].to_numpy(dtype=bool)
    if len(p) and _is_full_grid(x, y):
        ux, uy = np.unique(np.round(x, 9)), np.unique(np.round(y, 9))
        Z = np.full((len(uy), len(ux)), np.nan)
        for xi, yi, v in zip(np.round(x, 9), np.round(y, 9), pe):
            Z[np.searchsorted(uy, yi), np.searchsorted(ux, xi)] = v
        ax.pcolormesh(_edges(ux), _edges(uy), np.ma.masked_invalid(Z), cmap=cmap, norm=norm,
                      edgecolors="white", linewidth=0.5)
    else:
        ax.scatter(x[~bad], y[~bad], c=pe[~bad], cmap=cmap, norm=norm, s=320, edgecolors="k")
    if bad.any():
        ax.scatter(x[bad], y[bad], marker="x", color="red", s=90, lw=2.5)
    if len(p) <= 36:
        for xi, yi, v, b in zip(x, y, pe, bad):
            if not b and np.isfinite(v):
                txt = f"{v:.0f}" if v >= 10 else f"{v:.1f}" if v >= 1 else f"{v:.2f}"
                ax.annotate(txt, (xi, yi), ha="center", va="center", fontsize=8,
                            color="white" if norm(v) < 0.6 else "black")


def _pe_norm(per: dict[int, pd.DataFrame]) -> matplotlib.colors.Normalize:
    """One colour scale for every panel: 0 to the largest PE (mm)."""
    pes = np.concatenate([p["pe"].to_numpy(dtype=float) for p in per.values()]) if per else np.zeros(0)
    pes = pes[np.isfinite(pes)] * 1e3
    vmax = float(np.max(pes)) if pes.size and np.max(pes) > 0 else 1.0
    return matplotlib.colors.Normalize(vmin=0.0, vmax=vmax)


def plot_pe_map(scored: pd.DataFrame, solver: str, scene_name: str, path: Path,
                room_size_m: Sequence[float] | None = None) -> Path:
    """PE over the room's floor, one panel per LED count (the study's Fig. 4).

    Each test point shows the RMS of its PE over its successful frames (mm); a point whose every
    frame failed is a red cross.  Poses on a full grid are drawn as cells, others as dots.
    """
    d = _of_solver(scored, solver)
    counts = sorted(int(c) for c in d["led_count"].unique())
    n = max(1, len(counts))
    ncols = min(4, n)
    nrows = math.ceil(n / ncols)
    width, height = max(6.5, 3.4 * ncols + 1.2), 3.3 * nrows + 1.0
    bottom, top = 0.55, 0.8                      # inches: the x labels; the title, two lines at most
    fig, axes = _figure_grid(nrows, ncols, width, height, left=0.7, right=1.3, bottom=bottom, top=top,
                             wspace=0.8, hspace=0.75)
    key = "pose_id" if "pose_id" in d else ["true_x_m", "true_y_m"]
    per = {k: _pe_per_point(d[d["led_count"] == k], key) for k in counts}
    norm = _pe_norm(per)
    cmap = plt.get_cmap("viridis")
    for i, ax in enumerate(axes.ravel()):
        if i >= len(counts):
            ax.set_axis_off()
            continue
        _pe_panel(ax, per[counts[i]], norm, cmap)
        if room_size_m is not None:
            ax.set_xlim(0, float(room_size_m[0]))
            ax.set_ylim(0, float(room_size_m[1]))
        ax.set_aspect("equal")
        ax.set_title(f"{counts[i]} LEDs", y=1.0)   # where it goes anyway, without measuring the axes
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    # the colour bar in the right margin, 90 % of the panels' height
    grid_h = 1 - (bottom + top) / height
    cax = fig.add_axes((1 - 1.05 / width, bottom / height + 0.05 * grid_h, 0.18 / width, 0.9 * grid_h))
    fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax,
                 label="positioning error PE (mm)")
    any_bad = any(p["all_failed"].astype(bool).any() for p in per.values())
    fig.suptitle(f"{scene_name}: PE over the floor, solver {solver}"
                 + ("\n(red ×: every frame at that point failed)" if any_bad else ""))
    return save_png(fig, path)


# ---------------------------------------------------------------------------------- PE CDF
def _cdf_curve(ax, g: pd.DataFrame, lo: float, color, label: str) -> None:
    """One solver's CDF: a frame it gave up on, or with no estimate, never reaches the curve."""
    pe = g["pe_m"].to_numpy(dtype=float) * 1e3
    usable = g["failure"].isin(["", "wrong_root"]).to_numpy() if "failure" in g else ~g["failed"].to_numpy(bool)
    pe = np.where(usable & np.isfinite(pe), pe, np.inf)
    pe = np.sort(np.maximum(pe, lo))
    frac = np.arange(1, len(pe) + 1) / len(pe)
    fin = np.isfinite(pe)
    ax.step(np.concatenate([[lo], pe[fin]]), np.concatenate([[0.0], frac[fin]]), where="post",
            color=color, lw=1.8, label=label)


def plot_pe_cdf(scored: pd.DataFrame, scene_name: str, path: Path,
                fail_threshold_m: float | None = None) -> Path:
    """The cumulative distribution of PE per solver: every frame, and at the largest LED count.

    A frame the solver gave up on, or with no estimate, never reaches the curve (it counts as an
    infinite error), so a curve's plateau below 1 shows its failure rate; a wrong root counts at its
    actual PE, beyond the failure threshold (the dotted line).
    """
    solvers = sorted(scored["solver"].astype(str).unique())
    colors = _solver_colors(solvers)
    kmax = int(scored["led_count"].max()) if len(scored) else 0
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True, constrained_layout=True)
    pos = scored["pe_m"].to_numpy(dtype=float)
    pos = pos[np.isfinite(pos) & (pos > 0)] * 1e3
    lo = max(float(pos.min()) * 0.8, 1e-6) if pos.size else 1e-3
    hi = float(pos.max()) * 1.25 if pos.size else 1.0
    for ax, (title, sel) in zip(axes, [("all frames", slice(None)), (f"{kmax} LEDs", kmax)]):
        d = scored if isinstance(sel, slice) else scored[scored["led_count"] == sel]
        for s in solvers:
            g = _of_solver(d, s)
            if len(g):
                _cdf_curve(ax, g, lo, colors[s], s)
        if fail_threshold_m is not None:
            ax.axvline(fail_threshold_m * 1e3, color="grey", ls=":", lw=1.2, label="failure threshold")
        ax.set_xscale("log")
        ax.set_xlim(lo, max(hi, (fail_threshold_m or 0) * 1e3 * 1.25))
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("positioning error PE (mm)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("fraction of frames with PE ≤ x")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[0].legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{scene_name}: cumulative distribution of the positioning error")
    return save_png(fig, path)


# ------------------------------------------------------------------------- a scene's plots
@dataclass(frozen=True)
class Plot:
    """One PNG of a scene's report: its file name, its heading in ``summary.md``, and the call
    that draws it (``fn(*args)`` writes the file and returns its path)."""
    file: str
    title: str
    fn: Callable[..., Path]
    args: tuple


def scene_plots(scored: pd.DataFrame, metrics_df: pd.DataFrame, scene_name: str, out: Path,
                room_size_m: Sequence[float] | None, fail_threshold_m: float) -> list[Plot]:
    """The plots of a scene's report, in the order ``summary.md`` lists them."""
    plots: list[Plot] = []
    if len(metrics_df) and "led_count" in metrics_df:
        plots.append(Plot(RMSE_PNG, "RMSE against LED count (cf. the study's Fig. 5)", plot_rmse_vs_leds,
                          (scored, metrics_df, scene_name, out / RMSE_PNG)))
    if len(scored):
        plots.append(Plot(CDF_PNG, "Cumulative distribution of PE", plot_pe_cdf,
                          (scored, scene_name, out / CDF_PNG, fail_threshold_m)))
        for s in sorted(scored["solver"].astype(str).unique()):
            name = pe_map_png(s)
            mine = _of_solver(scored, s)                     # only its rows go to the worker
            plots.append(Plot(name, f"PE over the floor, {s} (cf. the study's Fig. 4)", plot_pe_map,
                              (mine, s, scene_name, out / name, room_size_m)))
    return plots


def draw_plots(plots: Sequence[Plot]) -> list[Path]:
    """Draw ``plots``, returning their paths in order.  A plot is 0.3–1 s of single-threaded
    matplotlib and a scene has one PE map per solver, so with more than one CPU they are drawn in
    forked worker processes (same bytes: Agg is deterministic).  Where fork is unavailable they are
    drawn here: a spawned worker would spend longer importing matplotlib and pandas than most
    plots take; likewise in a daemonic process, which may not start workers."""
    workers = min(proc.cores(), len(plots))
    if workers < 2 or "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return [p.fn(*p.args) for p in plots]
    # a worker dies with this process (SIGKILL included): an idle or busy one would outlive it
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"), initializer=die_with_parent,
                             initargs=(os.getpid(),)) as ex:
        futures = [ex.submit(p.fn, *p.args) for p in plots]
        try:
            return [f.result() for f in futures]
        except BaseException:
            ex.shutdown(wait=True, cancel_futures=True)
            raise
