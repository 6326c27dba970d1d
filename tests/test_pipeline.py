"""End to end on real components: render → detect → solve → evaluate → report."""
import json
import os
import shutil

import cv2
import numpy as np
import pandas as pd
import pytest

from benchmark.run.cli import main
from benchmark.data.reader import open_dataset
from benchmark.core.frames import matrix_from_quat

REQUIRED = ["solver", "led_count", "rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_3d_m", "median_m", "p90_m",
            "fail_rate", "n_frames"]


def test_run_writes_report_with_required_columns(ci_small_run):
    report, _ = ci_small_run
    m = pd.read_csv(report / "metrics.csv")
    assert set(REQUIRED) <= set(m.columns)
    assert {"va_ica", "pnp_sqpnp"} <= set(m.solver)
    assert sorted(m.led_count.unique()) == [4, 9]
    assert (report / "summary.md").exists() and (report / "rmse_vs_leds.png").exists()
    # noisy renders, but a well-posed geometry: PnP lands at 1.44 mm (results/ci-small/metrics.csv,
    # the same dataset: same seed, same bytes); three times that leaves room for a change in the
    # renderer or the detector that moves centroids by a few hundredths of a pixel, not for a
    # regression
    best = m[(m.solver == "pnp_sqpnp") & (m.led_count == 9)].iloc[0]
    assert best.fail_rate == 0 and best.rmse_3d_m < 3 * 1.44e-3, best.rmse_3d_m


def test_evaluate_gives_the_same_figures_again_and_its_stage_times(ci_small_run, tmp_path):
    """Solvers and plots run in worker processes: a second evaluation (two solvers) reproduces the
    first one's per-frame results, and ``timings`` gets every stage."""
    from benchmark.run.evaluation import evaluate_dataset

    report, dataset = ci_small_run
    timings = {}
    evaluate_dataset(dataset, tmp_path / "r", solvers=["va_ica", "pnp_sqpnp"], progress=False,
                     timings=timings)
    assert set(timings) == {"open_s", "detect_s", "solve_s", "score_s", "report_s"}
    assert all(v >= 0 for v in timings.values())
    a, b = pd.read_csv(report / "per_frame.csv"), pd.read_csv(tmp_path / "r" / "per_frame.csv")
    a = a[a.solver.isin(["va_ica", "pnp_sqpnp"])].reset_index(drop=True)
    pd.testing.assert_frame_equal(a.drop(columns="time_ms"), b.drop(columns="time_ms"))


def test_rendered_leds_match_an_independent_opencv_projection(ci_small_run):
    report, dataset = ci_small_run
    ds = open_dataset(dataset)
    gt, _ = ds.truth()
    det = pd.read_csv(report / "detections.csv")
    errs, missing = [], 0
    for fr in ds.frames.itertuples():
        t = gt[gt.frame_id == fr.frame_id].iloc[0]
        R_cw = matrix_from_quat([t.qw, t.qx, t.qy, t.qz]).T
        C = np.array([t.x_m, t.y_m, t.z_m])
        rvec, _ = cv2.Rodrigues(R_cw)
        active = [int(i) for i in fr.active_leds.split()]
        pts = ds.leds.positions[active]
        uv, _ = cv2.projectPoints(pts, rvec, -R_cw @ C, ds.camera.K, ds.camera.dist)
        d = det[det.frame_id == fr.frame_id]
        for i, (u, v) in zip(active, uv[:, 0]):
            if not (5 < u < ds.camera.width - 5 and 5 < v < ds.camera.height - 5):
                continue
            hit = d[d.led_id == i]
            if hit.empty:
                missing += 1
                continue
            errs.append(np.hypot(hit.u_px.iloc[0] - u, hit.v_px.iloc[0] - v))
    assert missing == 0
    assert np.median(errs) <= 0.1, np.median(errs)


def test_rerun_resumes_and_reproduces_bytes(ci_small_run, tmp_path):
    _, dataset = ci_small_run
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    victim = copy / "images" / "frame_000002.png"
    original = victim.read_bytes()
    victim.unlink()
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(copy)]) == 0
    assert victim.read_bytes() == original          # same seed, same bytes
    a = json.loads((dataset / "manifest.json").read_text())["files"]
    b = json.loads((copy / "manifest.json").read_text())["files"]
    assert a == b


