"""The measured centroid noise (benchmark/detect/noise_table.py) and the bound built on it
(benchmark/score/bound.py): known answers, and a Monte Carlo run of the maximum-likelihood solve.

The Monte Carlo check renders one ci-small pose, measures its blobs' covariances exactly as a
render does (``measure_frame``, K exposures), and then exposes the same frame T more times with
other draws, detects each exposure like the dataset's frames and solves each for the pose by
maximum likelihood (with the measured covariances).  The solve's position covariance about its
mean (bias removed) must lie at or above the bound within Monte Carlo error, and not far above it.
"""
from __future__ import annotations

import math
import os
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from benchmark.score import bound
from benchmark.detect import noise_table as cn
from benchmark.run import plan as P
from benchmark.run import rendering
from benchmark.detect import params
from benchmark.sensor import kernel as sensor_kernel
from benchmark.core.frames import phone_rotation, quat_from_matrix, rotvec_to_matrix
from benchmark.scene import load_scene, scene_from_dict
from benchmark.core.seeds import rng
from benchmark.sensor import Sensor, compose

from scene_edits import base
from synthetic import scene_layers
from tampering import rehash

needs_kernel = pytest.mark.skipif(not sensor_kernel.available(),
                                  reason="windows equal the frame's pixels with the fused kernel only")


def expose_frame(scene, sensor, layers, fr):
    """A frame as the render makes it: (radiance, image, generator state before the noise)."""
    g = rng(scene.seed, "frame", fr.frame_id)
    rad = compose(layers, list(fr.active), scene, fr.frame_id, g)
    state = g.bit_generator.state
    return rad, sensor.capture(rad, g), state


def at(state) -> np.random.Generator:
    g = np.random.Generator(np.random.PCG64())
    g.bit_generator.state = state
    return g


def check_windows_detect_as_the_frame(scene, layers):
    from benchmark.detect import detect
    sensor = Sensor.from_spec(scene.camera, scene.render.scale)
    for fr in [f for f in P.plan(scene) if f.pose.pose_id == layers.pose_id]:
        rad, img, state = expose_frame(scene, sensor, layers, fr)
        fn = cn.FrameNoise(scene, sensor, fr.pose, fr.active, img)
        assert len(fn.ids) >= 3
        crops = fn.exposure(rad, at(state))
        for c, (y0, y1, x0, x1) in zip(crops, fn.boxes):
            assert np.array_equal(c, img[y0:y1, x0:x1])
        full = detect(img, fn.camera, fn.leds, expected=fn.expected, **fn.kw)
        mine = fn.centroids(crops)
        for j, lid in enumerate(fn.ids):
            k = np.flatnonzero(full.led_id == lid)
            assert k.size == 1
            np.testing.assert_allclose(mine[j], [full.u[k[0]], full.v[k[0]]], atol=1e-9, rtol=0)


@needs_kernel
def test_windows_detect_as_their_frame_synthetic_saturated_columns():
    """Bright LEDs (clipped, blooming), stripes along columns: each LED's window, detected with the
    frame's levels, gives the centroid that the whole frame's detection gives."""
    d = base()
    d["leds"]["luminous_flux_lm"] = 4000
    d["camera"]["sensor"].update(readout="columns", blooming=True)
    scene = scene_from_dict(d, "test")
    pose = P.plan(scene)[0].pose
    check_windows_detect_as_the_frame(scene, scene_layers(scene, pose, P.scene_camera(scene), ss=4))


@pytest.fixture(scope="module")
def ci_pose():
    """scenes/ci-small.yaml: pose 0's rendered layers and its frames."""
    from benchmark.render import render_pose, setup_variant
    scene = load_scene("scenes/ci-small.yaml")
    setup_variant(scene.render.variant)
    frames = [f for f in P.plan(scene) if f.pose.pose_id == 0]
    return scene, render_pose(scene, P.scene_camera(scene), frames[0].pose), frames


@needs_kernel
def test_windows_detect_as_their_frame_rendered(ci_pose):
    scene, layers, _ = ci_pose
    check_windows_detect_as_the_frame(scene, layers)


def test_blob_stats_known_answer_and_nan_rows():
    g = np.random.default_rng(2)
    cov = np.array([[0.04 ** 2, 0.6 * 0.04 * 0.01], [0.6 * 0.04 * 0.01, 0.01 ** 2]])
    xy = g.multivariate_normal([100.3, 50.2], cov, 4000)
    xy[:100] = np.nan                                       # missed in a few exposures
    s = cn.blob_stats(xy, (100.0, 50.0))
    assert s["n_exposures"] == 3900
    assert s["sigma_u_px"] == pytest.approx(0.04, rel=4 / math.sqrt(2 * 3899))
    assert s["sigma_v_px"] == pytest.approx(0.01, rel=4 / math.sqrt(2 * 3899))
    assert s["rho"] == pytest.approx(0.6, abs=4 * (1 - 0.36) / math.sqrt(3900))
    assert s["bias_u_px"] == pytest.approx(0.3, abs=4 * 0.04 / math.sqrt(3900))
    assert s["bias_v_px"] == pytest.approx(0.2, abs=4 * 0.01 / math.sqrt(3900))
    few = xy.copy()
    few[: int(0.6 * len(few))] = np.nan                     # found in fewer than half
    assert np.isnan(cn.blob_stats(few, (100.0, 50.0))["sigma_u_px"])
    rows = cn.rows(7, [0, 3, 5], [3], [(100.0, 50.0)], xy[:, None, :])
    assert [r["led_id"] for r in rows] == [0, 3, 5]
    assert np.isnan(rows[0]["sigma_u_px"]) and rows[0]["n_exposures"] == 0
    assert rows[1]["sigma_u_px"] == pytest.approx(s["sigma_u_px"])


