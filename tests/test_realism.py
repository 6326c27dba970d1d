"""The real world's errors in a dataset (benchmark.data.realism), each with a known answer.

Two tiny datasets of one scene are rendered once per session: clean, and with every solver-side
source (calibration, survey, placement, IMU bias).  The solver-side sources change what a solver
is told and nothing the renderer sees, so the images of both are the same bytes."""
import json

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from benchmark.run import plan as pipeline
from benchmark.run import rendering
from benchmark.run import observe
from benchmark.data import realism
from benchmark.score import metrics as scoring
from benchmark.data.reader import leds_to_table, open_dataset
from benchmark.core.exceptions import SceneError
from benchmark.world.geometry import led_map, poses
from benchmark.core.records import Observation
from benchmark.scene import scene_from_dict
from tests.scene_edits import base

SOLVER_SIDE = {"calibration": {"focal_rel_sigma": 0.01, "principal_point_sigma_px": 5.0,
                               "distortion_sigma": [0.01, 0.005, 0.0005, 0.0005, 0.0]},
               "led_survey": {"sigma_xy_m": 0.005, "sigma_z_m": 0.005},
               "placement": {"sigma_xy_m": 0.004, "sigma_z_m": 0.0}}


def tiny(errors=None, imu=None, **poses_):
    d = base()
    d["render"] = {"variant": "llvm_ad_rgb", "spp": 8, "max_depth": 2, "scale": 0.5}
    d["leds"]["counts"] = [9]
    d["poses"].update({"x_m": {"start": 0.8, "stop": 1.2, "num": 2},
                       "y_m": {"start": 1.0, "stop": 1.0, "num": 1}, **poses_})
    if errors is not None:
        d["errors"] = errors
    if imu is not None:
        d["imu"] = {**d["imu"], **imu}
    return scene_from_dict(d, "tiny")


@pytest.fixture(scope="session")
def pair(tmp_path_factory):
    root = tmp_path_factory.mktemp("realism")
    clean = rendering.render_dataset(tiny(), root / "clean", progress=False)
    told = rendering.render_dataset(tiny(SOLVER_SIDE, {"gravity_bias_sigma_deg": 1.0}), root / "told",
                                   progress=False)
    return open_dataset(clean), open_dataset(told)


def _solve(ds, camera, leds, shift=np.zeros(3)):
    """pnp_sqpnp's positions on the dataset's oracle detections, told ``camera`` and ``leds``."""
    from dataclasses import replace

    from benchmark.solve.registry import make_solver

    solver = make_solver("pnp_sqpnp")
    moved = replace(leds, positions=leds.positions + shift)
    out = []
    for ob in observe.observations(ds, "oracle"):
        out.append(solver.solve(Observation(ob.frame_id, ob.detections, camera, moved, None, None,
                                            ob.photometric)).position_m)
    return np.array(out)


def test_solver_side_sources_render_nothing_new(pair):
    clean, told = pair
    files_c, files_t = clean.manifest["files"], told.manifest["files"]
    same = [f for f in files_c if f.startswith("images/")] + [
        "frames.csv", "truth/ground_truth.csv", "truth/led_pixels.csv", "truth/camera.json",
        "truth/leds.csv"]
    for rel in same:
        assert files_c[rel] == files_t[rel], rel
    for rel in ("camera.json", "leds.csv", "imu.csv"):
        assert files_c[rel] != files_t[rel], rel
    assert "truth/placement.csv" in files_t and "truth/placement.csv" not in files_c
    assert set(told.manifest["meta"]["errors"]) == {"calibration", "led_survey", "placement", "imu"}
    assert "errors" not in clean.manifest["meta"]


