"""``occbench evaluate``, ``run`` and ``score``: a dataset's frames solved by every solver, scored,
and reported; :func:`evaluate` is the same for a notebook (``import benchmark``)."""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd
from tqdm import tqdm

from benchmark.core.exceptions import UsageError
from benchmark.core.records import Observation
from benchmark.data.files import sha256_file
from benchmark.data.reader import Dataset
from benchmark.data.store import StorePath, atomic_write, location
from benchmark.run import outdir
from benchmark.run.observe import MODES, _opened, detect_frames, frame_observations, observation_detections
from benchmark.run.rendering import render_dataset
from benchmark.scene import Scene
from benchmark.score import estimates as est_table
from benchmark.score import metrics as scoring
from benchmark.solve import harness
from benchmark.solve.registry import available_solvers

# The imports left inside functions are the heavy ones, made only where they are first needed, so
# that `occbench --help`, `import benchmark` and a validation error answer at once: Mitsuba
# (.render), SciPy (.detect) and Matplotlib (.report).

log = logging.getLogger("occbench")


def scene_evaluation(scene: Scene, mode: str | None = None) -> tuple[str, float]:
    """(mode, fail threshold): ``mode`` if given, else the scene's ``evaluation`` (oracle ids and
    the default threshold where the scene names none)."""
    ev = scene.evaluation
    return (mode or (ev.mode if ev is not None else "oracle"),
            ev.fail_threshold_m if ev is not None else scoring.DEFAULT_FAIL_THRESHOLD_M)


def solver_specs(solvers: Sequence[Any] | None = None) -> list[Any]:
    """What the harness runs for each solver (a name or spec, ``NAME:key=value,...``, or a solver
    object; default: every available solver), each spec checked before any work: a built-in made,
    its options typed; a plug-in file looked up in a throw-away process
    (:func:`benchmark.solve.harness.prepare`)."""
    return harness.prepare(list(solvers) if solvers else list(available_solvers()))


def solve(obs: Sequence[Observation], specs: Sequence[Any], *, timeout_s: float = 10.0,
          progress: bool = True, log_dir: str | Path | None = None) -> pd.DataFrame:
    """Run each solver of ``specs`` (:func:`solver_specs`) over ``obs`` in the harness; their
    estimates as one table (:func:`benchmark.score.estimates.from_results`).  A plug-in file
    (path.py:Class) is never imported here: the harness builds it in its worker process, so that
    its import, constructor or solve may raise, hang or crash and the run records it (failure
    'load', 'timeout', 'crash') and goes on.  A plug-in's output goes to ``log_dir/<name>.log``."""
    with tqdm(total=len(specs) * len(obs), desc="solve", unit="frame", disable=not progress,
              leave=False) as bar:
        results = harness.run_solvers(specs, obs, timeout_s=timeout_s, log_dir=log_dir,
                                      progress=lambda done, _total: bar.update(done - bar.n))
    return est_table.from_results(results)


def score(ds: Dataset, est: pd.DataFrame, dets: pd.DataFrame | None = None, *,
          fail_threshold_m: float = scoring.DEFAULT_FAIL_THRESHOLD_M,
          against: str = "rendered") -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score an estimates table against the ground truth: ``(scored per-frame table, metrics)``
    (:func:`benchmark.score.metrics.score_frames`, :func:`~benchmark.score.metrics.metrics`).

    With ``dets`` (the detections the solvers were given), each frame also gets its Cramér–Rao
    bound (:func:`benchmark.score.bound.frame_bound`): for its own geometry (the LEDs detected with an
    id) and each blob's centroid noise measured by exposing the frame again and again.

    ``against``: score against where the phone was (``rendered``) or against the marked points an
    experiment records (``marked``, ``truth/placement.csv``; the rendered pose where it has none)."""
    gt_pose, _ = ds.truth()
    gt = gt_pose
    if against == "marked" and ds.placement() is not None:
        gt = gt.drop(columns=["x_m", "y_m", "z_m"]).merge(ds.placement(), on="frame_id")
    truth = gt.rename(columns={c: f"true_{c}" for c in ("x_m", "y_m", "z_m", *est_table.QUATERNION)})
    frames = ds.frames.merge(truth, on="frame_id")
    per_frame = est.merge(frames, on="frame_id")
    if dets is not None:
        # each blob's centroid noise measured by repeated exposures (truth/centroid_noise.csv)
        from benchmark.score.bound import frame_bound
        per_frame = per_frame.merge(frame_bound(ds, dets), on="frame_id", how="left")
        if "truncated" in dets:
            per_frame = per_frame.merge(scoring.cut_leds(dets, ds.frames.frame_id), on="frame_id", how="left")
    images = ds.mirror_images()
    if images is not None:
        per_frame = per_frame.merge(scoring.mirror_images(images, ds.frames.frame_id), on="frame_id",
                                    how="left")
    scored = scoring.score_frames(per_frame, fail_threshold_m)
    table = scoring.metrics(scored)
    if dets is not None:
        from benchmark.score.bound import bound_notes
        table["bound_note"] = bound_notes(table) if len(table) else pd.Series(dtype=object)
    return scored, table


def opened_for_scoring(dataset: str | Path | Dataset) -> Dataset:
    """The dataset, its centroid-noise table validated now (the bound reads it after the solve:
    a bad table is refused before minutes of solving, not after)."""
    from benchmark.detect import noise_table
    ds = _opened(dataset)
    noise_table.read_table(ds)
    return ds


def noise_source(scored: pd.DataFrame) -> str:
    """Which centroid noise the scored frames' bound used, in words (for meta.json and the report)."""
    from benchmark.score.bound import SIGMA_SOURCES
    got = sorted(set(scored["sigma_source"].dropna())) if "sigma_source" in scored else []
    return "; ".join(SIGMA_SOURCES.get(k, k) for k in got) or "none (no bound)"