def test_noise_table_merges_parts_and_resumes(tmp_path):
    from benchmark.data.writer import DatasetWriter
    scene = load_scene("scenes/ci-small.yaml")
    by_pose: dict = {}
    for fr in P.plan(scene):
        by_pose.setdefault(fr.pose.pose_id, []).append(fr)
    w = DatasetWriter(tmp_path / "ds", scene)
    t = cn.NoiseTable(w, by_pose)
    assert t.pending(0) == [cn.part_name(0)]
    for pid in (0, 1):
        rows = [dict(frame_id=fr.frame_id, led_id=i, sigma_u_px=0.01 * (i + 1), sigma_v_px=0.02,
                     rho=0.1, bias_u_px=0.0, bias_v_px=0.0, n_exposures=5)
                for fr in by_pose[pid] for i in fr.active]
        w.write(*next(iter(cn.pose_part(pid, rows).items())))
    t.finish([0, 1])
    w.commit("complete")
    table = pd.read_csv(tmp_path / "ds" / cn.TABLE)
    assert list(table.columns) == cn.COLUMNS
    assert set(table.frame_id) == {fr.frame_id for pid in (0, 1) for fr in by_pose[pid]}
    assert not list((tmp_path / "ds" / "truth").glob(".centroid_noise*"))
    assert not any(k.startswith("truth/.") for k in w.manifest["files"])
    w2 = DatasetWriter(tmp_path / "ds", scene)                # a later, longer render resumes
    t2 = cn.NoiseTable(w2, by_pose)
    assert t2.pending(0) == [] and t2.pending(1) == [] and t2.pending(2) == [cn.part_name(2)]


# ---------------------------------------------------------------------------- the bound's tables
def _truth(frames):
    return pd.DataFrame([dict(frame_id=f, x_m=C[0], y_m=C[1], z_m=C[2],
                              **dict(zip(("qw", "qx", "qy", "qz"), quat_from_matrix(R))))
                         for f, (R, C) in frames.items()])