def test_evaluate_refuses_an_altered_dataset(ci_small_run, tmp_path, capsys):
    _, dataset = ci_small_run
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    with open(copy / "images" / "frame_000001.png", "r+b") as f:
        f.seek(100)
        f.write(b"\x00\x01")
    assert main(["--quiet", "evaluate", str(copy), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "frame_000001.png" in err and "altered" in err and "--resume" in err


# --------------------------------------------------------------------------- occbench score
def _estimates(dataset):
    ds = open_dataset(dataset)
    gt, _ = ds.truth()
    df = gt[["frame_id", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"]].copy()
    df["x_m"] += 0.01
    df["time_ms"] = 1.0
    return df


def test_score_external_csv_like_a_builtin(ci_small_run, tmp_path):
    _, dataset = ci_small_run
    est = _estimates(dataset)
    p = tmp_path / "mine.csv"
    est.to_csv(p, index=False)
    assert main(["--quiet", "score", str(dataset), str(p), "--out", str(tmp_path / "r")]) == 0
    m = pd.read_csv(tmp_path / "r" / "metrics.csv")
    assert set(m.solver) == {"mine"}
    np.testing.assert_allclose(m.rmse_x_m, 0.01, atol=1e-9)
    np.testing.assert_allclose(m.rmse_y_m, 0.0, atol=1e-9)
    np.testing.assert_allclose(m.rmse_3d_m, 0.01, atol=1e-9)


def _bad_cases(est):
    def csv(df):
        return df.to_csv(index=False).strip()

    s = est.astype(str)
    typ, nan = s.copy(), s.copy()
    typ.loc[typ.index[0], "x_m"] = "abc"
    nan.loc[nan.index[1], "y_m"] = "nan"
    unknown = s.iloc[[0]].copy()
    unknown["frame_id"] = "999"
    return {
        "header": (csv(s.rename(columns={"frame_id": "frame"})), "header"),
        "type": (csv(typ), "row 2, column x_m"),
        "nan": (csv(nan), "row 3, column y_m"),
        "duplicate": (csv(pd.concat([s, s.iloc[[0]]])), "appears twice"),
        "unknown": (csv(pd.concat([s, unknown])), "not a frame"),
        "missing": (csv(s.iloc[:-1]), "no row for frame_id"),
    }


@pytest.mark.parametrize("case", ["header", "type", "nan", "duplicate", "unknown", "missing"])
def test_score_rejects_malformed_csv_naming_the_row(ci_small_run, tmp_path, capsys, case):
    _, dataset = ci_small_run
    text, expect = _bad_cases(_estimates(dataset))[case]
    p = tmp_path / "bad.csv"
    p.write_text(text + "\n")
    out = tmp_path / "r"
    assert main(["--quiet", "score", str(dataset), str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0], err
    assert not out.exists()


@pytest.mark.slow   # 19 s: a room render and a run
def test_a_scene_with_a_window_renders_reads_back_and_scores(tmp_path):
    """An ambient window (a large unmodulated emitter in a wall) end to end at tiny scale."""
    from pathlib import Path
    text = (Path(__file__).resolve().parent.parent / "scenes" / "ci-small.yaml").read_text()
    win = ("ambient: {type: window, wall: x0, center_m: [1.0, 1.2], size_m: [1.0, 0.8], "
           "radiance_w_m2_sr: 12}")   # half the LEDs' radiance (23.7)
    assert "ambient: {type: none}" in text
    p = tmp_path / "ci-window.yaml"
    p.write_text(text.replace("ambient: {type: none}", win))
    out = tmp_path / "report"
    assert main(["--quiet", "run", str(p), "--out", str(out), "--dataset", str(tmp_path / "ds"),
                 "--scale", "0.25", "--poses", "2"]) == 0
    ds = open_dataset(tmp_path / "ds")
    assert ds.scene.room.ambient.type == "window"
    m = pd.read_csv(out / "metrics.csv")
    assert set(REQUIRED) <= set(m.columns) and len(m) > 0
    best = m[(m.solver == "pnp_sqpnp") & (m.led_count == 9)].iloc[0]
    assert best.fail_rate == 0 and best.rmse_3d_m < 0.1
    det = pd.read_csv(out / "detections.csv")
    # the window is seen in every frame, as a big blob with no id (oracle mode)
    big = det[det.area_px > 500]
    assert len(big) and (big.led_id == -1).all() and set(big.frame_id) == set(det.frame_id)


def test_score_of_a_builtins_own_estimates_reproduces_its_rows(ci_small_run, tmp_path):
    """A built-in's estimates (its per_frame.csv rows) scored as an external CSV give its metrics
    rows (positions round-trip through 10 significant digits: 5e-11 m) and the same tables."""
    report, dataset = ci_small_run
    solver = "pnp_sqpnp"
    pf = pd.read_csv(report / "per_frame.csv")
    mine = pf[pf.solver == solver]
    assert mine[["qw", "qx", "qy", "qz"]].notna().all().all()      # its rotation is carried
    p = tmp_path / f"{solver}.csv"
    mine[["frame_id", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz", "time_ms"]].to_csv(p, index=False)
    out = tmp_path / "r"
    assert main(["--quiet", "score", str(dataset), str(p), "--out", str(out)]) == 0
    want = pd.read_csv(report / "metrics.csv")
    want = want[want.solver == solver].reset_index(drop=True)
    got = pd.read_csv(out / "metrics.csv")
    assert list(got.columns) == list(want.columns) and len(got) == len(want)
    for col in want.columns:
        if "time" in col:
            continue
        if pd.api.types.is_numeric_dtype(want[col]):
            assert got[col].notna().equals(want[col].notna()), col
            np.testing.assert_allclose(got[col], want[col], rtol=1e-7, atol=1e-9, err_msg=col)
        else:
            assert got[col].tolist() == want[col].tolist(), col
    assert want.crlb_rmse_3d_m.notna().all() and want.efficiency.notna().all()
    got_pf = pd.read_csv(out / "per_frame.csv")
    assert list(got_pf.columns) == list(pf.columns)
    assert "true_qw" in pf.columns and not any(c.endswith(("_x", "_y")) for c in pf.columns)
    bound = [c for c in pf.columns if c.startswith(("crlb", "sigma", "n_leds"))]
    assert got_pf[bound].equals(mine[bound].reset_index(drop=True))      # the same detections
    assert set(os.listdir(report)) - {"dataset"} - {f for f in os.listdir(report) if f.startswith("pe_map_")} \
        == set(os.listdir(out)) - {f"pe_map_{solver}.png"}
    meta, ref = json.loads((out / "meta.json").read_text()), json.loads((report / "meta.json").read_text())
    assert set(ref) <= set(meta) and meta["mode"] == "oracle" and meta["solvers"] == [solver]
