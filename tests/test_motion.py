"""A moving phone: the motion model, its clock, and the renderer against known answers.

The known answer of issue 13: a moving LED's rendered centroid is where an independent per-line
projection puts it, each line seeing the LED at its own time, averaged over its exposure.
"""
from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from benchmark.world import motion as M
from benchmark.core.camera import Camera
from benchmark.core.frames import Pose, visible
from benchmark.world.geometry import led_map, poses
from benchmark.core.photometry import led_radiance
from benchmark.scene import load_scene, scene_from_dict

pytest.importorskip("mitsuba")
import benchmark.render as R  # noqa: E402
from benchmark.render import builder, windows  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
V = np.array([2.0, -1.2, 0.3])            # m/s: a brisk hand, so that the skew is pixels
W = np.array([0.10, -0.15, 0.60])         # rad/s


def ci_scene(readout="rows", distortion=True, exposure_s=None, radius_m=None):
    d = load_scene(os.path.join(ROOT, "scenes", "ci-small.yaml")).to_dict()
    d["camera"]["sensor"]["readout"] = readout
    if not distortion:
        d["camera"]["distortion"] = {"k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0}
    if exposure_s is not None:
        d["camera"]["sensor"]["exposure_s"] = exposure_s
    if radius_m is not None:
        d["leds"]["shape"]["radius_m"] = radius_m
    return scene_from_dict(d)


# ------------------------------------------------------------------------------- the model
def test_pose_at_is_the_constant_velocity_motion():
    p = M.with_motion(poses(ci_scene())[1], V, W)
    assert np.array_equal(M.pose_at(p, 0.0).C, p.C)
    np.testing.assert_allclose(M.pose_at(p, 0.0).R_wc, p.R_wc, atol=1e-15)
    a, b = 0.013, -0.004
    q = M.pose_at(M.pose_at(p, a), b)                # constant world-frame ω: a group
    np.testing.assert_allclose(q.C, M.pose_at(p, a + b).C, atol=1e-15)
    np.testing.assert_allclose(q.R_wc, M.pose_at(p, a + b).R_wc, atol=1e-14)
    h = 1e-6                                         # dR/dt = [ω]x R, dC/dt = v
    dR = (M.pose_at(p, h).R_wc - M.pose_at(p, -h).R_wc) / (2 * h)
    Wx = np.array([[0, -W[2], W[1]], [W[2], 0, -W[0]], [-W[1], W[0], 0]])
    np.testing.assert_allclose(dR, Wx @ p.R_wc, atol=1e-8)
    np.testing.assert_allclose((M.pose_at(p, h).C - M.pose_at(p, -h).C) / (2 * h), V, atol=1e-8)
    ref = Rotation.from_rotvec(W * 0.02).as_matrix() @ p.R_wc        # an independent Exp
    np.testing.assert_allclose(M.rotation_at(p, 0.02), ref, atol=1e-14)


def test_readout_clock_matches_the_sensor_and_is_centred():
    for readout in ("rows", "columns"):
        scene = ci_scene(readout)
        for scale in (1.0, 0.5, 0.3):
            cam = Camera.from_spec(scene.camera, scale)
            ro = M.Readout.of(scene, cam)
            # Camera.from_spec rescales row_time_s by its own formula
            assert ro.line_time_s == pytest.approx(cam.row_time_s, rel=1e-12)
            assert ro.n_lines == (cam.height if readout == "rows" else cam.width)
            assert ro.axis == (0 if readout == "rows" else 1)
            mids = ro.line_start(np.arange(ro.n_lines)) + ro.exposure_s / 2
            assert abs(mids.mean()) < 1e-15                  # t = 0: the exposure's time centroid
            # compose's window of line s, [t0 + s lt, t0 + s lt + exposure], from mid-readout
            s = np.array([0, 7, ro.n_lines - 1])
            np.testing.assert_allclose(ro.line_start(s), s * ro.line_time_s - ro.origin_s,
                                       atol=1e-15)
            lo, hi = ro.span
            assert lo == pytest.approx(-hi) and hi == pytest.approx(ro.origin_s)


def test_draw_motion():
    v, w = M.draw_motion(7, 3, 1.25, 30.0)
    assert np.linalg.norm(v) == pytest.approx(1.25, rel=1e-12)
    assert np.linalg.norm(w) == pytest.approx(np.radians(30.0), rel=1e-12)
    v2, w2 = M.draw_motion(7, 3, 1.25, 30.0)
    assert np.array_equal(v, v2) and np.array_equal(w, w2)              # seeded, no global state
    assert not np.allclose(M.draw_motion(7, 4, 1.25, 30.0)[0], v)
    v0, w0 = M.draw_motion(7, 3, 0.0, 30.0)
    assert not np.any(v0) and not np.any(np.signbit(v0)) and np.array_equal(w0, w)
    # isotropic: each component has mean 0 and mean square 1/3
    n = 3000
    U = np.array([M.draw_motion(11, i, 1.0, 0.0)[0] for i in range(n)])
    se = np.sqrt(1 / (3 * n))
    assert np.all(np.abs(U.mean(0)) < 5 * se), U.mean(0)
    assert np.all(np.abs((U ** 2).mean(0) - 1 / 3) < 0.03), (U ** 2).mean(0)


def test_pose_motion_defaults_and_old_pickles():
    p = Pose(3, np.array([1.0, 2.0, 0.0]), np.eye(3))
    assert not p.moving and np.array_equal(np.asarray(p.velocity), np.zeros(3))
    assert M.with_motion(p, [0, 0, 1e-3], [0, 0, 0]).moving
    assert M.with_motion(p, [0, 0, 0], [1e-3, 0, 0]).moving
    assert not M.with_motion(p, [0, 0, 0], [0, 0, 0]).moving
    p.__dict__.pop("velocity")                 # what a pose pickled before the motion holds
    p.__dict__.pop("angular_velocity")
    q = pickle.loads(pickle.dumps(p))
    assert not q.moving and q.pose_id == 3 and np.array_equal(q.C, p.C)
    with pytest.raises(ValueError, match="finite"):
        M.with_motion(p, [np.nan, 0, 0], [0, 0, 0])


def test_truth_row_and_mid_readout_pixels():
    scene = ci_scene()
    cam = Camera.from_spec(scene.camera, 0.5)
    p = M.with_motion(poses(scene)[2], V, W)
    row = M.truth_row(p)
    assert list(row) == ["x_m", "y_m", "z_m", "qw", "qx", "qy", "qz", *M.MOTION_COLUMNS]
    assert [row[k] for k in M.MOTION_COLUMNS] == [*V, *W]
    assert [row[k] for k in ("x_m", "y_m", "z_m")] == list(p.C)
    np.testing.assert_allclose([row[k] for k in ("qw", "qx", "qy", "qz")], p.quaternion)
    X = led_map(scene).positions
    np.testing.assert_array_equal(M.mid_readout_pixels(cam, p, X), cam.project(X, p.R_wc, p.C))


# --------------------------------------------------------------------- the sensor's rays

def _plugin_rays(sensor, ps, xi):
    import mitsuba as mi
    ray, _ = sensor.sample_ray(mi.Float(xi), mi.Float(0.5), mi.Point2f(ps[:, 0], ps[:, 1]),
                               mi.Point2f(0.5, 0.5))
    return np.array(ray.o).reshape(3, -1).T, np.array(ray.d).reshape(3, -1).T


@pytest.mark.parametrize("readout", ["rows", "columns"])
def test_moving_sensor_traces_each_ray_from_the_pose_at_its_time(readout):
    """Rays of the plugin against an independent computation (scipy's rotations): each film
    sample's time from its line and time sample, its ray from the pose at that time."""
    import mitsuba as mi
    from benchmark.render import sensor_plugin as sp
    scene = ci_scene(readout)
    cam = Camera.from_spec(scene.camera, 0.5)
    R.setup_variant(scene.render.variant)
    sp.register()
    ro = M.Readout.of(scene, cam)
    p = M.with_motion(poses(scene)[1], V, W)

    def sensor(pose, moving):
        return mi.load_dict(sp.sensor_dict(cam, pose, builder.film_dict(cam.width, cam.height),
                                           builder.sampler_dict(1), readout=ro if moving else None))
    g = np.random.default_rng(5)
    ps, xi = g.random((2000, 2)), g.random(2000)
    o, d = _plugin_rays(sensor(p, True), ps, xi)
    px = ps * [cam.width, cam.height]                       # Mitsuba film position
    t = ro.line_start(np.floor(px[:, 1 - ro.axis])) + xi * ro.exposure_s
    assert t.min() < 0.8 * ro.span[0] and t.max() > 0.8 * ro.span[1]
    xn = cam.undistort_normalized(px - 0.5)
    dc = np.column_stack([xn, np.ones(len(xn))])
    dc /= np.linalg.norm(dc, axis=1, keepdims=True)
    d_ref = Rotation.from_rotvec(W[None] * t[:, None]).apply(dc @ p.R_wc.T)
    o_ref = p.C + V * t[:, None] + d_ref * (1e-4 / dc[:, 2:])         # (near clip 1e-4)
    assert np.abs(d - d_ref).max() < 1e-6 and np.abs(o - o_ref).max() < 1e-6
    # a moving sensor told no motion traces exactly the still sensor's rays
    still = M.with_motion(p, np.zeros(3), np.zeros(3))
    for a, b in zip(_plugin_rays(sensor(still, True), ps, xi), _plugin_rays(sensor(p, False), ps, xi)):
        assert np.array_equal(a, b)


def test_still_pose_renders_the_same_bytes_with_explicit_zero_motion():
    scene = ci_scene()
    cam = Camera.from_spec(scene.camera, 0.125)
    p = poses(scene)[0]
    a = R.render_pose(scene, cam, p, spp=4)
    b = R.render_pose(scene, cam, M.with_motion(p, np.zeros(3), np.zeros(3)), spp=4)
    c = R.render_pose(scene, cam, M.with_motion(p, V, W), spp=4)
    for i in range(9):
        assert np.array_equal(a.leds[i], b.leds[i])
    assert not np.array_equal(a.leds[4], c.leds[4])


# ------------------------------------------------------------------- the rendered centroid
def moving_coverage(cam, pose, ro, center, radius, box, n=12, J=4):
    """Exact (to 1/(n² J)) time-averaged fraction of each pixel of ``box`` whose ray, from the
    pose at the time of its line, hits the horizontal disk: a ray caster of its own."""
    x0, y0, x1, y1 = box
    o = (np.arange(n) + 0.5) / n - 0.5
    U, Vv = np.meshgrid((np.arange(x0, x1 + 1)[:, None] + o).ravel(),
                        (np.arange(y0, y1 + 1)[:, None] + o).ravel())
    line = np.rint(Vv if ro.axis == 0 else U).ravel()         # the pixel's line index
    xn = cam.undistort_normalized(np.stack([U.ravel(), Vv.ravel()], -1))
    d0 = np.column_stack([xn, np.ones(len(xn))]) @ pose.R_wc.T
    hits = np.zeros(len(xn))
    for j in range(J):
        t = ro.line_start(line) + (j + 0.5) / J * ro.exposure_s
        d = Rotation.from_rotvec(np.asarray(pose.angular_velocity)[None] * t[:, None]).apply(d0)
        C = pose.C + np.asarray(pose.velocity)[None] * t[:, None]
        s = (center[2] - C[:, 2]) / d[:, 2]
        X = C + s[:, None] * d
        hits += (s > 0) & (((X[:, :2] - center[:2]) ** 2).sum(1) <= radius ** 2)
    h, w = y1 - y0 + 1, x1 - x0 + 1
    return (hits / J).reshape(h, n, w, n).mean(axis=(1, 3))


def _band(y, rho):
    """Area of a disk of radius ``rho`` (centred at 0) below ``y``."""
    z = np.clip(y / rho, -1.0, 1.0)
    return rho ** 2 * (np.arcsin(z) + z * np.sqrt(1 - z ** 2) + np.pi / 2)


def per_line_centroid(cam, pose, ro, center, radius, J=16):
    """The independent answer: on each line, the LED's centre projected (Camera.project, OpenCV's
    model) with the pose at that line's time, averaged over its exposure (J midpoint times); a
    line's weight is the exact area of the LED's image (the ellipse of the projected rim's
    extents) inside that line.  The line coordinate is the line's index (as pixels are summed),
    the other coordinate the projected centre's."""
    rim_t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    rim = center + radius * np.column_stack([np.cos(rim_t), np.sin(rim_t), np.zeros_like(rim_t)])
    c0 = M.project_at(cam, pose, center[None], 0.0)[0, 0, 1 - ro.axis]
    lines = np.arange(int(c0) - 60, int(c0) + 61)
    lines = lines[(lines >= 0) & (lines < ro.n_lines)]
    num, den = np.zeros(2), 0.0
    for s in lines:
        for j in range(J):
            t = ro.line_start(s) + (j + 0.5) / J * ro.exposure_s
            p = M.pose_at(pose, t)
            uv = cam.project(center[None], p.R_wc, p.C)[0]
            ext = np.ptp(cam.project(rim, p.R_wc, p.C), axis=0) / 2      # semi-axes (u, v)
            a = ro.axis
            along, across = uv[1 - a], uv[a]                      # line axis, the other one
            r_al, r_ac = ext[1 - a], ext[a]
            area = (_band(s + 0.5 - along, r_al) - _band(s - 0.5 - along, r_al)) * r_ac / r_al
            pt = np.empty(2)
            pt[1 - a], pt[a] = s, across
            num += area * pt
            den += area
    return num / den


def centroid(img, box, thresh):
    import scipy.ndimage as ndi
    x0, y0, x1, y1 = box
    win = img[y0:y1 + 1, x0:x1 + 1].astype(float)
    m = ndi.binary_dilation(win > thresh)
    wgt = np.where(m, win, 0.0)
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
    return np.array([(wgt * xx).sum(), (wgt * yy).sum()]) / wgt.sum()


@pytest.mark.parametrize("readout,distortion", [pytest.param("rows", False, marks=pytest.mark.slow),
                                               ("columns", False),
                                               pytest.param("rows", True, marks=pytest.mark.slow)],
                         ids=["rows", "columns", "rows-distorted"])       # (10 to 13 s each)
def test_moving_led_centroid_is_the_per_line_projection(readout, distortion):
    """ci-small at full resolution, 4 cm LEDs, a 4 ms exposure (1/250 s), 2.4 m/s and 36 deg/s.

    Each LED's rendered centroid against (a) the per-line projection model, within 0.05 px
    (issue 13's promise; measured ~0.01 px), and (b) an exact ray-cast of the same moving disk
    (the pixels the renderer must make), within 0.02 px.  The LEDs' skew from their mid-readout
    projections is pixels, so a renderer that ignored the motion would miss by as much.  The
    pixels of the direct image match the ray-cast's to the Monte Carlo noise (mean squared
    z ~ 0.5), while a render without the blur within each line's exposure (each line seen at its
    mid-exposure time only) would be off by many sigma (z^2 >= 10 measured)."""
    scene = ci_scene(readout, distortion, exposure_s=4e-3, radius_m=0.04)
    cam = Camera.from_spec(scene.camera, 1.0)
    ro = M.Readout.of(scene, cam)
    p0 = poses(scene)[0]                  # (raised: a phone on the floor moving down looks
    pose = M.with_motion(Pose(0, p0.C + [0, 0, 0.3], p0.R_wc), V, W)   # from under it)
    spp = 256
    layers = R.render_pose(scene, cam, pose, spp=4, led_spp=spp)
    lm = led_map(scene)
    L = led_radiance(scene.leds.luminous_flux_lm, scene.leds.shape.radius_m)
    ids = np.nonzero(visible(cam, pose, lm))[0]
    assert len(ids) == 9
    err_model, err_exact, skew, z2, z2_still = [], [], [], [], []
    for i in ids:
        X, r = lm.positions[i], lm.radius_m[i]
        (x0, y0, tile), = layers.leds._layers[i].tiles          # the direct image's window
        box = (x0, y0, x0 + tile.shape[1] - 1, y0 + tile.shape[0] - 1)
        c = centroid(layers.leds[i], box, 0.02 * L)
        model = per_line_centroid(cam, pose, ro, X, r)
        cov = moving_coverage(cam, pose, ro, X, r, box, n=12, J=8)
        assert cov[[0, -1], :].sum() + cov[:, [0, -1]].sum() == 0     # the window holds it all
        yy, xx = np.mgrid[box[1]:box[3] + 1, box[0]:box[2] + 1]
        exact = np.array([(cov * xx).sum(), (cov * yy).sum()]) / cov.sum()
        err_model.append(np.linalg.norm(c - model))
        err_exact.append(np.linalg.norm(c - exact))
        skew.append(np.linalg.norm(model - M.mid_readout_pixels(cam, pose, X[None])[0]))
        for cv, out in ((cov, z2), (moving_coverage(cam, pose, ro, X, r, box, n=12, J=1), z2_still)):
            rim = (cv > 0.02) & (cv < 0.98)
            out.append(np.mean((tile / L - cv)[rim] ** 2 / (cv * (1 - cv))[rim] * spp))
    assert np.median(skew) > 1.0 and max(skew) > 3.0, skew        # 20-60x the tolerance
    assert max(err_model) < 0.05, err_model
    assert np.median(err_exact) < 0.01 and max(err_exact) < 0.02, err_exact
    assert max(z2) < 1.2, z2
    assert min(z2_still) > 5, z2_still


@pytest.mark.slow   # 10 s: two renders
def test_split_and_full_agree_for_a_moving_phone():
    """The direct-image windows of a moving disk hold all of its smeared image."""
    scene = ci_scene(exposure_s=1e-3)
    cam = Camera.from_spec(scene.camera, 0.25)
    pose = M.with_motion(Pose(99, np.array([0.9, 1.2, 0.3]), poses(scene)[0].R_wc), 3 * V, 3 * W)
    a = R.render_pose(scene, cam, pose, spp=144, method="full")
    b = R.render_pose(scene, cam, pose, spp=16, led_spp=256)
    L = led_radiance(scene.leds.luminous_flux_lm, scene.leds.shape.radius_m)
    lm = led_map(scene)
    ro = M.Readout.of(scene, cam)
    for i in range(9):
        x0, y0, x1, y1 = windows.moving_disk_window(cam, pose, lm.positions[i], lm.radius_m[i], ro)
        box = (max(x0 - 6, 0), max(y0 - 6, 0), min(x1 + 6, cam.width - 1), min(y1 + 6, cam.height - 1))
        np.testing.assert_allclose(centroid(a.leds[i], box, 0.02 * L),
                                   centroid(b.leds[i], box, 0.02 * L), atol=0.03)
        assert a.leds[i].sum() == pytest.approx(b.leds[i].sum(), rel=0.03)
        assert len(b.leds._layers[i].tiles) == 1            # a window, not a whole-frame image