def test_frame_bound_tables_known_answers():
    """Isotropic covariances give the scalar-σ bound; the bias of a small pose perturbation's
    image displacement gives back that perturbation's position error."""
    from benchmark.core.camera import Camera
    from benchmark.core.frames import LedMap
    cam = Camera.from_spec(load_scene("scenes/ci-small.yaml").camera)
    X = np.array([[0.5 + 0.5 * (i % 3), 0.5 + 0.5 * (i // 3), 2.2] for i in range(9)])
    leds = LedMap(ids=np.arange(9), positions=X, radius_m=np.full(9, 0.05), frequency_hz=np.zeros(9))
    R, C = phone_rotation(0.3, 0.05, 0.4), np.array([1.1, 0.9, 0.1])
    dth, dC = np.array([2e-4, -1e-4, 3e-4]), np.array([1.5e-3, -0.8e-3, 2.0e-3])
    uv = cam.project(X, R, C)
    shift = cam.project(X, R @ rotvec_to_matrix(dth), C + dC) - uv
    lp = pd.DataFrame(dict(frame_id=0, led_id=np.arange(9), u_px=uv[:, 0], v_px=uv[:, 1], visible=1))
    lp = pd.concat([lp, lp.assign(frame_id=1)])
    noise = pd.DataFrame(dict(frame_id=0, led_id=np.arange(9), sigma_u_px=0.05, sigma_v_px=0.05, rho=0.0,
                              bias_u_px=shift[:, 0], bias_v_px=shift[:, 1]))
    g = np.random.default_rng(4)
    aniso = noise.assign(frame_id=1, sigma_u_px=g.uniform(0.01, 0.1, 9), sigma_v_px=g.uniform(0.01, 0.1, 9),
                         rho=g.uniform(-0.8, 0.8, 9))
    used = pd.DataFrame(dict(frame_id=[0] * 9 + [1] * 9, led_id=list(range(9)) * 2))
    out = bound.frame_bound_tables(cam, _truth({0: (R, C), 1: (R, C)}), used, leds,
                                   pd.concat([noise, aniso]), lp)
    assert out["crlb_rmse_3d_m"][0] == pytest.approx(bound.crlb_rmse_3d(cam, (R, C), X, 0.05), rel=1e-9)
    assert out["sigma_px"][0] == pytest.approx(0.05)
    assert out["bias_rmse_3d_m"][0] == pytest.approx(np.linalg.norm(dC), rel=1e-6)
    cov = bound.covariances(aniso.sigma_u_px, aniso.sigma_v_px, aniso.rho)
    assert out["crlb_rmse_3d_m"][1] == pytest.approx(bound.crlb_rmse_3d(cam, (R, C), X, cov_px=cov), rel=1e-9)
    # the general path against a hand-built Fisher information
    J = cam.pose_jacobian(X, R, C)
    F = sum(J[i].T @ np.linalg.inv(cov[i]) @ J[i] for i in range(9))
    np.testing.assert_allclose(bound.crlb_position_cov(cam, (R, C), X, cov_px=cov),
                               np.linalg.inv(F)[3:, 3:], rtol=1e-6)
    assert out["bias_rmse_3d_m"][1] == pytest.approx(np.linalg.norm(dC), rel=1e-6)
    assert (out["sigma_source"] == "exposures").all()
    # a used LED without a measured covariance: the frame's bound is unknown
    gap = bound.frame_bound_tables(cam, _truth({0: (R, C)}), used, leds, noise.iloc[1:], lp)
    assert np.isnan(gap["crlb_rmse_3d_m"][0]) and np.isnan(gap["bias_rmse_3d_m"][0])


def test_frame_bound_falls_back_to_residuals_without_the_table():
    from benchmark.core.camera import Camera
    from benchmark.core.frames import LedMap
    cam = Camera.from_spec(load_scene("scenes/ci-small.yaml").camera)
    X = np.array([[0.5 + 0.5 * (i % 3), 0.5 + 0.5 * (i // 3), 2.2] for i in range(9)])
    leds = LedMap(ids=np.arange(9), positions=X, radius_m=np.full(9, 0.05), frequency_hz=np.zeros(9))
    poses = {0: (np.eye(3), np.array([1.0, 1.0, 0.0])), 1: (phone_rotation(0.2, 0.0), np.array([0.9, 1.1, 0.0]))}
    g = np.random.default_rng(1)
    lp, det = [], []
    for f, (R, C) in poses.items():
        uv = cam.project(X, R, C)
        for i in range(9):
            lp.append(dict(frame_id=f, led_id=i, u_px=uv[i, 0], v_px=uv[i, 1], visible=1))
            det.append(dict(frame_id=f, led_id=i, u_px=uv[i, 0] + g.normal(0, 0.2), v_px=uv[i, 1] + g.normal(0, 0.2)))
    lp, det = pd.DataFrame(lp), pd.DataFrame(det)
    frames = pd.DataFrame(dict(frame_id=[0, 1], led_count=[9, 9]))
    # the bound is of the world as it is: the true camera and map (the told ones, which the
    # realistic track's calibration and survey errors make differ, must not enter it)
    ds = SimpleNamespace(camera=None, leds=None, truth_camera=lambda: cam, truth_leds=lambda: leds,
                         frames=frames, manifest={"files": {}}, root="ds", truth=lambda: (_truth(poses), lp))
    out = bound.frame_bound(ds, det)
    assert list(out.columns) == bound.BOUND_COLUMNS
    assert (out["sigma_source"] == "residuals").all() and out["bias_rmse_3d_m"].isna().all()
    s = bound.centroid_sigma(det, lp)
    for f, (R, C) in poses.items():
        assert out["crlb_rmse_3d_m"][f] == pytest.approx(bound.crlb_rmse_3d(cam, (R, C), X, s))


# -------------------------------------------------------------------- efficiency in results/
def test_efficiency_violations(tmp_path):
    d = tmp_path / "results" / "scene-a"
    d.mkdir(parents=True)
    pd.DataFrame([dict(solver="pnp_sqpnp", led_count=4, n_ok=8, efficiency=1.6),     # 1 + 3/4: fine
                  dict(solver="pnp_sqpnp", led_count=9, n_ok=8, efficiency=1.8),     # beats it
                  dict(solver="va_lm", led_count=3, n_ok=8, efficiency=3.0),         # root rule
                  dict(solver="aoa_imu", led_count=9, n_ok=8, efficiency=9.0),       # uses the IMU
                  dict(solver="rss_trilateration", led_count=9, n_ok=8, efficiency=9.0)]
                 ).to_csv(d / "metrics.csv", index=False)
    out = bound.efficiency_violations(tmp_path / "results")
    assert len(out) == 1 and "pnp_sqpnp, 9 LEDs" in out[0]
    assert bound.bound_notes(pd.read_csv(d / "metrics.csv")).tolist() == [
        "applies", "applies", "root rule", "uses imu", "uses fluxes"]
    assert bound.efficiency_se(8) == pytest.approx(0.25)


def test_committed_results_never_beat_the_bound():
    """Every results/*/metrics.csv made with the measured centroid noise (it has
    ``bias_rmse_3d_m``): no camera-only solver above 1 + 3 s.e."""
    from pathlib import Path
    new = [p for p in Path("results").glob("*/metrics.csv") if "bias_rmse_3d_m" in pd.read_csv(p, nrows=0).columns]
    if not new:
        pytest.skip("results/ predate the measured centroid noise; regenerate them")
    assert bound.efficiency_violations("results") == []


# ----------------------------------------------- the first-order model and its control variate
def test_control_stats_known_answer():
    """Centroids = the model's prediction + an independent part of known covariance: the
    covariance comes back as cov_lin + that part, the bias as the independent part's mean, to
    the precision the draws support; a blob found too rarely has a NaN row."""
    g = np.random.default_rng(3)
    K = 4000
    cov_lin = np.array([[4e-4, 1e-4], [1e-4, 9e-4]])
    extra = np.array([[1e-4, 0.0], [0.0, 0.5e-4]])
    pred = g.multivariate_normal([0, 0], cov_lin, K)
    xy = np.array([10.0, 20.0]) + pred + g.multivariate_normal([0.01, -0.02], extra, K)
    st = cn.control_stats(cov_lin, np.array([10.0, 20.0]), xy, pred, (10.0, 20.0))
    want = cov_lin + extra
    for a, key in enumerate(("sigma_u_px", "sigma_v_px")):
        # the error is that of cov(xy) − cov(pred) alone: variance (4 c e + 2 e²) / K for the
        # axis's model variance c and extra e; σ's relative error half that of σ²
        cl, ex = cov_lin[a, a], extra[a, a]
        rel = math.sqrt((4 * cl * ex + 2 * ex ** 2) / K) / want[a, a] / 2
        assert st[key] == pytest.approx(math.sqrt(want[a, a]), rel=4 * rel)
    assert st["bias_u_px"] == pytest.approx(0.01, abs=4 * 0.01 / math.sqrt(K))
    assert st["bias_v_px"] == pytest.approx(-0.02, abs=4 * 0.0071 / math.sqrt(K))
    assert st["n_exposures"] == K
    few = xy.copy()
    few[: K // 2 + 1] = np.nan
    assert np.isnan(cn.control_stats(cov_lin, np.zeros(2), few, pred, (0, 0))["sigma_u_px"])


def render_default(fn, *args, **kw):
    """``fn(*args, **kw)`` with the render's own exposure counts (the suite's conftest sets
    ``OCCBENCH_CENTROID_EXPOSURES`` for cheap test renders)."""
    keep = os.environ.pop(cn.ENV, None)
    try:
        return fn(*args, **kw)
    finally:
        if keep is not None:
            os.environ[cn.ENV] = keep


@pytest.fixture(scope="module")
def ci_exposures(ci_pose):
    """Pose 0's first frame (4 LEDs): its first-order model, and K = 200 exposures (the seeds of
    the render's own, then more) detected, with the model's predictions; and the pose's other
    frame (the same 4 LEDs and 5 more) as the render measures it."""
    scene, layers, frames = ci_pose
    fr = frames[0]
    sensor = Sensor.from_spec(scene.camera, scene.render.scale)
    rad, img, _ = expose_frame(scene, sensor, layers, fr)
    fn = cn.FrameNoise(scene, sensor, fr.pose, fr.active, img)
    cov, mean = fn.linear(rad)
    K = 200
    meas, pred = np.full((K, len(fn.ids), 2), np.nan), np.full((K, len(fn.ids), 2), np.nan)
    for k in range(K):
        crops = fn.exposure(rad, rng(scene.seed, "centroid_noise", fr.frame_id, k))
        meas[k], pred[k] = fn.centroids(crops), fn.predicted(crops)
    assert np.isfinite(meas).all() and np.isfinite(pred).all()
    rad1, img1, _ = expose_frame(scene, sensor, layers, frames[1])
    rows1 = render_default(cn.measure_frame, scene, sensor, frames[1], rad1, img1, b"", pose_frames=frames)
    return SimpleNamespace(scene=scene, sensor=sensor, fr=fr, frames=frames, rad=rad, img=img, fn=fn,
                           cov=cov, mean=mean, meas=meas, pred=pred, rows1=rows1)


def method_rows(c, sel=None):
    """The table's rows of the pose (its two frames), frame 0's exposures ``sel`` of the
    fixture's (default: the render's own, the first :func:`cn.control_counts` of them)."""
    counts = cn.control_counts(c.frames)
    rows0 = []
    for j, lid in enumerate(c.fn.ids):
        s = np.arange(counts[lid]) if sel is None else sel
        rows0.append(dict(frame_id=c.fr.frame_id, led_id=lid, **cn._NAN_ROW,
                          _cv=dict(cov=c.cov[j], c0=c.mean[j], xy=c.meas[s, j], pred=c.pred[s, j],
                                   centre=c.fn.expected[lid])))
    return cn.pose_rows(rows0 + c.rows1)[:len(rows0)]


def test_gradient_is_the_detectors_derivative(ci_exposures):
    """For small perturbations of a noise-free window (a twentieth of the sensor's noise) the
    detector's centroid moves in proportion to G ε, by a factor within 5 % of 1 (the
    Gauss–Newton form leaves out the residuals' curvature terms), and what that leaves
    unexplained is under 6 % of it (the worst axis, LED 8's v, measured 4.3 %: even this little
    noise moves a rim pixel across the threshold now and then).  The table does not rely on G
    being exact: it is a control variate (test_control_variate_matches_plain_monte_carlo)."""
    from benchmark.detect import detect
    c = ci_exposures
    fn = c.fn
    means = c.sensor.mean_windows([c.rad[y0:y1, x0:x1] for y0, y1, x0, x1 in fn.boxes],
                                  [(y0, x0) for y0, _, x0, _ in fn.boxes])
    g = np.random.default_rng(0)
    for j, lid in enumerate(fn.ids):
        (m, var), (y0, _, x0, _) = means[j], fn.boxes[j]
        exp = {k: (u - x0, v - y0) for k, (u, v) in fn.expected.items()}
        grads: list = []
        d = detect(m, fn.camera, fn.leds, expected=exp, levels=fn.levels, gradients=grads, **fn.kw)
        h0 = int(np.flatnonzero(d.led_id == lid)[0])
        (cx, cy), G = grads[h0]
        dc, lin = [], []
        for _ in range(40):
            e = 0.05 * g.standard_normal(m.shape) * np.sqrt(var)
            dd = detect((m + e).astype(np.float32), fn.camera, fn.leds, expected=exp, levels=fn.levels, **fn.kw)
            k = int(np.flatnonzero(dd.led_id == lid)[0])
            dc.append([dd.u[k] - d.u[h0], dd.v[k] - d.v[h0]])
            lin.append(np.einsum("aij,ij->a", G, e[cy:cy + G.shape[1], cx:cx + G.shape[2]]))
        dc, lin = np.array(dc), np.array(lin)
        for a in range(2):
            slope = np.polyfit(lin[:, a], dc[:, a], 1)[0]
            left = np.std(dc[:, a] - slope * lin[:, a]) / np.std(lin[:, a])
            assert slope == pytest.approx(1.0, abs=0.05) and left < 0.06, f"LED {lid} axis {a}: {slope:.3f}, {left:.3f}"


def test_control_variate_matches_plain_monte_carlo(ci_exposures):
    """The table's method (the first-order model, and :data:`CONTROL_DOF` degrees of freedom of
    exposures per LED pooled over the pose's two frames: 5 exposures in each) against 200 plain
    exposures of frame 0: the ratio of the σ's, pooled over the frame's blobs and axes, is 1
    within 3 standard errors of that mean (the plain σ's own error, 1/sqrt(2·199) = 5 %, and the
    method's), and its rms over the blobs' axes under 10 % (measured 6.8 %; 8 exposures of frame
    0 alone, the method before the pooling, 6.9 % with these seeds, 7 to 15 % with others); the
    first-order model alone misses part of the noise (a pixel crossing the threshold changes the
    pixels fitted), which the exposures put back.  The bias: within half a σ of the plain mean's
    (measured: 0.29 σ at most)."""
    c = ci_exposures
    plain = np.stack([np.sqrt(np.diag(np.cov(c.meas[:, j].T))) for j in range(len(c.fn.ids))])
    rows = method_rows(c)
    cv = np.array([[r_["sigma_u_px"], r_["sigma_v_px"]] for r_ in rows])
    lin = np.sqrt(np.stack([np.diag(S) for S in c.cov]))
    r = (cv / plain).ravel()
    se = r.std(ddof=1) / math.sqrt(r.size)
    msg = f"σ ratio {r.mean():.3f} ± {se:.3f}, rms {np.sqrt(np.mean((r - 1) ** 2)):.3f}: {np.round(r, 3)}"
    print(msg)
    assert abs(r.mean() - 1) <= 3 * se and se < 0.05 and np.sqrt(np.mean((r - 1) ** 2)) < 0.10, msg
    assert (lin / plain).mean() < r.mean()
    # the bias: the plain mean's, to its own error and the method's
    plain_bias = c.meas.mean(axis=0) - np.array([c.fn.expected[i] for i in c.fn.ids])
    got = np.array([[r_["bias_u_px"], r_["bias_v_px"]] for r_ in rows])
    assert (np.abs(got - plain_bias) < 0.5 * plain).all(), np.round((got - plain_bias) / plain, 3)
    # the render's rows are these statistics (the same seeds)
    rendered = render_default(cn.measure_frame, c.scene, c.sensor, c.fr, c.rad, c.img, b"",
                              pose_frames=c.frames)
    mine = cn.pose_rows(rendered + c.rows1)[:len(c.fr.active)]
    by_led = {r_["led_id"]: r_ for r_ in mine}
    for j, lid in enumerate(c.fn.ids):
        assert by_led[lid]["sigma_u_px"] == pytest.approx(cv[j, 0], rel=1e-9)
        assert by_led[lid]["bias_v_px"] == pytest.approx(got[j, 1], rel=1e-9)


# ------------------------------------------------------------------ the ML solve at the bound
@needs_kernel
def test_ml_solve_sits_at_the_bound(ci_exposures):
    """The bound from the table's covariances (the first-order model and the render's
    exposures, pooled over the pose: :func:`method_rows`); T = 200 other exposures of the same frame, each detected and solved by maximum
    likelihood from the true pose, give a position covariance whose trace must be within 3 s.e.
    of the bound's or above it, and efficiency ≥ 0.8.

    The s.e. of the ratio trace(ML) / trace(bound) combines both estimates' sampling errors (from a
    bootstrap over the trials and over those exposures: for Gaussian errors about
    sqrt(2 tr Σ² / (T − 1)) / tr Σ for the ML trace, ≤ 10 % at T = 200)."""
    c = ci_exposures
    scene, fn, fr = c.scene, c.fn, c.fr
    T, K = 200, cn.control_counts(c.frames)[fr.active[0]]
    trial = np.stack([fn.centroids(fn.exposure(c.rad, rng(scene.seed, "ml-check", fr.frame_id, t)))
                      for t in range(T)])
    assert np.isfinite(trial).all()
    ids = fn.ids
    X = fn.leds.positions[[int(np.flatnonzero(fn.leds.ids == i)[0]) for i in ids]]
    R0, C0 = fr.pose.R_wc, fr.pose.C

    def bound_trace(sel):
        st = method_rows(c, sel)
        cov = bound.covariances(*(np.array([s_[k] for s_ in st]) for k in ("sigma_u_px", "sigma_v_px", "rho")))
        return np.trace(bound.crlb_position_cov(fn.camera, (R0, C0), X, cov_px=cov)), cov

    b, cov = bound_trace(np.arange(K))
    # the same number through the dataset's path: measure_frame's rows, frame_bound_tables
    rows = cn.pose_rows(render_default(cn.measure_frame, scene, c.sensor, fr, c.rad, c.img, b"",
                                       pose_frames=c.frames) + c.rows1)[:len(fr.active)]
    tb = bound.frame_bound_tables(fn.camera, _truth({fr.frame_id: (R0, C0)}),
                                  pd.DataFrame(dict(frame_id=fr.frame_id, led_id=ids)), fn.leds,
                                  pd.DataFrame(rows), pd.DataFrame(dict(frame_id=fr.frame_id, led_id=ids,
                                                                        u_px=[fn.expected[i][0] for i in ids],
                                                                        v_px=[fn.expected[i][1] for i in ids])))
    assert tb["crlb_rmse_3d_m"][0] ** 2 == pytest.approx(b, rel=1e-9)
    C = np.array([bound.ml_pose(fn.camera, X, trial[t], cov, R0, C0)[1] for t in range(T)])
    ml = np.trace(np.cov(C.T))
    ratio = ml / b
    g = np.random.default_rng(0)
    boots = []
    for _ in range(200):
        i, j = g.integers(0, K, K), g.integers(0, T, T)
        boots.append(np.trace(np.cov(C[j].T)) / bound_trace(i)[0])
    se = float(np.std(boots))
    msg = (f"trace ML {ml:.3e} m², bound {b:.3e} m², ratio {ratio:.3f} ± {se:.3f}; "
           f"efficiency {math.sqrt(1 / ratio):.3f}")
    print(msg)
    assert ratio >= 1 - 3 * se, msg
    assert math.sqrt(1 / ratio) >= 0.8, msg
    assert se < 0.2, msg


def test_a_dataset_without_the_table_gets_it_on_resume(tmp_path, caplog):
    """A dataset rendered before truth/centroid_noise.csv existed (here: its table and record
    removed) is completed by a rerun of the render: the table written, the images kept as they
    were (not rewritten), and a warning says what is being done."""
    import json
    import logging

    scene = load_scene("scenes/ci-small.yaml")
    out = tmp_path / "ds"
    rendering.render_dataset(scene, out, progress=False, max_poses=1)
    first = pd.read_csv(out / cn.TABLE)
    man = json.loads((out / "manifest.json").read_text())
    images = {k: (out / k).stat().st_mtime_ns for k in man["files"] if k.startswith("images/")}
    del man["files"][cn.TABLE], man["meta"]["centroid_noise"]
    (out / "manifest.json").write_text(json.dumps(man))
    (out / cn.TABLE).unlink()
    (out / ".occbench.journal").unlink(missing_ok=True)
    with caplog.at_level(logging.WARNING, logger="occbench"):
        rendering.render_dataset(scene, out, progress=False, max_poses=1)
    assert "centroid noise" in caplog.text
    again = pd.read_csv(out / cn.TABLE)
    pd.testing.assert_frame_equal(first, again)
    assert {k: (out / k).stat().st_mtime_ns for k in images} == images
    assert not list((out / "truth").glob(".centroid_noise*"))


def test_a_photo_pipelines_covariance_is_pooled_over_the_pose_by_degrees_of_freedom():
    from benchmark.detect.noise_table import pool_pose
    g = np.random.default_rng(5)
    C = np.array([[0.04, 0.01], [0.01, 0.09]])
    rows_, samples = [], []
    for f, n in enumerate((16, 8, 5)):                          # three frames, one LED
        x = g.multivariate_normal([10.0 + f, 20.0], C, n)
        samples.append(x - x.mean(0))
        S = np.cov(x.T, ddof=1)
        rows_.append(dict(frame_id=f, led_id=3, sigma_u_px=np.sqrt(S[0, 0]), sigma_v_px=np.sqrt(S[1, 1]),
                          rho=S[0, 1] / np.sqrt(S[0, 0] * S[1, 1]), bias_u_px=0.1 * f, bias_v_px=0.0,
                          n_exposures=n))
    rows_.append(dict(frame_id=0, led_id=4, sigma_u_px=np.nan, sigma_v_px=np.nan, rho=np.nan,
                      bias_u_px=np.nan, bias_v_px=np.nan, n_exposures=0))
    pooled = pool_pose(rows_)
    d = np.vstack(samples)
    S = d.T @ d / (len(d) - 3)                                  # the pooled within-frame covariance
    for r, before in zip(pooled[:3], rows_):
        assert r["sigma_u_px"] == pytest.approx(np.sqrt(S[0, 0]), rel=1e-9)
        assert r["sigma_v_px"] == pytest.approx(np.sqrt(S[1, 1]), rel=1e-9)
        assert r["rho"] == pytest.approx(S[0, 1] / np.sqrt(S[0, 0] * S[1, 1]), rel=1e-9)
        assert r["bias_u_px"] == before["bias_u_px"] and r["n_exposures"] == before["n_exposures"]
    assert np.isnan(pooled[3]["sigma_u_px"])


def test_panels_are_measured_by_plain_exposures_with_the_scenes_detector():
    """A panel's centre is its line centroid (``shape_model='any'``), which the disk fit's
    gradient does not predict: office-panels (raw) is measured by plain exposures, pooled over
    the pose, with the detector settings its evaluation uses; ci-small (raw disks) by the
    first-order model; a photo pipeline by plain exposures."""
    panels, ci, photo = (load_scene(f"scenes/{n}.yaml") for n in ("office-panels", "ci-small", "paper-exp-realistic"))
    assert not cn.linearised(panels.camera.sensor, params.detect_params(panels))
    assert cn.linearised(ci.camera.sensor, params.detect_params(ci))
    assert not cn.linearised(photo.camera.sensor, params.detect_params(photo))
    fr = P.plan(panels)[0]
    cam = P.scene_camera(panels)
    fn = cn.FrameNoise(panels, Sensor.from_spec(panels.camera, panels.render.scale), fr.pose, fr.active,
                       np.zeros((cam.height, cam.width), np.uint16))
    assert fn.kw["params"] == params.detect_params(panels) and fn.kw["params"].shape_model == "any"
    rows_ = [dict(frame_id=f, led_id=1, sigma_u_px=s, sigma_v_px=s, rho=0.0, bias_u_px=0.0, bias_v_px=0.0,
                  n_exposures=16, _plain=True) for f, s in ((0, 0.1), (1, 0.2))]
    pooled = cn.pose_rows(rows_)
    assert pooled[0]["sigma_u_px"] == pytest.approx(math.sqrt((0.01 + 0.04) / 2)) and "_plain" not in pooled[0]


@pytest.mark.parametrize("yaw", [0.3, 0.9])
def test_line_centres_are_the_detectors_panel_centres(yaw):
    """``detect.line_centres`` (no disk fits) gives :func:`detect`'s ids and centres for panels
    (``shape_model='any'``), bit for bit: striped panels with noise, two of them in one image,
    with a frame's levels and without."""
    from benchmark.core.camera import Camera
    from benchmark.detect import DetectParams, detect, line_centres
    from benchmark.core.frames import LedMap
    from test_led_shapes import _striped
    cam = Camera.from_spec(load_scene("scenes/ci-small.yaml").camera, 0.5)
    leds = LedMap(np.arange(2), np.zeros((2, 3)), np.full(2, 0.1), np.zeros(2))
    a, ca = _striped(100.3, 120.6, ("rect", 30.0, 18.0, yaw), 8, 1.5)
    b, cb = _striped(220.7, 110.2, ("rect", 24.0, 24.0, -yaw), 8, 1.5)
    g = np.random.default_rng(2)
    kw = dict(black_level=20, expected={0: tuple(ca), 1: tuple(cb)}, params=DetectParams(shape_model="any"))
    lv: dict = {}
    detect(20 + 800 * (a + b) + g.normal(0, 3.0, a.shape), cam, leds, levels_out=lv, mode="oracle", **kw)
    for k in range(6):
        img = (20 + 800 * (a + b) + g.normal(0, 3.0, a.shape)).astype(np.float32)
        for levels in (None, lv):
            want = detect(img, cam, leds, mode="oracle", levels=levels, **kw)
            got = line_centres(img, cam, leds, levels=levels, **kw)
            assert len(want) == 2 and got is not None
            np.testing.assert_array_equal(got.led_id, want.led_id)
            np.testing.assert_array_equal(got.u, want.u)
            np.testing.assert_array_equal(got.v, want.v)


def test_exposures_per_frame_give_each_led_its_degrees_of_freedom_over_the_pose():
    """paper-sim's pose: 7 frames lighting 3 to 9 LEDs; an LED lit in n of them gets
    1 + ceil(dof / n) exposures in each, so Σ (k − 1) ≥ dof for every LED (the control variate's
    7, at least 3 in a frame; panels' plain exposures 48), the control variate at 41 % (138) of
    the detections that 8 exposures in every frame took."""
    scene = load_scene("scenes/paper-sim.yaml")
    frames = [f for f in P.plan(scene) if f.pose.pose_id == 0]
    for dof in (cn.CONTROL_DOF, cn.PLAIN_DOF):
        k = cn.control_counts(frames, dof)
        lit = {i: sum(i in f.active for f in frames) for i in k}
        assert all(lit[i] * (k[i] - 1) >= dof for i in k)
        assert all(lit[i] * (k[i] - 2) < dof or k[i] == cn.CONTROL_MIN for i in k)   # (no more than needed)
    spent = sum(cn.control_counts(frames)[i] for f in frames for i in f.active)
    assert spent <= 0.42 * 8 * sum(len(f.active) for f in frames), spent
    assert cn.control_counts(frames)[5] == 8 and cn.control_counts(frames)[0] == 3


def test_frame_levels_are_what_a_detection_reports():
    """``detect.frame_levels`` (no blob measured) gives the levels and stripe axis that
    ``detect(levels_out=...)`` gives: a synthetic striped frame, one with no blob, and one whose
    background rises across it (a window-lit wall), where panels' noise (``shape_model='any'``)
    comes from nearby pixels' differences, below the whole frame's MAD."""
    from benchmark.core.camera import Camera
    from benchmark.detect import DetectParams, detect, frame_levels
    from benchmark.core.frames import LedMap
    from test_led_shapes import _striped
    cam = Camera.from_spec(load_scene("scenes/ci-small.yaml").camera, 0.5)
    leds = LedMap(np.arange(2), np.zeros((2, 3)), np.full(2, 0.1), np.zeros(2))
    a, _ = _striped(100.3, 120.6, ("ring", 0.0, 14.0), 8, 1.5)
    b, _ = _striped(220.7, 110.2, ("rect", 24.0, 24.0, 0.4), 8, 3.0)
    g = np.random.default_rng(3)
    wall = np.linspace(0.0, 60.0, a.shape[1])[None, :] * np.ones((a.shape[0], 1))
    for blobs, img in ((True, 20 + 800 * (a + b) + g.normal(0, 3.0, a.shape)), (False, 20 + g.normal(0, 3.0, a.shape)),
                       (True, 20 + wall + 800 * (a + b) + g.normal(0, 3.0, a.shape))):
        img = np.round(img).astype(np.uint16)
        for params in (DetectParams(), DetectParams(shape_model="any")):
            want: dict = {}
            detect(img, cam, leds, black_level=20, levels_out=want, params=params, mode="oracle", expected={})
            assert frame_levels(img, cam, leds, black_level=20, params=params, mode="oracle") == want
            assert ("axis" in want) == blobs and {"background", "sigma", "peak"} <= set(want)


def test_the_bound_leaves_cut_blobs_out_where_every_solver_does():
    """A frame with 4 whole blobs and a cut one: the bound's LEDs are the 4 whole ones (every
    built-in solver then leaves the cut one out); with 3 whole ones the cut one stays (a 4-LED
    solver uses it, and its noise is unknown: the frame's bound is NaN); blobs without id never."""
    from benchmark.score.bound import SPARE_CUT_LEDS, whole_where_enough
    assert SPARE_CUT_LEDS == 4
    det = pd.DataFrame({"frame_id": [0] * 6 + [1] * 4, "led_id": [0, 1, 2, 3, 4, -1, 0, 1, 2, 3],
                        "truncated": [0, 0, 0, 0, 1, 0, 0, 0, 0, 1]})
    got = whole_where_enough(det)
    assert got[got.frame_id == 0].led_id.tolist() == [0, 1, 2, 3]
    assert got[got.frame_id == 1].led_id.tolist() == [0, 1, 2, 3]
    assert whole_where_enough(det.drop(columns="truncated")).led_id.tolist() == [0, 1, 2, 3, 4, 0, 1, 2, 3]


# ------------------------------------------------- never singular as written, never trusted blind
def _written(rows_):
    """Rows as the table holds them: through the writer's bytes and back, validated."""
    import io
    df = pd.read_csv(io.BytesIO(cn.part_bytes(rows_)))
    cn.check_table("t.csv", df, df.frame_id, df.led_id)
    return df


def test_perfectly_correlated_exposures_give_a_positive_definite_covariance():
    """u and v moving together in every exposure (v = 2u + c), or not at all: the sample
    covariance is singular; the row keeps the sample σ's and takes |ρ| = ν/(ν + 1) (ν = K − 1),
    σ at least MIN_SIGMA_PX, and passes the strict reader."""
    g = np.random.default_rng(7)
    u = g.normal(0.0, 0.05, 8)
    xy = np.stack([100 + u, 50 - 2 * u], axis=1)
    s = cn.blob_stats(xy, (100.0, 50.0))
    assert s["sigma_u_px"] == pytest.approx(np.std(u, ddof=1), rel=1e-12)
    assert s["sigma_v_px"] == pytest.approx(2 * np.std(u, ddof=1), rel=1e-12)
    assert s["rho"] == -7 / 8                                     # the sample's is -1
    still = cn.blob_stats(np.tile([100.2, 50.1], (8, 1)), (100.0, 50.0))
    assert still["sigma_u_px"] == still["sigma_v_px"] == cn.MIN_SIGMA_PX and still["rho"] == 0.0
    raw = cn.blob_stats(xy, (100.0, 50.0), pooled=True)             # (a photo's frame, pooled next)
    assert raw["rho"] == pytest.approx(-1.0, abs=1e-12)
    pooled = cn.pool_pose([dict(frame_id=f, led_id=3, **raw) for f in (0, 1)])
    assert pooled[0]["rho"] == pytest.approx(-14 / 15) and pooled[0]["sigma_u_px"] == pytest.approx(s["sigma_u_px"])
    for r in (s, still, pooled[0]):
        S = bound.covariances(r["sigma_u_px"], r["sigma_v_px"], r["rho"])
        assert np.linalg.eigvalsh(S).min() > 0
    df = _written([{**r, "frame_id": 0, "led_id": i} for i, r in enumerate((s, still, pooled[0]))])
    assert (df.rho.abs() < 1).all()


def test_the_control_variate_where_the_model_is_no_model():
    """The model's prediction scatters 4 times as far as the detector's centroid along v (a dim,
    striped blob: the case that wrote ρ = -1 and σ_v = 0.011 px where the exposures scatter by
    1.5 px): cov_lin + Δ is indefinite, and the row is the exposures' own covariance and mean;
    where the detector follows its model (Δ small), the control variate as before."""
    g = np.random.default_rng(11)
    K = 8
    cov_lin = np.array([[0.016, 0.18], [0.18, 12.4]])
    z = g.standard_normal((K, 2))
    z = (z - z.mean(0)) @ np.linalg.inv(np.linalg.cholesky(np.cov(z.T)).T)      # sample cov = I
    pred = z @ np.linalg.cholesky(1.5 * cov_lin).T        # 8 draws that scatter 1.5 times as far
    xy = np.array([71.7, 72.6]) + pred * [1.0, 0.25] + g.normal(0, [0.01, 0.3], (K, 2))
    st = cn.control_stats(cov_lin, np.array([71.7, 72.6]), xy, pred, (71.75, 72.84))
    S = np.cov(xy.T)
    assert np.linalg.eigvalsh(cov_lin + S - np.cov(pred.T)).min() < 0     # (clipped: it was singular)
    assert st["sigma_u_px"] == pytest.approx(math.sqrt(S[0, 0]), rel=1e-12)
    assert st["sigma_v_px"] == pytest.approx(math.sqrt(S[1, 1]), rel=1e-12)
    assert st["rho"] == pytest.approx(S[0, 1] / math.sqrt(S[0, 0] * S[1, 1]), rel=1e-12)
    assert st["bias_v_px"] == pytest.approx(xy[:, 1].mean() - 72.84, rel=1e-12)
    follows = cn.control_stats(cov_lin, np.array([71.7, 72.6]), 71.7 + pred + 1e-3 * g.normal(size=(K, 2)),
                               pred, (71.75, 72.84))
    assert follows["sigma_v_px"] == pytest.approx(math.sqrt(cov_lin[1, 1]), rel=0.01)
    assert not cn.model_in_range(cov_lin[None])[0] and cn.model_in_range(1e-4 * np.eye(2)[None])[0]
    assert cn.model_in_range(np.full((1, 2, 2), np.nan))[0]        # (its NaN row comes later)
    _written([dict(frame_id=0, led_id=0, **st), dict(frame_id=0, led_id=1, **follows)])


@pytest.fixture(scope="module")
def tiny_ci(tmp_path_factory):
    """ci-small at 1/4 scale, one pose (two frames), low spp: a real dataset with its table."""
    from benchmark.run.cli import main
    root = tmp_path_factory.mktemp("tiny") / "ds"
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(root), "--scale", "0.25",
                 "--spp", "4", "--poses", "1"]) == 0
    return root


def _tamper(edit):
    """A mutation of truth/centroid_noise.csv's text cells at its first measured row (i)."""
    def f(ds):
        df = pd.read_csv(ds / cn.TABLE, dtype=str, keep_default_na=False)
        i = int(np.flatnonzero(df.sigma_u_px != "")[0])
        df = edit(df, i)
        df.to_csv(ds / cn.TABLE, index=False)
        rehash(ds)
        return i, df
    return f


def _cell(col, val):
    def edit(df, i):
        df.loc[i, col] = val
        return df
    return edit


def _duplicate(df, i):
    return pd.concat([df, df.iloc[[i]]], ignore_index=True)


TAMPERED = [
    # (label, edit, the column named, what the line says); the row is the edited one
    ("negative sigma", _cell("sigma_u_px", "-0.01"), "sigma_u_px", "-0.01 must be a finite number > 0"),
    ("zero sigma", _cell("sigma_v_px", "0"), "sigma_v_px", "must be a finite number > 0"),
    ("rho 1", _cell("rho", "1"), "rho", "1.0 must be finite and strictly between -1 and 1"),
    ("rho -1", _cell("rho", "-1"), "rho", "strictly between -1 and 1"),
    ("rho 1.5", _cell("rho", "1.5"), "rho", "1.5 must be finite"),
    ("NaN rho in a measured row", _cell("rho", ""), "rho", "NaN where the row's other statistics are measured"),
    ("NaN bias in a measured row", _cell("bias_v_px", "nan"), "bias_v_px", "NaN where"),
    ("infinite bias", _cell("bias_u_px", "inf"), "bias_u_px", "inf must be finite"),
    ("text", _cell("sigma_u_px", "small"), "sigma_u_px", "'small' is not a number"),
    ("unknown frame", _cell("frame_id", "99"), "frame_id", "99 is not a frame of frames.csv"),
    ("unknown LED", _cell("led_id", "42"), "led_id", "42 is not an LED of leds.csv"),
    ("one exposure", _cell("n_exposures", "1"), "n_exposures", "at least 2 exposures"),
]


@pytest.mark.parametrize("label,edit,col,what", TAMPERED, ids=[t[0] for t in TAMPERED])
def test_a_tampered_noise_table_is_refused(tiny_ci, tmp_path, capsys, label, edit, col, what):
    """Through the bound's reading path (``read_table``, what ``frame_bound`` calls) and through
    ``occbench evaluate`` (exit 2, one line naming the file, row and column; no report)."""
    import shutil
    from benchmark import open_dataset
    from benchmark.core.exceptions import DatasetError
    from benchmark.run.cli import main
    ds = tmp_path / "ds"
    shutil.copytree(tiny_ci, ds)
    i, df = _tamper(edit)(ds)
    where = f"{ds / cn.TABLE}: row {i + 2} (frame_id {df.frame_id[i]}, led_id {df.led_id[i]}), column {col}: "
    with pytest.raises(DatasetError) as err:
        cn.read_table(open_dataset(ds))
    assert str(err.value).startswith(where) and what in str(err.value), str(err.value)
    out = tmp_path / "report"
    assert main(["--quiet", "evaluate", str(ds), "--out", str(out), "--solver", "pnp_sqpnp"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"occbench: error: {err.value}"]
    assert not out.exists()


def test_a_duplicate_noise_row_is_refused(tiny_ci, tmp_path):
    import shutil
    from benchmark import open_dataset
    from benchmark.core.exceptions import DatasetError
    ds = tmp_path / "ds"
    shutil.copytree(tiny_ci, ds)
    i, df = _tamper(_duplicate)(ds)
    with pytest.raises(DatasetError, match=rf"row {len(df) + 1} \(frame_id {df.frame_id[i]}, led_id "
                                           rf"{df.led_id[i]}\), column frame_id, led_id: a second row "
                                           rf"for this frame and LED \(the first is row {i + 2}\)"):
        cn.read_table(open_dataset(ds))


def test_the_writers_table_and_its_not_measured_rows_are_read(tiny_ci):
    """The render's own table passes, its NaN rows (LEDs switched on but not seen: the bound
    leaves their frames out) kept as NaN in full, and no row singular."""
    from benchmark import open_dataset
    text = pd.read_csv(tiny_ci / cn.TABLE, dtype=str, keep_default_na=False)
    df = cn.read_table(open_dataset(tiny_ci))
    nan = df[list(cn.STATS)].isna()
    assert nan.any().any() and (nan.all(axis=1) == nan.any(axis=1)).all()
    assert (nan.all(axis=1).to_numpy() == (text.sigma_u_px == "").to_numpy()).all()
    assert (df.rho.abs() < 1).all() or df.rho.isna().any()
    assert (df.dropna().rho.abs() < 1).all() and (df.dropna().sigma_u_px > 0).all()


def test_a_blob_outside_the_models_range_is_measured_by_plain_exposures():
    """ci-small at 1/4 scale, pose 3's 9-LED frame: LED 7 is dim and striped, and its first-order
    model gives σ_v 3.5 px where the detector's centroid scatters by 1.5 px (200 exposures).  The
    control variate wrote ρ = -1 and σ_v = 0.011 px for it; now the blob is measured by
    :data:`PLAIN_DOF` + 1 plain exposures of its frame: σ within 3 standard errors (1/sqrt(2·48)
    each) of the 200 exposures' (measured 0.76 and 0.93 of them), |ρ| < 1; the frame's other
    blobs as before, by the control variate."""
    from benchmark.render import render_pose, setup_variant
    from benchmark.render.optics import apply_to_layers
    d = load_scene("scenes/ci-small.yaml").to_dict()
    d["render"] = {**d["render"], "scale": 0.25, "spp": 4}
    scene = scene_from_dict(d, "ci-small at 1/4")
    setup_variant(scene.render.variant)
    frames = [f for f in P.plan(scene) if f.pose.pose_id == 3]
    layers = apply_to_layers(render_pose(scene, P.scene_camera(scene), frames[0].pose),
                             scene.camera.optics, scene.render.scale)
    sensor = Sensor.from_spec(scene.camera, scene.render.scale)
    fr = frames[1]
    rad, img, _ = expose_frame(scene, sensor, layers, fr)
    fn = cn.FrameNoise(scene, sensor, fr.pose, fr.active, img)
    j = fn.ids.index(7)
    assert np.sqrt(fn.linear(rad)[0][j, 1, 1]) > 3.0 > cn.LINEAR_MAX_SIGMA_PX
    rows_ = render_default(cn.measure_frame, scene, sensor, fr, rad, img, b"", pose_frames=frames)
    assert [r_["led_id"] for r_ in rows_ if "_cv" not in r_] == [7]
    row = cn.pose_rows(rows_)[fr.active.index(7)]
    plain = np.array([fn.centroids(fn.exposure(rad, rng(scene.seed, "plain-check", fr.frame_id, k)), [j])[j]
                      for k in range(200)])
    want = np.sqrt(np.diag(np.cov(plain.T)))
    got = np.array([row["sigma_u_px"], row["sigma_v_px"]])
    print(f"σ {np.round(got, 3)} against 200 exposures' {np.round(want, 3)}, ρ {row['rho']:.2f}")
    assert want[1] > 1.0 and row["n_exposures"] == cn.PLAIN_DOF + 1 and abs(row["rho"]) < 1
    assert np.all(np.abs(got / want - 1) < 3 / math.sqrt(2 * cn.PLAIN_DOF))
    _written(cn.pose_rows(rows_))
