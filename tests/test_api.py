"""The Python API (`import benchmark`): docs/api.md's code runs as written, and gives the figures
`occbench evaluate` wrote for the same solver on the same dataset."""
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import benchmark

ROOT = Path(__file__).resolve().parent.parent
FIGURES = ["rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_3d_m", "median_m", "p90_m", "max_m", "fail_rate",
           "n_frames", "crlb_rmse_3d_m", "efficiency"]


def _blocks() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", (ROOT / "docs" / "api.md").read_text(), re.S | re.M)


def _same_figures(table: pd.DataFrame, solver: str, report: pd.DataFrame, as_solver: str) -> None:
    a = table[table.solver == solver].set_index("led_count")[FIGURES]
    b = report[report.solver == as_solver].set_index("led_count")[FIGURES]
    assert len(a) == len(b) == 2
    np.testing.assert_allclose(a.to_numpy(float), b.loc[a.index].to_numpy(float), rtol=1e-9, atol=0)


def test_the_api_example_runs_and_gives_the_clis_figures(ci_small_run, tmp_path, monkeypatch, capsys):
    report, dataset = ci_small_run
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "ci-small").symlink_to(dataset)
    monkeypatch.chdir(tmp_path)                       # the example opens data/ci-small
    blocks = _blocks()
    assert len(blocks) == 2 and len(blocks[0].strip().splitlines()) <= 12
    ns: dict = {"__name__": "api_example"}
    for code in blocks:
        exec(compile(code, str(ROOT / "docs" / "api.md"), "exec"), ns)
    out = capsys.readouterr().out
    assert "mine" in out and "under_the_leds" not in out and "naive" in out
    table = ns["table"]
    assert set(table.solver) == {"mine", "naive"}
    # the notebook loop ran pnp_sqpnp on the observations occbench's evaluate gives it
    _same_figures(table, "mine", pd.read_csv(report / "metrics.csv"), "pnp_sqpnp")
    assert len(ns["obs"]) == len(ns["ds"].frames) == 8
    assert all(isinstance(o, benchmark.Observation) for o in ns["obs"])


def test_evaluate_runs_solvers_like_the_cli(ci_small_run):
    report, dataset = ci_small_run
    table = benchmark.evaluate(dataset, ["va_ica", "pnp_sqpnp"])      # detects again, in oracle mode
    m = pd.read_csv(report / "metrics.csv")
    for name in ("va_ica", "pnp_sqpnp"):
        _same_figures(table, name, m, name)
    assert list(table.columns) == list(m.columns)


def test_observations_decoded_mode_reads_ids_from_the_light(ci_small_run):
    _, dataset = ci_small_run
    ds = benchmark.open_dataset(dataset)
    oracle = benchmark.observations(ds)
    decoded = benchmark.observations(ds, mode="decoded")
    assert [o.frame_id for o in decoded] == [str(f) for f in ds.frames.frame_id]
    # every LED the oracle names is decoded to the same id, within a pixel of the oracle's blob
    for a, b in zip(oracle, decoded):
        assert sorted(b.detections.led_id) == sorted(a.detections.led_id)
        for i, led in enumerate(a.detections.led_id):
            j = int(np.nonzero(b.detections.led_id == led)[0][0])
            assert np.hypot(a.detections.u[i] - b.detections.u[j], a.detections.v[i] - b.detections.v[j]) < 1.0
    with pytest.raises(benchmark.OccbenchError, match="mode"):
        benchmark.observations(ds, mode="psychic")


def test_the_exports():
    assert benchmark.__doc__ and "docs/api.md" in benchmark.__doc__
    assert sorted(benchmark.__all__) == sorted(
        ["open_dataset", "observations", "make_solver", "evaluate", "Scene", "Observation", "Estimate",
         "Detections", "ImuPrior", "Camera", "LedMap", "Pose", "OccbenchError", "load_scene"])
    for fn in (benchmark.open_dataset, benchmark.observations, benchmark.make_solver, benchmark.evaluate,
               benchmark.load_scene):
        assert fn.__doc__, fn
    assert callable(benchmark.evaluate)            # the function, not a module of that name
    scene = benchmark.load_scene("ci-small")
    assert isinstance(scene, benchmark.Scene) and scene.name == "ci-small"
    assert benchmark.load_scene("scenes/ci-small.yaml", seed=7).seed == 7
    with pytest.raises(AttributeError):
        benchmark.no_such_name


def test_import_benchmark_is_light():
    code = ("import sys, benchmark; heavy = ('numpy', 'pandas', 'mitsuba', 'drjit', 'cv2', 'scipy', "
            "'matplotlib', 'pydantic', 'benchmark.run.evaluation'); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy or m in heavy))")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert r.stdout.strip() == "[]", r.stdout
