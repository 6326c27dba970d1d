"""The renderer against known answers: projection, radiometry, linearity, crop windows.

Fast by default (small frames, few samples); ``-m slow`` adds the full-resolution checks.
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from benchmark.core.camera import Camera
from benchmark.core.frames import Pose, visible
from benchmark.world.geometry import led_map, poses
from benchmark.scene import load_scene, scene_from_dict
from benchmark.core.photometry import led_radiance

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytest.importorskip("mitsuba")

import benchmark.render as R  # noqa: E402
from benchmark.render import builder, windows  # noqa: E402


# --------------------------------------------------------------------------------- helpers
@pytest.fixture(scope="module")
def ci():
    """ci-small with small LEDs (4 cm): the centroid promise is about a small LED's image; the
    preset's larger (8 cm) disks' images are offset from their projected centres by the lens
    distortion (~0.06 px median; see test_led_centroids_match_projection)."""
    d = load_scene(os.path.join(ROOT, "scenes", "ci-small.yaml")).to_dict()
    d["leds"]["shape"]["radius_m"] = 0.04
    return scene_from_dict(d)


def with_fixture(scene):
    d = scene.to_dict()
    d["room"]["ambient"] = {"type": "fixture", "center_m": [0.3, 1.2], "radius_m": 0.08,
                            "luminous_flux_lm": 900.0}
    return scene_from_dict(d)


def disk_coverage(cam, pose, center, radius, box, n=24):
    """Exact (to 1/n^2) fraction of each pixel of ``box`` whose ray hits the horizontal disk."""
    x0, y0, x1, y1 = box
    o = (np.arange(n) + 0.5) / n - 0.5
    u = (np.arange(x0, x1 + 1)[:, None] + o).ravel()
    v = (np.arange(y0, y1 + 1)[:, None] + o).ravel()
    U, V = np.meshgrid(u, v)
    xn = cam.undistort_normalized(np.stack([U.ravel(), V.ravel()], -1))
    d = np.column_stack([xn, np.ones(len(xn))]) @ pose.R_wc.T
    t = (center[2] - pose.C[2]) / d[:, 2]
    X = pose.C + t[:, None] * d
    hit = (t > 0) & (((X[:, :2] - center[:2]) ** 2).sum(1) <= radius ** 2)
    h, w = y1 - y0 + 1, x1 - x0 + 1
    return hit.reshape(h, n, w, n).mean(axis=(1, 3))


def centroid(img, box, thresh):
    """Radiance-weighted centroid of the thresholded disk (dilated by one pixel so that the
    rim pixels count), OpenCV pixels."""
    import scipy.ndimage as ndi
    x0, y0, x1, y1 = box
    win = img[y0:y1 + 1, x0:x1 + 1].astype(float)
    m = ndi.binary_dilation(win > thresh)
    wgt = np.where(m, win, 0.0)
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
    return np.array([(wgt * xx).sum(), (wgt * yy).sum()]) / wgt.sum()


def padded_box(cam, pose, center, radius, pad=3):
    x0, y0, x1, y1 = windows.disk_window(cam, pose, center, radius)
    return (max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, cam.width - 1),
            min(y1 + pad, cam.height - 1))


def block_z(diff, b=8):
    """Per-block t statistics of ``diff`` (mean / standard error over the block's pixels)."""
    H, W = diff.shape
    d = diff[: H // b * b, : W // b * b].reshape(H // b, b, W // b, b).transpose(0, 2, 1, 3)
    d = d.reshape(H // b, W // b, b * b).astype(float)
    se = d.std(-1, ddof=1) / np.sqrt(b * b)
    return d.mean(-1) / np.maximum(se, 1e-30)


# ----------------------------------------------------------------------------- the variant
def test_import_is_lazy_and_llvm_is_found():
    code = "import sys, benchmark.render; print('mitsuba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr
    lib = R.variant.find_libllvm()
    assert lib is None or any(f"{v}" in lib for v in R.variant.LLVM_VERSIONS)


def test_no_llvm_falls_back_to_scalar_with_one_warning():
    code = ("import os, warnings\n"
            "os.environ.pop('DRJIT_LIBLLVM_PATH', None)\n"
            "import benchmark.render.variant as v\n"
            "v.find_libllvm = lambda: None\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    a = v.setup_variant('llvm_ad_rgb'); b = v.setup_variant('llvm_ad_rgb')\n"
            "print(a, b, len(w)); print(w[0].message)\n")
    env = {k: val for k, val in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         env=env)
    lines = out.stdout.strip().splitlines()
    assert lines[0] == "scalar_rgb scalar_rgb 1", out.stderr
    assert "apt-get install libllvm19" in lines[1] and "DRJIT_LIBLLVM_PATH" in lines[1]


# ---------------------------------------------------------------------------- bookkeeping
def test_spp_passes_are_exact_for_the_sampler():
    for spp in (1, 2, 3, 5, 16, 32, 100, 512, 1000):
        for cap in (1, 7, 64, 10_000):
            p = windows.spp_passes(spp, cap)
            assert sum(p) == spp and max(p) <= max(cap, 1)
            assert all(windows.sampler_exact(s) for s in p)
    assert windows.spp_passes(32, 1 << 20) == [16, 16]
    assert windows.spp_passes(16, 1) == [1] * 16


def test_channel_groups_pack_three_emitters_per_render(ci):
    assert R.channel_groups(ci) == [["led_000", "led_001", "led_002"],
                                    ["led_003", "led_004", "led_005"],
                                    ["led_006", "led_007", "led_008"]]
    assert R.channel_groups(with_fixture(ci))[-1] == ["ambient"]


def test_fixture_overlapping_an_led_is_refused(ci):
    from benchmark.core.exceptions import SceneError
    d = ci.to_dict()
    d["room"]["ambient"] = {"type": "fixture", "center_m": [0.45, 1.55], "radius_m": 0.08}
    with pytest.raises(SceneError, match="overlaps LED 6"):
        builder.emitters(scene_from_dict(d))


def test_room_is_closed_and_faces_inward(ci):
    d = builder.room_shapes(ci)
    W, D, _ = ci.room.size_m
    Hc = builder.ceiling_height(ci)
    assert Hc > ci.leds.height_m                      # the LED disks never z-fight the ceiling
    centre = np.array([W / 2, D / 2, Hc / 2])
    for name, shape in d.items():
        M = np.array(shape["to_world"].matrix)
        n, c = M[:3, 2], M[:3, 3]
        assert np.dot(n, centre - c) > 0, f"{name} faces out of the room"


# ------------------------------------------------------------------ projection & radiometry
def with_radius(scene, r):
    d = scene.to_dict()
    d["leds"]["shape"]["radius_m"] = r
    return scene_from_dict(d)


@pytest.fixture(scope="module", params=[0.04, 0.08], ids=["r=4cm", "r=8cm"])
def led_render(request, ci):
    """ci-small at full resolution (distortion on, yaw 25 deg), noise-free direct images, for a
    small LED (4 cm, ~7 px radius) and the preset's (8 cm, ~14 px); with each LED's pixel box
    and the exact coverage of each pixel by its disk."""
    scene = with_radius(ci, request.param)
    cam = Camera.from_spec(scene.camera, 1.0)
    pose = poses(scene)[0]
    layers = R.render_pose(scene, cam, pose, spp=4, led_spp=1024 if request.param < 0.05 else 256)
    lm = led_map(scene)
    truth = {}
    for i in range(len(lm)):
        box = padded_box(cam, pose, lm.positions[i], lm.radius_m[i])
        truth[i] = box, disk_coverage(cam, pose, lm.positions[i], lm.radius_m[i], box, n=16)
    return scene, cam, pose, layers, truth


def test_led_centroids_match_projection(led_render):
    scene, cam, pose, layers, truth = led_render
    lm = led_map(scene)
    L = led_radiance(scene.leds.luminous_flux_lm, scene.leds.shape.radius_m)
    uv = cam.project(lm.positions, pose.R_wc, pose.C)
    ids = np.nonzero(visible(cam, pose, lm))[0]
    assert len(ids) == 9
    err_proj, err_exact, bias = [], [], []
    for i in ids:
        box, cov = truth[i]
        c = centroid(layers.leds[i], box, 0.02 * L)
        yy, xx = np.mgrid[box[1]:box[3] + 1, box[0]:box[2] + 1]
        exact = np.array([(cov * xx).sum(), (cov * yy).sum()]) / cov.sum()
        err_proj.append(np.linalg.norm(c - uv[i]))
        err_exact.append(np.linalg.norm(c - exact))
        bias.append(np.linalg.norm(exact - uv[i]))
    # The renderer: the centroid the box-filtered pixels must have, to a few 1e-3 px.  (A disk's
    # image is not centred on its projected centre under distortion: the offset grows with the
    # disk's size, measured 0.015 px median / 0.021 max for 4 cm, 0.062 / 0.079 for 8 cm.)
    assert np.median(err_exact) < 4e-3 and max(err_exact) < 8e-3, err_exact
    # The product's promise for a small LED: within 0.05 px (median) of camera.project.
    if scene.leds.shape.radius_m <= 0.04:
        assert np.median(err_proj) < 0.05 and max(err_proj) < 0.1, err_proj
        assert np.median(bias) < 0.03
    else:
        assert np.median(bias) > 0.04      # the large disk: the offset is real, and rendered


def test_led_interior_radiance(led_render):
    import scipy.ndimage as ndi
    scene, cam, pose, layers, truth = led_render
    L = led_radiance(scene.leds.luminous_flux_lm, scene.leds.shape.radius_m)
    # What camera rays see emitted (the direct image alone) is the LED's radiance, exactly.
    r = R._renderer(scene, cam)
    with r.lock:
        r.set_pose(pose)
        r.set_emission({builder.led_key(i): i for i in range(3)})
        direct = r.render(spp=4, seed=3, integrator=r.integrator("path", max_depth=1))
    for i in range(9):
        box, cov = truth[i]
        inner_mask = ndi.binary_erosion(cov == 1.0)
        ring = ndi.binary_dilation(cov > 0, iterations=3) & ~ndi.binary_dilation(cov > 0)
        win = layers.leds[i][box[1]:box[3] + 1, box[0]:box[2] + 1]
        inner = win[inner_mask]
        assert inner.size > 20
        if i < 3:
            d = direct[box[1]:box[3] + 1, box[0]:box[2] + 1, i][inner_mask]
            assert np.all(np.abs(d / L - 1) < 1e-5), (i, d.min() / L, d.max() / L)
        # In the layer: L plus the LED face's reflection of its own light in the room, which is
        # the ceiling's (same BSDF, same irradiance as the ceiling just around the disk).
        refl = np.median(win[ring])
        assert abs(np.median(inner) - refl - L) < 1e-3 * L, (i, np.median(inner) / L, refl / L)
        assert inner.min() > L * (1 - 1e-5)     # (float32 sums of the samples: ~1e-6 each)
        others = [layers.leds[j][box[1]:box[3] + 1, box[0]:box[2] + 1] for j in range(9) if j != i]
        assert max(o.max() for o in others) < 1e-2 * L      # the others see only bounce light here


# ----------------------------------------------------------------------------- linearity
@pytest.fixture(scope="module")
def small_fixture_scene(ci):
    scene = with_fixture(ci)
    return scene, Camera.from_spec(scene.camera, 0.25), poses(scene)[1]


@pytest.mark.parametrize("method", ["split", "full"])
def test_layers_add_up_to_the_all_on_render(small_fixture_scene, method):
    scene, cam, pose = small_fixture_scene
    calls = []
    layers = R.render_pose(scene, cam, pose, spp=64, method=method, progress=calls.append)
    assert calls == [1, 1, 1, 1]                         # 9 LEDs + fixture: 4 RGB renders
    assert layers.ambient.shape == (cam.height, cam.width) and layers.ambient.dtype == np.float32
    assert sorted(layers.leds) == list(range(9))
    total = layers.compose()
    ref = R.render_naive(scene, cam, pose, spp=64)
    diff = total.astype(float) - ref
    # Tolerance from the Monte Carlo noise itself: pixels are independent estimates, so a block's
    # mean difference over its standard error is ~ Student-t (63 dof); 300 blocks, |t| < 6 has a
    # false-alarm probability ~ 3e-5.  Any bias (a missing bounce, a mis-scaled channel, an
    # emitter sampled but not carried) shows up at many sigma.
    z = block_z(diff)
    assert np.abs(z).max() < 6, np.abs(z).max()
    n = diff.size
    assert abs(diff.mean()) < 5 * diff.std() / np.sqrt(n)
    assert abs(diff.mean()) < 0.01 * ref.mean()
    # the fixture's face (its own layer) has the fixture's radiance
    amb = scene.room.ambient
    La = led_radiance(amb.luminous_flux_lm, amb.radius_m)
    centre = np.array([*amb.center_m, scene.room.size_m[2]])
    box = padded_box(cam, pose, centre, amb.radius_m)
    cov = disk_coverage(cam, pose, centre, amb.radius_m, box, n=16)
    import scipy.ndimage as ndi
    inner = layers.ambient[box[1]:box[3] + 1, box[0]:box[2] + 1][ndi.binary_erosion(cov == 1.0)]
    # plus what its face reflects of its own (bright) light: ~2e-3 La here
    assert inner.size > 10 and La * (1 - 1e-6) < inner.min() and inner.max() < La * 1.005


def test_binned_bounce_keeps_the_light(ci, monkeypatch):
    """Large frames render bounce light f x f-binned and upsample it: the light is kept (global
    mean within MC noise) and only blurred (block means within a few %)."""
    cam = Camera.from_spec(ci.camera, 0.25)
    pose = poses(ci)[2]
    R.clear_cache()
    monkeypatch.setattr(R, "BOUNCE_MIN_PIXELS", 1000)
    layers = R.render_pose(ci, cam, pose, spp=64)
    assert R._renderer(ci, cam).bounce_f == 4
    R.clear_cache()
    total = layers.compose().astype(float)
    ref = R.render_naive(ci, cam, pose, spp=64).astype(float)
    lm = led_map(ci)
    mask = np.ones(ref.shape, bool)
    for i in range(len(lm)):
        box = windows.disk_window(cam, pose, lm.positions[i], lm.radius_m[i])
        if box is not None:
            mask[max(box[1] - 2, 0):box[3] + 3, max(box[0] - 2, 0):box[2] + 3] = False
    d = (total - ref)[mask]
    assert abs(d.mean()) < 4 * d.std() / np.sqrt(d.size) + 2e-3 * ref[mask].mean()
    b = 16
    blk = lambda x: np.where(mask, x, 0)[:112, :160].reshape(7, b, 10, b).sum((1, 3))  # noqa: E731
    n = mask[:112, :160].reshape(7, b, 10, b).sum((1, 3))
    ok = n > 128
    ratio = blk(total)[ok] / blk(ref)[ok]
    assert np.median(np.abs(ratio - 1)) < 0.02 and np.abs(ratio - 1).max() < 0.08, ratio


# ---------------------------------------------------------------------- crops and windows
def test_crop_window_renders_the_same_pixels(ci):
    import mitsuba as mi
    from benchmark.render.sensor_plugin import sensor_dict
    cam = Camera.from_spec(ci.camera, 0.5)
    pose = poses(ci)[2]
    lm = led_map(ci)
    r = R._renderer(ci, cam)
    i = 4
    x0, y0, x1, y1 = windows.disk_window(cam, pose, lm.positions[i], lm.radius_m[i])
    crop = (x0 - 5, y0 - 3, x1 - x0 + 12, y1 - y0 + 9)
    with r.lock:
        r.set_pose(pose)
        r.set_emission({builder.led_key(i): 1})
        direct = r.integrator("path", max_depth=1)
        full = r.render(spp=256, seed=1, integrator=direct)[..., 1]
        s = mi.load_dict(sensor_dict(cam, pose, builder.film_dict(cam.width, cam.height, crop),
                                     builder.sampler_dict(1)))
        cropped = r.render(spp=256, seed=2, sensor=s, integrator=direct)[..., 1]
    assert cropped.shape == (crop[3], crop[2])
    ref = full[crop[1]:crop[1] + crop[3], crop[0]:crop[0] + crop[2]]
    L = led_radiance(ci.leds.luminous_flux_lm, ci.leds.shape.radius_m)
    assert np.array_equal(ref == L, cropped == L)                # the same interior pixels
    assert np.abs(cropped - ref).max() < 0.05 * L               # rim pixels: 256-spp noise
    assert full.sum() == pytest.approx(cropped.sum(), rel=1e-3)  # the whole disk is in the crop
    box = (0, 0, crop[2] - 1, crop[3] - 1)
    # a crop misregistered by the crop offset (or half a pixel) would be off by >= 0.5 px
    assert np.allclose(centroid(cropped, box, 0.02 * L), centroid(ref, box, 0.02 * L), atol=0.01)


def test_pose_update_reuses_the_scene_and_is_deterministic(ci):
    cam = Camera.from_spec(ci.camera, 0.125)
    P = poses(ci)
    R.render_pose(ci, cam, P[0], spp=4)
    a = R.render_pose(ci, cam, P[3], spp=4)                 # the cached scene, re-posed
    R.clear_cache()
    b = R.render_pose(ci, cam, P[3], spp=4)                 # a freshly built one
    for i in range(9):
        assert np.array_equal(a.leds[i], b.leds[i])
    assert not np.array_equal(a.leds[0], R.render_pose(ci, cam, P[0], spp=4).leds[0])


def test_split_and_full_layers_agree_at_every_led(ci):
    """Split (direct windows + bounce) against full frames: same LED images, same room."""
    cam = Camera.from_spec(ci.camera, 0.25)
    pose = Pose(99, np.array([0.9, 1.2, 0.3]), poses(ci)[0].R_wc)
    a = R.render_pose(ci, cam, pose, spp=144, method="full")
    b = R.render_pose(ci, cam, pose, spp=16, led_spp=256)
    L = led_radiance(ci.leds.luminous_flux_lm, ci.leds.shape.radius_m)
    lm = led_map(ci)
    for i in range(9):
        box = padded_box(cam, pose, lm.positions[i], lm.radius_m[i])
        np.testing.assert_allclose(centroid(a.leds[i], box, 0.02 * L),
                                   centroid(b.leds[i], box, 0.02 * L), atol=0.03)
        assert a.leds[i].sum() == pytest.approx(b.leds[i].sum(), rel=0.03)


def test_disk_windows():
    ci = load_scene(os.path.join(ROOT, "scenes", "ci-small.yaml"))
    cam = Camera.from_spec(ci.camera, 0.5)
    lm = led_map(ci)
    c, r = lm.positions[4], lm.radius_m[4]
    up = Pose(0, np.array([c[0], c[1], 0.0]), np.eye(3))
    x0, y0, x1, y1 = windows.disk_window(cam, up, c, r)
    u, v = cam.project(c[None], up.R_wc, up.C)[0]
    rpx = r / c[2] * cam.fx
    assert x0 <= u - rpx - 0.5 and x1 >= u + rpx + 0.5 and x1 - x0 <= 2 * rpx + 4
    assert y0 <= v - rpx - 0.5 and y1 >= v + rpx + 0.5 and y1 - y0 <= 2 * rpx + 4
    away = Pose(0, np.array([c[0], c[1], 0.0]), np.diag([1.0, -1.0, -1.0]))   # looking down
    assert windows.disk_window(cam, away, c, r) is None


def test_disk_half_behind_the_camera_gets_a_whole_frame_direct_image(ci):
    """A disk that windows cannot bound (part of it behind the camera) is still rendered."""
    cam = Camera.from_spec(ci.camera, 0.125)
    lm = led_map(ci)
    c, r = lm.positions[4], lm.radius_m[4]
    R_wc = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looking along +x
    pose = Pose(7, np.array([c[0], c[1], c[2] - 0.02]), R_wc)
    assert windows.disk_window(cam, pose, c, r) == "frame"
    a = R.render_pose(ci, cam, pose, spp=4)
    b = R.render_pose(ci, cam, pose, spp=4, method="full")
    L = led_radiance(ci.leds.luminous_flux_lm, ci.leds.shape.radius_m)
    assert a.leds[4].max() == pytest.approx(b.leds[4].max(), rel=1e-3) and a.leds[4].max() > L
    assert (a.leds[4] > 0.5 * L).sum() == pytest.approx((b.leds[4] > 0.5 * L).sum(), rel=0.1)


def test_exr_round_trip_is_exact_and_deterministic():
    a = np.random.default_rng(0).random((37, 53), dtype=np.float32) * 100
    data = R.exr_bytes(a)
    assert data[:4] == b"v/1\x01" and data == R.exr_bytes(a)
    assert np.array_equal(R.read_exr(data), a)


@pytest.mark.slow
def test_full_method_centroids_at_full_resolution(ci):
    cam = Camera.from_spec(ci.camera, 1.0)
    pose = poses(ci)[1]
    lm = led_map(ci)
    L = led_radiance(ci.leds.luminous_flux_lm, ci.leds.shape.radius_m)
    layers = R.render_pose(ci, cam, pose, spp=256, method="full")
    uv = cam.project(lm.positions, pose.R_wc, pose.C)
    err = [np.linalg.norm(centroid(layers.leds[i], padded_box(cam, pose, lm.positions[i],
                                                              lm.radius_m[i]), 0.02 * L) - uv[i])
           for i in np.nonzero(visible(cam, pose, lm))[0]]
    assert np.median(err) < 0.05, err


# ------------------------------------------------------------------- an ambient window
def with_window(scene, radiance=50.0, wall="x0"):
    d = scene.to_dict()
    d["room"]["ambient"] = {"type": "window", "wall": wall, "center_m": [1.0, 1.2],
                            "size_m": [1.0, 0.8], "radiance_w_m2_sr": radiance}
    return scene_from_dict(d)


def window_coverage(cam, pose, e, n=8):
    """Fraction of each pixel whose ray hits the window rectangle ``e`` (a builder.Emitter)."""
    o = (np.arange(n) + 0.5) / n - 0.5
    u = (np.arange(cam.width)[:, None] + o).ravel()
    v = (np.arange(cam.height)[:, None] + o).ravel()
    U, V = np.meshgrid(u, v)
    xn = cam.undistort_normalized(np.stack([U.ravel(), V.ravel()], -1))
    d = np.column_stack([xn, np.ones(len(xn))]) @ pose.R_wc.T
    nrm, ax = np.asarray(e.normal), np.asarray(e.u)
    t = ((e.center - pose.C) @ nrm) / (d @ nrm)
    X = pose.C + t[:, None] * d - e.center
    hit = ((t > 0) & (np.abs(X @ ax) <= e.half[0]) & (np.abs(X @ np.cross(nrm, ax)) <= e.half[1]))
    return hit.reshape(cam.height, n, cam.width, n).mean(axis=(1, 3))


@pytest.mark.parametrize("method", [pytest.param("split", marks=pytest.mark.slow), "full"])   # (12 s)
def test_window_reads_its_radiance_and_layers_add_up(ci, method):
    scene = with_window(ci)
    assert R.channel_groups(scene)[-1] == ["ambient"]
    cam = Camera.from_spec(scene.camera, 0.25)
    pose = poses(scene)[0]
    layers = R.render_pose(scene, cam, pose, spp=64, method=method)
    assert sorted(layers.leds) == list(range(9))
    L = scene.room.ambient.radiance_w_m2_sr
    em = [e for e in builder.emitters(scene) if e.key == builder.AMBIENT_KEY][0]
    assert em.shape == "rectangle"
    import scipy.ndimage as ndi
    inner = ndi.binary_erosion(window_coverage(cam, pose, em) == 1.0)
    assert inner.sum() > 200                                  # a large part of the frame
    a = layers.ambient[inner]
    # its own radiance, plus what its (wall-grey) face reflects of the room it lights: a few %
    assert L * (1 - 1e-5) < a.min() and a.max() < 1.1 * L, (a.min() / L, a.max() / L)
    outside = window_coverage(cam, pose, em) == 0.0
    assert layers.ambient[outside].max() < 0.2 * L            # elsewhere only bounce light
    # linearity with the window on: ambient + LED layers == the all-on render
    total = layers.compose()
    ref = R.render_naive(scene, cam, pose, spp=64)
    diff = total.astype(float) - ref
    z = block_z(diff)
    assert np.abs(z).max() < 6, np.abs(z).max()
    assert abs(diff.mean()) < 5 * diff.std() / np.sqrt(diff.size)
    assert abs(diff.mean()) < 0.01 * ref.mean()


def test_window_does_not_change_the_led_layers(ci):
    """The LED layers are rendered as before (direct images in the same film windows, bounce
    over the frame); the window only adds a piece of wall-grey geometry in front of its wall, so
    they agree to the Monte Carlo noise (the sample sequences change, the light does not)."""
    cam = Camera.from_spec(ci.camera, 0.125)
    pose = poses(ci)[0]
    plain = R.render_pose(ci, cam, pose, spp=16)
    win = R.render_pose(with_window(ci), cam, pose, spp=16)
    for i in range(9):
        a, b = plain.leds._layers[i], win.leds._layers[i]
        assert [t[:2] for t in a.tiles] == [t[:2] for t in b.tiles]
        for (_, _, ta), (_, _, tb) in zip(a.tiles, b.tiles):
            assert np.allclose(ta, tb, rtol=1e-3, atol=1e-3 * max(ta.max(), 1e-9))
        assert b.bounce.mean() == pytest.approx(a.bounce.mean(), rel=0.03)


def test_window_must_lie_inside_its_wall(ci):
    from benchmark.core.exceptions import SceneError
    d = ci.to_dict()
    for amb, msg in [({"type": "window", "wall": "y1", "center_m": [1.8, 1.2], "size_m": [1.0, 0.8]},
                      "room.ambient.center_m"),
                     ({"type": "window", "wall": "x0", "center_m": [1.0, 2.0], "size_m": [1.0, 0.8]},
                      "room.ambient.center_m"),
                     ({"type": "window", "wall": "x0", "center_m": [1.0, 1.0], "size_m": [0.0, 0.8]},
                      "room.ambient.size_m"),
                     ({"type": "window", "wall": "z0", "center_m": [1.0, 1.0], "size_m": [1.0, 0.8]},
                      "room.ambient.wall"),
                     ({"type": "window", "wall": "x0", "center_m": [1.0, 1.0], "size_m": [1.0, 0.8],
                       "radiance_w_m2_sr": -1}, "room.ambient.radiance_w_m2_sr")]:
        d["room"]["ambient"] = amb
        with pytest.raises(SceneError) as e:
            scene_from_dict(d)
        assert msg in str(e.value) and "\n" not in str(e.value), str(e.value)


@pytest.mark.slow   # 22 s: a render; test_phone_photos' bright window stays
def test_window_is_not_an_led_to_the_detector(ci):
    """A bright window (half an LED's radiance) in oracle mode: every id goes to an LED at its
    projected centre; the window, if it is a blob at all, has id -1."""
    from benchmark import detect as D
    sys.path.insert(0, os.path.dirname(__file__))
    from synthetic import projected_centres
    L = led_radiance(ci.leds.luminous_flux_lm, ci.leds.shape.radius_m)
    scene = with_window(ci, radiance=0.5 * L)
    cam = Camera.from_spec(scene.camera, 0.5)
    em = [e for e in builder.emitters(scene) if e.key == builder.AMBIENT_KEY][0]
    seen = 0
    for pose in poses(scene):
        cov = window_coverage(cam, pose, em, n=2)
        seen += cov.sum() > 100
        img = R.render_pose(scene, cam, pose, spp=16).compose()
        exp = projected_centres(scene, pose, cam)
        det = D.detect(img, cam, led_map(scene), mode="oracle", expected=exp)
        for i, u, v in zip(det.led_id, det.u, det.v):
            if i >= 0:
                assert np.hypot(u - exp[i][0], v - exp[i][1]) < 1.0, (i, u, v, exp[i])
                assert cov[int(round(v)), int(round(u))] == 0.0
    assert seen >= 1


def test_exr_with_one_drjit_thread_does_not_hang():
    """A pool worker's share on a 2-core machine is one Dr.Jit thread, with which Mitsuba's
    OpenEXR writer and reader used to wait forever (``render --keep-layers --workers 2`` hung):
    in a fresh process with one thread, the same bytes and the same layer back, within a timeout."""
    import subprocess
    import sys
    a = np.random.default_rng(0).random((37, 53), dtype=np.float32) * 100
    code = ("import sys, numpy as np, drjit as dr; from benchmark import render as R; R.any_variant(); "
            "dr.set_thread_count(1); a = np.frombuffer(sys.stdin.buffer.read(), np.float32).reshape(37, 53).copy(); "
            "d = R.exr_bytes(a); assert np.array_equal(R.read_exr(d), a) and dr.thread_count() == 1; "
            "sys.stdout.buffer.write(d)")
    run = subprocess.run([sys.executable, "-c", code], input=a.tobytes(), capture_output=True, timeout=60)
    assert run.returncode == 0, run.stderr.decode()[-2000:]
    assert run.stdout == R.exr_bytes(a)