def evaluate(dataset: str | Path | Dataset, solvers: Sequence[Any] | None = None, *,
             estimates: Mapping[str, Mapping[Any, Any]] | None = None,
             observations: Sequence[Observation] | None = None, mode: str | None = None,
             timeout_s: float = 10.0, progress: bool = False) -> pd.DataFrame:
    """Score solvers on ``dataset`` and return the metrics table that ``occbench evaluate`` writes
    (one row per solver and LED count: RMSE per axis and 3-D, median, p90, max, failure rate,
    time, the Cramér–Rao bound and the efficiency).  Nothing is written.

    - ``solvers``: names, ``file.py:Class`` specs or solver objects, run over every frame in the
      harness (failures, crashes and time limits recorded as by the CLI); default: every
      available solver, unless ``estimates`` are given.
    - ``estimates``: your own results, ``{solver name: {frame_id: Estimate}}``.
    - ``observations``: the frames as :func:`observations` gave them (the solvers' inputs and the
      detections the bound is built on); default: detected here in ``mode`` (where not given,
      the scene's ``evaluation.mode``).
    """
    specs = solver_specs(solvers) if solvers or not estimates else []
    ds = opened_for_scoring(dataset)
    mode, threshold = scene_evaluation(ds.scene, mode)
    if observations is None:
        dets = detect_frames(ds, mode, progress)
        obs = frame_observations(ds, dets)
    else:
        obs = list(observations)
        dets = observation_detections(obs)
    tables = [est_table.from_records(name, e) for name, e in (estimates or {}).items()]
    if specs:
        tables.insert(0, solve(obs, specs, timeout_s=timeout_s, progress=progress))
    est = pd.concat(tables, ignore_index=True)
    if est.groupby("solver").frame_id.apply(lambda f: f.duplicated().any()).any():
        raise UsageError("evaluate: a solver name appears twice (in solvers and estimates?)")
    return score(ds, est, dets, fail_threshold_m=threshold)[1]


def evaluate_dataset(dataset: str | Path, out: str | Path, *, solvers: Sequence[str] | None = None,
                     mode: str | None = None, timeout_s: float = 10.0, progress: bool = True,
                     timings: dict[str, float] | None = None, against: str = "rendered") -> pd.DataFrame:
    """Detect, solve with every solver, score and report ``dataset`` into ``out``.

    ``mode`` (and the failure threshold): the scene's ``evaluation`` where not given.
    ``timings``, if given, receives the wall seconds of each stage (``open_s``, ``detect_s``,
    ``solve_s``, ``score_s``, ``report_s``): what ``python -m benchmarks evaluate`` prints.
    ``against``: see :func:`score`."""
    from benchmark import report

    last = time.perf_counter()

    def stage(name: str) -> None:          # the stage that ends now
        nonlocal last
        now = time.perf_counter()
        if timings is not None:
            timings[name] = now - last
        last = now

    specs = solver_specs(solvers)       # every spec checked before any work
    # the run is written into a staging folder that replaces ``out`` in one step at the end:
    # an error, Ctrl-C or kill leaves the previous report as it was
    with outdir.replaced(out, keep=_kept(out, dataset)) as tmp:
        ds = opened_for_scoring(dataset)
        mode, threshold = scene_evaluation(ds.scene, mode)
        stage("open_s")
        dets = detect_frames(ds, mode, progress)
        stage("detect_s")
        atomic_write(tmp / "detections.csv", dets.to_csv(index=False))
        est = solve(frame_observations(ds, dets), specs, timeout_s=timeout_s, progress=progress,
                    log_dir=tmp / "logs")
        stage("solve_s")
        scored, table = score(ds, est, dets, fail_threshold_m=threshold, against=against)
        meta = {"dataset_sha256": ds.sha256, "package_version": ds.manifest.get("package_version"),
                "scene": ds.scene.name, "mode": mode, "fail_threshold_m": threshold,
                **({"scored_against": "marked points"} if against == "marked" else {}),
                "solvers": [s if isinstance(s, str) else s.name for s in specs],
                "bound_noise": noise_source(scored)}
        stage("score_s")
        report.write_scene_report(scored, table, ds.scene.name, tmp, room_size_m=ds.scene.room.size_m,
                                  fail_threshold_m=threshold)
        atomic_write(tmp / outdir.MARKER, json.dumps(meta, indent=1, sort_keys=True) + "\n")
    stage("report_s")
    return table