def test_a_clean_dataset_tells_the_truth_in_the_bytes_it_always_had(pair):
    clean, _ = pair
    scene = clean.scene
    # what the writer wrote before the truth files existed
    assert (clean.root / "camera.json").read_text() == \
        json.dumps(pipeline.camera_json(scene), indent=1, sort_keys=True) + "\n"
    old_leds = leds_to_table(led_map(scene)).to_csv(index=False, lineterminator="\n", float_format="%.9g")
    assert (clean.root / "leds.csv").read_text() == old_leds
    assert (clean.root / "truth/camera.json").read_bytes() == (clean.root / "camera.json").read_bytes()
    assert (clean.root / "truth/leds.csv").read_bytes() == (clean.root / "leds.csv").read_bytes()
    gt, _ = clean.truth()
    assert list(gt.columns) == ["frame_id", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz", "captured_leds"]


def test_told_the_truth_a_solver_gets_the_clean_answer_back(pair):
    clean, told = pair
    a = _solve(clean, clean.camera, clean.leds)
    b = _solve(told, told.truth_camera(), told.truth_leds())
    np.testing.assert_array_equal(a, b)
    # and told the calibration and the survey, it errs by millimetres to centimetres, not less
    gt, _ = told.truth()
    err = np.linalg.norm(_solve(told, told.camera, told.leds) - gt[["x_m", "y_m", "z_m"]].to_numpy(), axis=1)
    clean_err = np.linalg.norm(a - gt[["x_m", "y_m", "z_m"]].to_numpy(), axis=1)
    assert err.min() > 10 * clean_err.max()


def test_shifting_every_surveyed_led_by_d_shifts_the_estimate_by_d(pair):
    _, told = pair
    d = np.array([0.031, -0.017, 0.012])
    a = _solve(told, told.camera, told.leds)
    b = _solve(told, told.camera, told.leds, shift=d)
    np.testing.assert_allclose(b - a, np.tile(d, (len(a), 1)), atol=1e-7)


def test_told_files_differ_from_the_truth_by_draws_of_the_stated_sigma():
    # one camera per phone: over 400 scene seeds the told focal lengths and principal points
    # scatter about the truth with the stated sigma (chi-square, 3 sigma)
    sc = tiny(SOLVER_SIDE)
    true_json = pipeline.camera_json(sc)
    f_rel, pp = [], []
    for seed in range(400):
        s = sc.model_copy(update={"seed": seed})
        told = realism.told_camera_json(s, true_json)
        f_rel.append(told["K"][0][0] / true_json["K"][0][0] - 1)
        # principal point sigma is in pixels of camera.resolution_px; the render is at scale 0.5
        pp.append((np.array(told["K"])[:2, 2] - np.array(true_json["K"])[:2, 2]) / 0.5)
    z2 = np.concatenate([np.array(f_rel) / 0.01, np.ravel(pp) / 5.0]) ** 2
    lo, hi = stats.chi2.ppf([0.0015, 0.9985], len(z2))
    assert lo < z2.sum() < hi
    # the survey: 100 LEDs in one scene, leds.csv minus truth/leds.csv
    d = base()
    d["leds"]["layout"] = {"type": "grid", "rows": 10, "cols": 10, "pitch_m": [0.15, 0.15],
                           "center_m": [1.0, 1.0]}
    d["leds"]["shape"]["radius_m"] = 0.02
    d["leds"]["activation_order"] = list(range(100))
    d["leds"]["counts"] = [100]
    d["leds"]["modulation"] = {"type": "none"}
    d["errors"] = SOLVER_SIDE
    s = scene_from_dict(d, "grid")
    told, truth = realism.led_tables(s)
    diff = (told[["x_m", "y_m", "z_m"]] - truth[["x_m", "y_m", "z_m"]]).to_numpy() / [0.005, 0.005, 0.005]
    lo, hi = stats.chi2.ppf([0.0015, 0.9985], diff.size)
    assert lo < (diff ** 2).sum() < hi


def test_placement_widens_the_error_in_quadrature():
    """PE² against the marked point = PE² against the truth + the placement's variance (MC over
    3000 poses, estimates the truth plus 3 mm of independent noise)."""
    sigma_xy, sigma_z, s_est = 0.004, 0.002, 0.003
    sc = tiny({"placement": {"sigma_xy_m": sigma_xy, "sigma_z_m": sigma_z}},
              x_m={"start": 0.5, "stop": 1.5, "num": 60}, y_m={"start": 0.5, "stop": 1.5, "num": 50})
    ps = poses(sc)
    frames = pd.DataFrame({"frame_id": [p.pose_id for p in ps], "pose_id": [p.pose_id for p in ps]})
    gt = pd.DataFrame({"frame_id": frames.frame_id, "x_m": [p.C[0] for p in ps],
                       "y_m": [p.C[1] for p in ps], "z_m": [p.C[2] for p in ps]})
    marked = realism.placement_table(sc, frames, gt)
    g = np.random.default_rng(1)
    est = gt[["x_m", "y_m", "z_m"]].to_numpy() + g.normal(0, s_est, (len(gt), 3))

    def mse(truth):
        per = pd.DataFrame({"frame_id": gt.frame_id, "solver": "s", "ok": True, "led_count": 9,
                            "x_m": est[:, 0], "y_m": est[:, 1], "z_m": est[:, 2],
                            "true_x_m": truth.x_m, "true_y_m": truth.y_m, "true_z_m": truth.z_m})
        return float(scoring.metrics(scoring.score_frames(per)).rmse_3d_m.iloc[0]) ** 2

    widened = mse(gt) + 2 * sigma_xy ** 2 + sigma_z ** 2
    n = len(gt)
    # the MC's own scatter: the estimate of E|e + o|² from n frames
    tol = 4 * np.sqrt(2 * 3 * (s_est ** 2 + sigma_xy ** 2) ** 2 / n)
    assert abs(mse(marked) - widened) < tol
    assert mse(marked) > mse(gt) + tol


def test_gravity_bias_is_in_the_imu_readings():
    from benchmark.world.errors import imu_bias
    from benchmark.core.frames import imu_from_rotation
    from benchmark.world.geometry import simulate_imu

    sc = tiny(imu={"tilt_sigma_deg": 0.0, "yaw_sigma_deg": 0.0, "gravity_bias_sigma_deg": 1.0,
                   "yaw_bias_sigma_deg": 2.0})
    p = poses(sc)[0]
    b = imu_bias(sc)
    g, yaw = imu_from_rotation(p.R_wc)
    r = simulate_imu(sc, p, 0)
    want = g / np.linalg.norm(g) + b.gravity_c
    np.testing.assert_allclose(r.gravity_c, want / np.linalg.norm(want), atol=1e-12)
    assert r.yaw_rad == pytest.approx(float(np.angle(np.exp(1j * (yaw + b.yaw_rad)))), abs=1e-12)


def test_a_moving_phone_on_the_floor_is_refused_naming_the_keys():
    sc = tiny({"motion": {"speed_m_s": 1.0, "angular_rate_deg_s": 30.0}})
    with pytest.raises(SceneError, match=r"errors\.motion.*poses\.z_m"):
        poses(sc)
    lifted = tiny({"motion": {"speed_m_s": 1.0, "angular_rate_deg_s": 30.0}}, z_m=0.5)
    assert all(p.moving for p in poses(lifted))


def test_tilted_fixtures_and_motion_reach_the_truth_files():
    sc = tiny({"led_tilt": {"sigma_deg": 1.0}, "motion": {"speed_m_s": 1.0, "angular_rate_deg_s": 30.0}},
              z_m=0.5)
    frames = pipeline.plan(sc)
    ps = [fr.pose for fr in frames]
    files = realism.dataset_files(sc, ps, pipeline.camera_json(sc), pipeline.truth_tables(sc, frames))
    tl = files["truth/leds.csv"]
    n = tl[["nx", "ny", "nz"]].to_numpy()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-12)
    assert (n[:, 2] < -0.99).all() and (np.abs(n[:, :2]) > 0).any()
    gt = files["truth/ground_truth.csv"]
    v = gt[["vx_m_s", "vy_m_s", "vz_m_s"]].to_numpy()
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)


