"""The error budget of a scene (``occbench budget SCENE --out DIR``): each of its error sources
alone, then all of them, every solver on each, in one table and one plot.

What is rendered and what is not: the sources that change only what a solver is told
(``calibration``, ``led_survey``, ``placement``, ``imu``) never re-render.  Their datasets are
*derived*: a dataset folder of its own (its manifest holds its own scene and every file's sha256,
so it verifies like any other) whose images are hard links to the images of the render they share,
and whose told files (camera.json, leds.csv, imu.csv, truth/placement.csv) are written from the
scene as a render would write them.  Only the render-side sources (``led_tilt``, ``motion``) and
the clean scene are rendered, once each (and once more for all of them together when a scene has
both).

Layout of ``DIR``: ``datasets/<source>/`` (rendered or derived), ``runs/<source>/`` (the
evaluator's report), ``budget.csv``, ``budget.png``, ``budget.md`` (the table to read), ``cost.csv`` (seconds per source: render or
derive, evaluate).  A rerun skips every source whose run finished on the same dataset.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Sequence

import pandas as pd

from benchmark.core.exceptions import UsageError
from benchmark.data.store import StorePath
from benchmark.run import outdir
from benchmark.scene import Scene

RENDER_SIDE = ("led_tilt", "motion")
SOLVER_SIDE = ("calibration", "led_survey", "placement", "imu")
IMU_KEYS = ("gravity_bias_sigma_deg", "yaw_bias_sigma_deg", "magnetic_disturbance")
COLUMNS = ["source", "solver", "led_count", "rmse_3d_m", "rmse_x_m", "rmse_y_m", "rmse_z_m", "fail_rate"]
STUDY_SOLVER = "va_ica_paper"


def sources_of(scene: Scene) -> list[str]:
    """The error sources ``scene`` names, in a fixed order."""
    e = scene.errors
    out = [k for k in (*RENDER_SIDE, *SOLVER_SIDE[:3]) if e is not None and getattr(e, k) is not None]
    if any(getattr(scene.imu, k) is not None for k in IMU_KEYS):
        out.append("imu")
    return out


def with_sources(scene: Scene, keep: Sequence[str]) -> Scene:
    """``scene`` with only the sources ``keep`` (the others off); its name says which."""
    e = scene.errors
    errs = {k: (getattr(e, k) if e is not None and k in keep else None)
            for k in (*RENDER_SIDE, *SOLVER_SIDE[:3])}
    imu = scene.imu.model_copy(update={k: (getattr(scene.imu, k) if "imu" in keep else None)
                                       for k in IMU_KEYS})
    errors = e.model_copy(update=errs) if e is not None and any(v is not None for v in errs.values()) else None
    d = scene.model_copy(update={"errors": errors, "imu": imu}).to_dict()
    from benchmark.scene import scene_from_dict
    return scene_from_dict(d, f"{scene.name} ({', '.join(keep) or 'clean'})")


def plan_budget(scene: Scene) -> list[tuple[str, tuple[str, ...], tuple[str, ...]]]:
    """(source, the sources its dataset has, the render-side sources its images have) per row:
    clean, each source alone, all."""
    src = sources_of(scene)
    if not src:
        raise UsageError(f"{scene.name}: the scene names no error source (errors: or the imu biases); "
                         "there is no budget to make")
    rows = [("none", (), ())]
    for s in src:
        rows.append((s, (s,), (s,) if s in RENDER_SIDE else ()))
    if len(src) > 1:
        rows.append(("all", tuple(src), tuple(s for s in src if s in RENDER_SIDE)))
    return rows


def derive_dataset(base: Path, scene: Scene, out: Path) -> Path:
    """The dataset of ``scene`` (whose render-side errors are ``base``'s), made without rendering:
    ``base``'s images (verified) and centroid-noise table hard-linked, every other file written
    from ``scene``.  (The table is a function of the radiance and the true world, which the
    solver-side sources leave as they are.)"""
    from benchmark.data.reader import open_dataset
    from benchmark.data.writer import DatasetWriter
    from benchmark.detect.noise_table import TABLE as NOISE_TABLE
    from benchmark.run.plan import plan
    from benchmark.run.rendering import write_tables

    src = open_dataset(base)
    writer = DatasetWriter(out, scene, resume=True)
    n_shards = src.manifest["meta"].get("shards")
    frames = plan(scene, n_shards)
    for rel, entry in src.manifest["files"].items():
        if (rel.startswith(("images/", "layers/", "shards/")) or rel == NOISE_TABLE) and not writer.done(rel):
            writer.adopt(rel, base / rel, entry)
    if "centroid_noise" in src.manifest.get("meta", {}):
        writer.manifest["meta"]["centroid_noise"] = src.manifest["meta"]["centroid_noise"]
    write_tables(writer, scene, frames)
    writer.commit("complete", poses=len({fr.pose.pose_id for fr in frames}), derived_from=str(base),
                  **({"shards": n_shards} if n_shards else {}))
    return out


def _finished(run_dir: Path, dataset: Path) -> bool:
    try:
        meta = json.loads((run_dir / "meta.json").read_text())
        man = json.loads((dataset / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    from benchmark.data.files import sha256_bytes
    return (run_dir / "metrics.csv").exists() and \
        meta.get("dataset_sha256") == sha256_bytes(json.dumps(man.get("files"), sort_keys=True).encode())


def run_budget(scene: Scene, out: str | Path, *, solvers: Sequence[str] | None = None,
               progress: bool = True, mode: str | None = None) -> pd.DataFrame:
    """Each source alone, then all: write ``budget.csv``, ``budget.png``, ``budget.md`` and
    ``cost.csv``."""
    from tqdm import tqdm

    from benchmark.run.evaluation import evaluate_dataset
    from benchmark.run.rendering import render_dataset

    out = outdir.resolve(out)
    if isinstance(out, StorePath):   # its datasets and runs are resumed in place, file by file
        raise UsageError(f"--out {out}: a budget folder is local; give a folder path (its datasets "
                         "are rendered and resumed there)")
    rows, cost, tables = plan_budget(scene), [], []
    try:       # what an earlier run measured for the sources a rerun skips
        before = {r.source: r._asdict() for r in pd.read_csv(out / "cost.csv").itertuples(index=False)}
    except (OSError, ValueError, pd.errors.EmptyDataError):
        before = {}
    rendered: dict[tuple[str, ...], Path] = {}
    for source, keep, render_side in tqdm(rows, desc=f"budget {scene.name}", unit="source",
                                          disable=not progress):
        sc = with_sources(scene, keep)
        ds, run_dir = out / "datasets" / source, out / "runs" / source
        t0 = time.perf_counter()
        if render_side not in rendered and keep == render_side:
            render_dataset(sc, ds, progress=progress)            # resumes what is done
            rendered[render_side] = ds
            how = "render"
        else:
            base = rendered.get(render_side)
            if base is None:                      # (plan_budget puts every render before its use)
                base = out / "datasets" / ("none" if not render_side else "+".join(render_side))
                render_dataset(with_sources(scene, render_side), base, progress=progress)
                rendered[render_side] = base
            derive_dataset(base, sc, ds)
            how = "derive"
        t1 = time.perf_counter()
        done = _finished(run_dir, ds)
        if not done:
            evaluate_dataset(ds, run_dir, solvers=solvers, mode=mode, progress=progress,
                             against="marked" if "placement" in keep else "rendered")
        t2 = time.perf_counter()
        m = pd.read_csv(run_dir / "metrics.csv")
        tables.append(m.assign(source=source)[COLUMNS])
        cost.append(before[source] if done and source in before else
                    {"source": source, "images": how, "dataset_s": round(t1 - t0, 3),
                     "evaluate_s": round(t2 - t1, 3)})
    table = pd.concat(tables, ignore_index=True)
    from benchmark.data.files import csv_bytes
    from benchmark.data.store import atomic_write
    atomic_write(out / "budget.csv", csv_bytes(table))
    atomic_write(out / "cost.csv", csv_bytes(pd.DataFrame(cost)))
    plot_budget(table, scene.name, out / "budget.png")
    atomic_write(out / "budget.md", budget_markdown(table, scene.name).encode())
    return table


def best_solver(table: pd.DataFrame) -> str:
    """The solver with the lowest RMSE_3D with every source on, at the most LEDs."""
    last = "all" if (table.source == "all").any() else table.source.iloc[-1]
    t = table[table.source == last]
    t = t[t.led_count == t.led_count.max()].sort_values(["rmse_3d_m", "solver"], na_position="last")
    return str(t.solver.iloc[0])


def plot_budget(table: pd.DataFrame, scene_name: str, path: Path) -> Path:
    """RMSE_3D against the number of LEDs, one line per source: for the best solver and the
    study's method, side by side."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from benchmark.report.plots import save_png

    who = [best_solver(table)]
    if (table.solver == STUDY_SOLVER).any() and who[0] != STUDY_SOLVER:
        who.append(STUDY_SOLVER)
    fig, axes = plt.subplots(1, len(who), figsize=(5.5 * len(who), 4.2), squeeze=False,
                             constrained_layout=True)
    for ax, solver in zip(axes[0], who):
        for source, g in table[table.solver == solver].groupby("source", sort=False):
            g = g.sort_values("led_count")
            ax.plot(g.led_count, g.rmse_3d_m * 1e3, marker="o", label=source,
                    lw=2.5 if source == "all" else 1.2)
        ax.set_yscale("log")
        ax.set_xlabel("LEDs switched on")
        ax.set_ylabel("RMSE_3D (mm)")
        best = " (best with every source)" if solver == who[0] else ""
        ax.set_title(f"{scene_name}: {solver}{best}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    return save_png(fig, path)


def budget_markdown(table: pd.DataFrame, scene_name: str) -> str:
    """RMSE_3D per source at the fewest and the most LEDs, for the best solver (with every source
    on) and the study's method; the study's own experimental figures below, apart."""
    from benchmark.report.format import fmt_mm
    from benchmark.report.literature import LITERATURE_NOTE, REPORTED_LITERATURE

    who = list(dict.fromkeys([best_solver(table), STUDY_SOLVER]))
    who = [s for s in who if (table.solver == s).any()]
    lo, hi = int(table.led_count.min()), int(table.led_count.max())
    head = " | ".join(f"{s} @ {n} LEDs" for s in who for n in (lo, hi))
    md = [f"# Error budget: {scene_name}\n",
          "RMSE_3D in mm with each error source alone, then all of them (`occbench budget`; "
          "`budget.csv` has every solver and LED count; — where the solver gave no estimate).\n",
          f"| source | {head} |", "|---|" + "---:|" * (2 * len(who))]
    for source, g in table.groupby("source", sort=False):
        cells = []
        for s in who:
            for n in (lo, hi):
                r = g[(g.solver == s) & (g.led_count == n)]
                cells.append(fmt_mm(r.rmse_3d_m.iloc[0]) if len(r) else "—")
        md.append(f"| {source} | " + " | ".join(cells) + " |")
    exp = [r for r in REPORTED_LITERATURE["results"] if r["setting"].startswith("experiment")]
    md += ["", "Reported in the literature (the study's real room, its method; not measured by "
           "occbench):", ""]
    md += [f"- {r['setting']}, {r['leds']} LEDs: total RMSE {r['total_rmse_cm']} cm" for r in exp]
    md += ["", LITERATURE_NOTE, ""]
    return "\n".join(md)