def _kept(out: Path, dataset: str | Path) -> tuple[str, ...]:
    """The entry of the report folder ``out`` that holds the dataset (``occbench run``'s
    ``OUT/dataset``), kept when the report is replaced; a report cannot replace its dataset."""
    d, o = location(dataset), outdir.resolve(out)
    if isinstance(d, StorePath) or isinstance(o, StorePath):    # a store's dataset or report is in
        return ()                                               # no local report folder
    o, d = o.resolve(), d.resolve()
    if o == d:
        raise UsageError(f"--out {out}: is the dataset folder; choose another --out")
    return (d.relative_to(o).parts[0],) if d.is_relative_to(o) else ()


def run(scene: Scene, out: str | Path, *, solvers: Sequence[str] | None = None, mode: str | None = None,
        progress: bool = True, dataset: str | Path | None = None, **render_kw) -> pd.DataFrame:
    """Render (or resume) the scene's dataset, evaluate every solver, and report into ``out``."""
    out = outdir.resolve(out)
    ds_dir = location(dataset) if dataset else out / "dataset"
    with outdir.held(out):                          # one run at a time, from before the render
        outdir.check_early(out, _kept(out, ds_dir))     # before the render, which may take hours
        render_dataset(scene, ds_dir, progress=progress, **render_kw)
        return evaluate_dataset(ds_dir, out, solvers=solvers, mode=mode, progress=progress)


def score_estimates(dataset: str | Path, estimates: str | Path, out: str | Path,
                    name: str | None = None, *, mode: str | None = None, progress: bool = True) -> pd.DataFrame:
    """Score an external solver's CSV (:func:`benchmark.score.estimates.read_estimates`) and report it
    into ``out`` exactly as :func:`evaluate_dataset` reports a built-in: the same tables and
    columns, the bound built on the LEDs each frame captured (the detector run in ``mode``, as
    evaluate runs it; the scene's ``evaluation.mode`` where not given), ``detections.csv`` and
    ``meta.json``."""
    from benchmark import report

    if mode is not None and mode not in MODES:
        raise UsageError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
    with outdir.replaced(out, keep=_kept(out, dataset)) as tmp:     # one whole report, as evaluate's
        ds = opened_for_scoring(dataset)
        mode, threshold = scene_evaluation(ds.scene, mode)
        est = est_table.read_estimates(estimates, ds.frames.frame_id.tolist())
        est["solver"] = name or Path(estimates).stem
        est["ok"] = est[["x_m", "y_m", "z_m"]].notna().all(axis=1)
        est["reason"] = np.where(est.ok, "", "no estimate")
        est = est[est_table.TABLE_COLUMNS]
        dets = detect_frames(ds, mode, progress)
        atomic_write(tmp / "detections.csv", dets.to_csv(index=False))
        scored, table = score(ds, est, dets, fail_threshold_m=threshold)
        report.write_scene_report(scored, table, ds.scene.name, tmp, room_size_m=ds.scene.room.size_m,
                                  fail_threshold_m=threshold)
        meta = {"dataset_sha256": ds.sha256, "package_version": ds.manifest.get("package_version"),
                "scene": ds.scene.name, "mode": mode, "fail_threshold_m": threshold,
                "solvers": [str(est.solver.iloc[0])], "estimates_sha256": sha256_file(Path(estimates)),
                "bound_noise": noise_source(scored)}
        atomic_write(tmp / outdir.MARKER, json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return table
