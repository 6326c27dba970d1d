"""``results/``: regenerate the leaderboards, and check that the committed figures are reproduced.

:func:`leaderboard` renders what is missing, evaluates every built-in solver on each scene of
:data:`LEADERBOARD_SCENES` and ranks them; :func:`check_leaderboard` regenerates into a temporary
folder and lists, through :func:`compare_results`, every figure that differs from ``results/``
(``occbench leaderboard --check``, which then exits 3).
"""
from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd
import yaml

from benchmark.core.exceptions import SceneError, UsageError
from benchmark.data.store import atomic_write
from benchmark.run.evaluation import run
from benchmark.scene import SCENES_DIR, load_scene

SUITE_FILE = SCENES_DIR / "suite.yaml"


@dataclass(frozen=True)
class SuiteEntry:
    scene: str
    seed: int
    mode: str


@dataclass(frozen=True)
class Suite:
    name: str
    version: str
    entries: tuple[SuiteEntry, ...]

    @property
    def label(self) -> str:
        """How every table names the suite: ``name version``."""
        return f"{self.name} {self.version}"

    @property
    def scenes(self) -> tuple[str, ...]:
        return tuple(e.scene for e in self.entries)


def load_suite(path: str | Path = SUITE_FILE) -> Suite:
    """The leaderboard's suite file, checked: every entry names a scene, its seed and its mode."""
    path = Path(path)
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    if not isinstance(data, dict) or set(data) != {"suite", "version", "scenes"}:
        raise SceneError(f"{path}: needs exactly the keys suite, version, scenes")
    entries = []
    for i, e in enumerate(data["scenes"] or []):
        if not isinstance(e, dict) or set(e) != {"scene", "seed", "mode"} or e["mode"] not in ("oracle", "decoded"):
            raise SceneError(f"{path}: scenes[{i}] needs scene, seed and mode (oracle or decoded)")
        entries.append(SuiteEntry(str(e["scene"]), int(e["seed"]), str(e["mode"])))
    return Suite(str(data["suite"]), str(data["version"]), tuple(entries))


SUITE = load_suite()
LEADERBOARD_SCENES = SUITE.scenes


def _entry(name: str) -> SuiteEntry | None:
    return next((e for e in SUITE.entries if e.scene == name), None)


def run_suite_scene(name: str, results: Path, data: Path, progress: bool) -> None:
    """Render and evaluate one scene as the suite pins it (its seed checked, its mode), and record
    the suite's name and version in the scene's ``meta.json``."""
    scene, entry = load_scene(name), _entry(name)
    if entry is not None and scene.seed != entry.seed:
        raise SceneError(f"{SUITE_FILE}: {name}: the suite pins seed {entry.seed}, the scene file has "
                         f"{scene.seed}; change one of them and bump the suite's version")
    run(scene, results / name, dataset=data / name, progress=progress,
        mode=entry.mode if entry else None)
    if entry is not None:
        meta_path = results / name / "meta.json"
        meta = json.loads(meta_path.read_text())
        meta["suite"] = SUITE.label
        atomic_write(meta_path, json.dumps(meta, indent=1, sort_keys=True) + "\n")
# --check tolerance: the renders are seeded, so a rerun on the same kind of machine gives the same
# bytes; across CPUs Mitsuba's floating point may differ in the last bits, which can move a
# centroid slightly.  Errors must agree to 2 % or 0.2 mm, rates exactly.
CHECK_RTOL, CHECK_ATOL_M = 0.02, 2e-4
# Wall-clock figures differ from run to run: never compared.
CHECK_IGNORED = frozenset({"median_time_ms", "mean_time_ms", "time_ms"})


def leaderboard(results: str | Path = "results", data: str | Path = "data",
                scenes: Sequence[str] | None = None, *, render: bool = True, progress: bool = True) -> Path:
    """Regenerate results/<scene>/ for each scene (rendering what is missing) and the leaderboards."""
    from benchmark import report  # Matplotlib: only when a leaderboard is written

    results, data = Path(results), Path(data)
    names = list(scenes) if scenes else list(LEADERBOARD_SCENES)
    if render:
        for name in names:
            run_suite_scene(name, results, data, progress)
    others = {q.parent.name for q in results.glob("*/metrics.csv")} - set(LEADERBOARD_SCENES)
    ranked = list(LEADERBOARD_SCENES) + sorted(others)
    rows = []
    for name in ranked:
        mpath = results / name / "metrics.csv"
        if not mpath.exists():
            continue
        meta_path = results / name / "meta.json"
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        rows.append((name, pd.read_csv(mpath), meta))
    if not rows:
        raise UsageError(f"{results}: no scene results to rank; run `occbench leaderboard` to make them")
    report.write_leaderboard(rows, results / "LEADERBOARD.md")
    report.write_index_html(rows, results / "index.html")
    return results / "LEADERBOARD.md"


def compare_results(expected: Path, actual: Path, scenes: Sequence[str]) -> list[str]:
    """Figures of ``expected`` (committed results/) that ``actual`` (a fresh run) does not reproduce."""
    problems = []
    for name in scenes:
        a_path, b_path = expected / name / "metrics.csv", actual / name / "metrics.csv"
        if not a_path.exists():
            problems.append(f"{a_path}: missing from the committed results")
            continue
        a, b = pd.read_csv(a_path), pd.read_csv(b_path)
        key = [c for c in ("solver", "led_count") if c in a.columns]
        if list(a.columns) != list(b.columns):
            problems.append(f"{a_path}: columns differ from a fresh run ({', '.join(b.columns)})")
            continue
        m = a.merge(b, on=key, how="outer", suffixes=("", "_new"), indicator=True)
        for r in m[m["_merge"] != "both"].itertuples():
            problems.append(f"{a_path}: row {tuple(getattr(r, k) for k in key)} is "
                            f"{'only in the committed file' if r._merge == 'left_only' else 'new in a fresh run'}")
        m = m[m["_merge"] == "both"]
        for col in a.columns:
            if col in key or col in CHECK_IGNORED or not pd.api.types.is_numeric_dtype(a[col]):
                continue
            x, y = m[col].to_numpy(float), m[f"{col}_new"].to_numpy(float)
            atol = CHECK_ATOL_M if col.endswith("_m") else 1e-9
            bad = ~(np.isclose(x, y, rtol=CHECK_RTOL, atol=atol) | (np.isnan(x) & np.isnan(y)))
            for i in np.nonzero(bad)[0]:
                where = ", ".join(f"{k}={m[k].iloc[i]}" for k in key)
                problems.append(f"{a_path}: {col} at {where}: committed {x[i]:.6g}, fresh run {y[i]:.6g}")
    return problems


def check_leaderboard(results: str | Path = "results", data: str | Path | None = None,
                      scenes: Sequence[str] | None = None, progress: bool = True) -> list[str]:
    """Regenerate into a temporary folder and list every figure that differs from ``results``."""
    names = list(scenes) if scenes else list(LEADERBOARD_SCENES)
    with tempfile.TemporaryDirectory(prefix="occbench-check-") as tmp:
        tmp = Path(tmp)
        leaderboard(tmp / "results", Path(data) if data else tmp / "data", names, progress=progress)
        return compare_results(Path(results), tmp / "results", names)