def test_a_derived_dataset_is_the_rendered_one_byte_for_byte(pair, tmp_path):
    """occbench budget's solver-side sources: the clean render's images (hard links) and the told
    files written anew give the very files a render of the scene with those errors gives."""
    from benchmark.run.budget import derive_dataset, with_sources

    clean, told = pair
    assert with_sources(told.scene, ["calibration", "led_survey", "placement", "imu"]).to_dict() \
        == told.scene.to_dict()
    derived = open_dataset(derive_dataset(clean.root, told.scene, tmp_path / "derived"))
    assert derived.manifest["files"] == told.manifest["files"]
    img = next(f for f in derived.manifest["files"] if f.startswith("images/"))
    assert (derived.root / img).stat().st_ino == (clean.root / img).stat().st_ino


def test_budget_refuses_a_scene_without_errors():
    from benchmark.run.budget import plan_budget
    from benchmark.core.exceptions import UsageError

    with pytest.raises(UsageError, match="names no error source"):
        plan_budget(tiny())
    rows = plan_budget(tiny({"led_tilt": {"sigma_deg": 1.0}, **SOLVER_SIDE}))
    assert [r[0] for r in rows] == ["none", "led_tilt", "calibration", "led_survey", "placement", "all"]
    assert dict((r[0], r[2]) for r in rows) == {"none": (), "led_tilt": ("led_tilt",), "calibration": (),
                                               "led_survey": (), "placement": (), "all": ("led_tilt",)}


def test_a_moving_phone_renders_and_reads_back_with_its_motion(tmp_path):
    sc = tiny({"motion": {"speed_m_s": 1.0, "angular_rate_deg_s": 30.0}}, z_m=0.5,
              x_m={"start": 1.0, "stop": 1.0, "num": 1})
    ds = open_dataset(rendering.render_dataset(sc, tmp_path / "moving", progress=False))
    gt, _ = ds.truth()
    p = poses(sc)[0]
    np.testing.assert_allclose(gt[["vx_m_s", "vy_m_s", "vz_m_s"]].to_numpy()[0], p.velocity, atol=1e-8)
    np.testing.assert_allclose(gt[["wx_rad_s", "wy_rad_s", "wz_rad_s"]].to_numpy()[0], p.angular_velocity,
                               atol=1e-8)
    assert ds.manifest["meta"]["errors"]["motion"]["0"] == pytest.approx([*p.velocity, *p.angular_velocity])


def test_budget_markdown_reads_the_best_and_the_study_solver_from_the_table():
    from benchmark.run.budget import budget_markdown
    rows = [(src, s, n, v) for src, k in (("none", 1.0), ("all", 10.0))
            for s, base in (("pnp_gravity", 0.002), ("va_ica_paper", 0.003), ("pnp_sqpnp", 0.004))
            for n, v in ((3, base * 10 * k), (9, base * k))]
    t = pd.DataFrame(rows, columns=["source", "solver", "led_count", "rmse_3d_m"])
    md = budget_markdown(t, "room")
    assert "| source | pnp_gravity @ 3 LEDs | pnp_gravity @ 9 LEDs | va_ica_paper @ 3 LEDs |" in md
    assert "| none | 20.0 | 2.00 | 30.0 | 3.00 |" in md and "| all | 200 | 20.0 | 300 | 30.0 |" in md
    assert "6.2 cm" in md and "pnp_sqpnp" not in md
