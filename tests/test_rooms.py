"""Rooms as they are (issue 18): coloured and glossy surfaces, mains-flicker lamps.

Known answers: a mirror-like wall shows each LED where the mirror geometry puts it (the LED's
centre reflected across the wall plane, projected by cv2.projectPoints), with the coat's Fresnel
reflectance, in that LED's own layer only, and blinking at that LED's frequency; a flickering
lamp's layer is weighted per row by its waveform's mean over each row's exposure window.
"""
from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from benchmark.core.camera import Camera
from benchmark.core.frames import Pose
from benchmark.world.geometry import led_map
from benchmark.core.exceptions import SceneError
from benchmark.core.photometry import led_radiance
from benchmark.scene import scene_from_dict

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytest.importorskip("mitsuba")
sys.path.insert(0, os.path.dirname(__file__))

import benchmark.render as R  # noqa: E402
from benchmark.render import builder, windows  # noqa: E402
from test_render import centroid  # noqa: E402

from mirror_scenes import BOARD_T, ci_dict, cv2_project, mirror_scene, mirrored  # noqa: E402


# ------------------------------------------------------------------------------- the schema
def test_defaults_dump_as_before_and_new_keys_dump_when_set():
    d = ci_dict()
    assert d["room"]["materials"]["walls"] == {"reflectance": 0.7, "texture": None}
    d["room"]["materials"]["walls"] = {"reflectance": [0.8, 0.6, 0.4], "roughness": 0.05,
                                       "specular": 0.5}
    d["room"]["furniture"] = [{"type": "table", "center_m": [1.0, 1.0], "reflectance": [0.5, 0.3, 0.2],
                               "roughness": 0.1}]
    s = scene_from_dict(d)
    assert s.to_dict()["room"]["materials"]["walls"] == {
        "roughness": 0.05, "specular": 0.5, "reflectance": [0.8, 0.6, 0.4], "texture": None}
    assert "specular" not in s.to_dict()["room"]["furniture"][0]
    assert not builder.spectrally_flat(s) and builder.glossy(s)
    assert R.channel_groups(s) == [[builder.led_key(i)] for i in range(9)]
    assert scene_from_dict(s.to_dict()) == s


@pytest.mark.parametrize("key,value,msg", [
    ("walls", {"reflectance": 0.5, "specular": 0.5}, "specular: only for a glossy surface"),
    ("walls", {"reflectance": [0.5, 0.5]}, "room.materials.walls.reflectance"),
    ("walls", {"reflectance": [0.5, 0.5, 1.2]}, "room.materials.walls.reflectance"),
    ("floor", {"reflectance": 0.5, "roughness": -0.1}, "room.materials.floor.roughness"),
])
def test_bad_materials_are_refused_naming_the_key(key, value, msg):
    d = ci_dict()
    d["room"]["materials"][key] = value
    with pytest.raises(SceneError) as e:
        scene_from_dict(d)
    assert msg in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_a_grey_glossy_room_still_packs_three_emitters_per_render():
    d = ci_dict()
    d["room"]["materials"]["ceiling"] = {"reflectance": 0.8, "roughness": 0.2}
    s = scene_from_dict(d)
    assert builder.spectrally_flat(s) and len(R.channel_groups(s)) == 3


# ------------------------------------------------------------------------- a mirror-like wall
def fresnel(cos_i: np.ndarray, n: float = 1.49) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a dielectric of index n from air."""
    cos_t = np.sqrt(1 - (1 - cos_i ** 2) / n ** 2)
    rs = (cos_i - n * cos_t) / (cos_i + n * cos_t)
    rp = (n * cos_i - cos_t) / (n * cos_i + cos_t)
    return 0.5 * (rs ** 2 + rp ** 2)


def mirror_image(cam, pose, center, radius, box, n=16):
    """The exact mirror image of a horizontal disk, per pixel of ``box``: the fraction of the
    pixel's rays (n x n) that, reflected in the wall x = 0, hit the disk, and that fraction
    with each ray weighted by the coat's Fresnel reflectance at its angle of incidence
    (``center`` is the disk's mirror image, so the rays are traced straight to it)."""
    x0, y0, x1, y1 = box
    o = (np.arange(n) + 0.5) / n - 0.5
    U, V = np.meshgrid((np.arange(x0, x1 + 1)[:, None] + o).ravel(),
                       (np.arange(y0, y1 + 1)[:, None] + o).ravel())
    xn = cam.undistort_normalized(np.stack([U.ravel(), V.ravel()], -1))
    d = np.column_stack([xn, np.ones(len(xn))]) @ pose.R_wc.T
    d /= np.linalg.norm(d, axis=1)[:, None]
    t = (center[2] - pose.C[2]) / d[:, 2]
    X = pose.C + t[:, None] * d
    hit = (t > 0) & (((X[:, :2] - center[:2]) ** 2).sum(1) <= radius ** 2)
    w = np.where(hit, fresnel(np.abs(d[:, 0])), 0.0)
    per_pixel = lambda a: a.reshape(y1 - y0 + 1, n, x1 - x0 + 1, n).mean(axis=(1, 3))  # noqa: E731
    return per_pixel(hit.astype(float)), per_pixel(w)


@pytest.fixture(scope="module")
def mirror():
    scene, cam, pose = mirror_scene(0.04)
    return scene, cam, pose, R.render_pose(scene, cam, pose, spp=64)


def test_mirror_images_lie_where_the_mirror_geometry_puts_them(mirror):
    scene, cam, pose, layers = mirror
    r = scene.leds.shape.radius_m
    L = led_radiance(scene.leds.luminous_flux_lm, r)
    P = mirrored(scene)
    uv = cv2_project(cam, pose, P)
    assert windows.disk_window(cam, pose, led_map(scene).positions[4], r) is None  # no LED in view
    err_proj, err_exact, level = [], [], []
    for i in range(9):
        x0, y0, x1, y1 = windows.disk_window(cam, pose, P[i], r)
        box = (x0 - 3, y0 - 3, x1 + 3, y1 + 3)
        assert box[0] >= 0 and box[1] >= 0 and box[2] < cam.width and box[3] < cam.height
        cover, exact = mirror_image(cam, pose, P[i], r, box)
        win = layers.leds[i][box[1]:box[3] + 1, box[0]:box[2] + 1]
        bg = np.median(win[exact == 0])                     # the wall's own (diffuse) light
        c = centroid(layers.leds[i] - bg, box, 0.01 * L)
        yy, xx = np.mgrid[box[1]:box[3] + 1, box[0]:box[2] + 1]
        want = np.array([(exact * xx).sum(), (exact * yy).sum()]) / exact.sum()
        err_proj.append(np.linalg.norm(c - uv[i]))
        err_exact.append(np.linalg.norm(c - want))
        full = cover == 1.0                                 # the image's inner pixels
        level.append((win[full] - bg).mean() / (L * exact[full].mean()))
        # the reflection is LED i's alone: the other layers are flat (their wall light) there
        for j in set(range(9)) - {i}:
            wj = layers.leds[j][box[1]:box[3] + 1, box[0]:box[2] + 1]
            assert abs(wj[full].mean() - np.median(wj[exact == 0])) < 0.003 * L * exact.max(), (i, j)
    # measured: 0.08-0.20 px from the projected mirror image (its perspective and Fresnel bias:
    # a 4 cm disk seen obliquely), 0.05 px median, 0.10 max, from the exact image (Monte Carlo
    # noise: the smooth coat's reflection is sampled in about half the paths)
    assert max(err_proj) < 0.5, err_proj
    assert np.median(err_exact) < 0.08 and max(err_exact) < 0.15, err_exact
    # its radiance: the LED's times the coat's Fresnel reflectance (measured 0.989-1.009 of it)
    assert 0.97 < min(level) and max(level) < 1.03, level


def test_a_whiteboards_mirror_images_lie_where_the_ground_truth_puts_them():
    """A mirror-like whiteboard on wall x0 (the renderer's slab, its face 2 cm into the room):
    each LED's image in its own layer has its centroid where truth/mirror_images.csv puts it."""
    from benchmark.world.mirrors import images_in_view
    scene, cam, pose = mirror_scene(0.04, "board")
    layers = R.render_pose(scene, cam, pose, spp=32)
    r, L = scene.leds.shape.radius_m, led_radiance(scene.leds.luminous_flux_lm, scene.leds.shape.radius_m)
    P = mirrored(scene, BOARD_T)
    err = []
    for row in images_in_view(scene, cam, pose, led_map(scene)):
        i = row["led"]
        x0, y0, x1, y1 = windows.disk_window(cam, pose, P[i], r)
        box = (x0 - 3, y0 - 3, x1 + 3, y1 + 3)
        win = layers.leds[i][box[1]:box[3] + 1, box[0]:box[2] + 1]
        bg = np.median(np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]]))   # the board's own light
        err.append(np.hypot(*(centroid(layers.leds[i] - bg, box, 0.01 * L) - [row["u_px"], row["v_px"]])))
    # measured: 0.07-0.29 px (the walls' images: 0.08-0.20 at spp 64; the disk's perspective and
    # Fresnel bias, and Monte Carlo noise); a face drawn on the wall, 2 cm off, would put them 5-8 px off
    assert len(err) == 9 and max(err) < 0.5, err


def test_mirror_images_blink_at_their_leds_frequencies():
    """Decoded mode on a frame of the mirror images alone (8 cm LEDs: 3 stripe periods at 2 kHz
    across each image): each image is a blob at its mirror-geometry position, and is given its
    own LED's id, at that LED's frequency (measured: all nine)."""
    from benchmark import detect as D
    from benchmark.core.seeds import rng
    from benchmark.sensor import Sensor, compose
    scene, cam, pose = mirror_scene(0.08, exposure_s=1e-4)
    layers = R.render_pose(scene, cam, pose, spp=16)
    g = rng(scene.seed, "test-frame", 0)
    sensor = Sensor.from_spec(scene.camera, 1.0)
    dn = sensor.capture(compose(layers, range(9), scene, 0, g), g)
    lm = led_map(scene)
    det = D.detect(dn, cam, lm, mode="decoded", black_level=scene.camera.sensor.black_level_dn,
                   saturation_dn=sensor.saturation_dn)
    uv = cam.project(mirrored(scene), pose.R_wc, pose.C)
    named = 0
    for k in range(len(det)):
        near = np.hypot(*(uv - det.uv[k]).T)
        j = int(near.argmin())
        assert near[j] < 0.5, (det.uv[k], uv[j])     # a mirror image (measured <= 0.30 px)
        if det.led_id[k] >= 0:
            named += 1
            assert det.led_id[k] == j, (k, det.led_id[k], j)
            f = scene.leds.modulation.frequencies_hz[j]
            assert abs(det.frequency_hz[k] - f) < 0.015 * f, (det.frequency_hz[k], f)  # (<= 0.7 %)
    assert named == 9, (named, det)


# ---------------------------------------------------------------------------- a coloured room
@pytest.mark.slow   # 10 s: a room render
def test_a_coloured_room_is_seen_through_its_luminance():
    """Light that reflects once (paths of two bounces) off walls of RGB reflectance rho reads, on
    the monochrome sensor, as off grey walls of rho's luminance Y (Rec. 709 weights): the
    coloured room renders each LED alone in white and keeps Y of the three channels.  The LEDs'
    direct images keep their radiance exactly."""
    rgb = (0.8, 0.6, 0.4)
    y = float(np.dot(builder.LUMINANCE_RGB, rgb))
    layers, groups = {}, {}
    for name, walls in (("rgb", list(rgb)), ("grey", y)):
        d = ci_dict()
        d["room"]["materials"]["walls"] = {"reflectance": walls}
        d["room"]["materials"]["floor"] = {"reflectance": [0.3, 0.3, 0.3],
                                           "texture": {"type": "wood"}}
        d["render"]["max_depth"] = 2
        scene = scene_from_dict(d)
        cam = Camera.from_spec(scene.camera, 0.25)
        pose = Pose(0, np.array([1.0, 1.0, 0.0]), np.eye(3))
        layers[name] = R.render_pose(scene, cam, pose, spp=64)
        groups[name] = len(R.channel_groups(scene))
    assert groups == {"rgb": 9, "grey": 3}
    L = led_radiance(scene.leds.luminous_flux_lm, scene.leds.shape.radius_m)
    a, b = (layers[k].compose() for k in ("rgb", "grey"))
    inner = a > 0.999 * L                                # the LEDs' faces: exactly L (+ bounce)
    assert inner.sum() > 50 and np.abs(a[inner] - b[inner]).mean() < 1e-4 * L   # (1.2e-5 L)
    walls = a < 0.01 * L
    ratio = a[walls].sum() / b[walls].sum()
    assert abs(ratio - 1) < 0.005, ratio                # (measured 0.9997)


# ------------------------------------------------------------------------- a flickering lamp
def flicker_scene(depth: float | None, hz: float = 100.0, **room):
    d = ci_dict()
    amb = {"type": "fixture", "center_m": [0.3, 1.2], "radius_m": 0.08, "luminous_flux_lm": 900.0}
    if depth is not None:
        amb.update(flicker_hz=hz, flicker_depth=depth)
    d["room"]["ambient"] = amb
    d["room"].update(room)
    return scene_from_dict(d)


def test_flicker_keys_are_checked_and_left_out_of_the_dump_when_unset():
    assert "flicker_hz" not in flicker_scene(None).to_dict()["room"]["ambient"]
    assert flicker_scene(0.5).to_dict()["room"]["ambient"]["flicker_hz"] == 100.0
    d = flicker_scene(None).to_dict()
    for extra, msg in (({"flicker_hz": 100.0}, "flicker_hz and flicker_depth"),
                       ({"flicker_hz": 100.0, "flicker_depth": 1.5}, "room.ambient.flicker_depth"),
                       ({"flicker_hz": -100.0, "flicker_depth": 0.5}, "room.ambient.flicker_hz")):
        d["room"]["ambient"] = {**flicker_scene(None).to_dict()["room"]["ambient"], **extra}
        with pytest.raises(SceneError) as e:
            scene_from_dict(d)
        assert msg in str(e.value) and "\n" not in str(e.value), str(e.value)


@pytest.mark.parametrize("hz,depth", [(100.0, 1.0), (120.0, 0.3)])
def test_a_flickering_lamp_is_weighted_per_row_by_its_waveform(hz, depth):
    """The lamp's layer in a frame, row by row, is its rendered layer times the mean of
    1 + depth cos(2 pi f t + phase) over the row's exposure window [t0 + r row_time, ... +
    exposure]: integrated here numerically (a fine midpoint sum), the renderer analytically."""
    from benchmark.world.occ import lamp_waveform
    from benchmark.sensor import compose
    scene = flicker_scene(depth, hz)
    H, W = 48, 64
    lamp = np.linspace(1.0, 2.0, H * W, dtype=np.float32).reshape(H, W)
    layers = {"ambient": np.zeros((H, W), np.float32), "leds": {}, "lamps": {0: lamp}}
    s = scene.camera.sensor
    frame, _, t0 = compose(layers, [], scene, 0, np.random.default_rng(1), return_weights=True)
    row_time = s.row_time_s * scene.camera.resolution_px[1] / H
    phase = lamp_waveform(scene.room.ambient, scene.seed).phase_s
    k = (np.arange(2000) + 0.5) / 2000
    t = t0 + np.arange(H)[:, None] * row_time + k[None, :] * s.exposure_s
    want = (1 + depth * np.cos(2 * np.pi * hz * (t + phase))).mean(axis=1)
    got = frame.mean(axis=1) / lamp.mean(axis=1)
    assert np.abs(got - want).max() < 1e-5, np.abs(got - want).max()
    assert got.max() - got.min() > depth      # (the rows span most of a 100-120 Hz period)
    # a steady light is in the ambient layer, added as it is
    steady = compose({"ambient": lamp, "leds": {}}, [], flicker_scene(None), 0,
                     np.random.default_rng(1))
    assert np.array_equal(steady, lamp)


@pytest.mark.slow   # 11 s: a room render; tests/test_panel_detect.py's flicker test stays
def test_a_flickering_lamp_gets_no_led_id():
    """A 100 Hz lamp at full depth in view, lighting the room: its slow stripes over the frame
    and its own striped face are given no LED id, and the LEDs are decoded as well as with the
    lamp steady (the same layers, the same frame times and noise)."""
    from benchmark import detect as D
    from benchmark.world.geometry import poses
    from benchmark.core.seeds import rng
    from benchmark.sensor import Sensor, compose
    sys.path.insert(0, os.path.dirname(__file__))
    from synthetic import projected_centres
    scene, steady = flicker_scene(1.0), flicker_scene(None)
    cam = Camera.from_spec(scene.camera, 1.0)
    sensor = Sensor.from_spec(scene.camera, 1.0)
    lm = led_map(scene)
    lamp = [e for e in builder.emitters(scene) if e.key == builder.AMBIENT_KEY][0]
    right = {"flicker": 0, "steady": 0}
    lamp_seen = 0
    for pose in (poses(scene)[0], poses(scene)[3]):    # (the lamp's face cut in two by a stripe)
        layers = R.render_pose(scene, cam, pose, spp=16)
        exp = projected_centres(scene, pose, cam)
        lamp_uv = cam.project(lamp.center[None], pose.R_wc, pose.C)[0]
        lamp_seen += bool(cam.in_image(lamp_uv[None], 0.0)[0])
        for name, sc in (("flicker", scene), ("steady", steady)):
            g = rng(scene.seed, "test-frame", pose.pose_id)
            dn = sensor.capture(compose(layers, range(9), sc, pose.pose_id, g), g)
            det = D.detect(dn, cam, lm, mode="decoded", black_level=sc.camera.sensor.black_level_dn,
                           saturation_dn=sensor.saturation_dn)
            for i, u, v in zip(det.led_id, det.u, det.v):
                if i >= 0:
                    assert i in exp and np.hypot(u - exp[i][0], v - exp[i][1]) < 1.0, (name, i, u, v)
                    right[name] += 1
    assert lamp_seen == 2
    assert right["flicker"] >= right["steady"] == 18, right       # (measured: 18 and 18)


def test_a_window_and_a_flickering_lamp_have_their_own_layers():
    """``room.ambient`` as a list (a window and a mains lamp): the window is in the ambient layer,
    the lamp in a layer of its own, and all of them add up to the plain all-on render."""
    from test_render import block_z
    d = flicker_scene(1.0).to_dict()
    window = {"type": "window", "wall": "x0", "center_m": [1.0, 1.2], "size_m": [1.0, 0.8],
              "radiance_w_m2_sr": 20.0}
    d["room"]["ambient"] = [window, d["room"]["ambient"]]
    scene = scene_from_dict(d)
    assert [e.key for e in builder.emitters(scene)][-2:] == ["ambient", "ambient_1"]
    cam = Camera.from_spec(scene.camera, 0.25)
    pose = Pose(0, np.array([1.2, 1.0, 0.0]), np.eye(3))
    layers = R.render_pose(scene, cam, pose, spp=64)
    assert list(layers.lamps) == [1] and layers.has_ambient
    lamp = builder.emitters(scene)[-1]
    uv = cam.project(lamp.center[None], pose.R_wc, pose.C)[0]
    u, v = (int(round(c)) for c in uv)
    L = led_radiance(900.0, 0.08)
    # (the ambient layer there: the window's light on the lamp's face, 2.6 % of L)
    assert layers.lamps[1][v, u] > 0.999 * L and layers.ambient[v, u] < 0.05 * L
    ref = R.render_naive(scene, cam, pose, spp=64)
    diff = layers.compose().astype(float) - ref
    assert np.abs(block_z(diff)).max() < 6
    assert abs(diff.mean()) < 0.01 * ref.mean()
    # a list of one light is that light
    d["room"]["ambient"] = [window]
    assert R.channel_groups(scene_from_dict(d))[-1] == ["ambient"]


def test_ambient_list_errors_name_the_light():
    d = flicker_scene(None).to_dict()
    d["room"]["ambient"] = [d["room"]["ambient"], {"type": "window", "wall": "x0", "center_m": [1.0, 2.0],
                                                   "size_m": [1.0, 0.8]}]
    with pytest.raises(SceneError) as e:
        scene_from_dict(d)
    assert "room.ambient.1.center_m: the window" in str(e.value), str(e.value)


# ------------------------------------------------------------- a lamp below the ceiling
def desk_lamp_scene(facing: str, h: float = 1.0) -> "object":
    """ci-small with a plain ceiling, direct light only (max_depth 2), a steady lamp at ``h``."""
    d = ci_dict()
    d["room"]["materials"]["ceiling"] = {"reflectance": 0.8}
    d["room"]["ambient"] = {"type": "fixture", "center_m": [0.7, 1.0], "radius_m": 0.1,
                            "luminous_flux_lm": 800.0, "height_m": h, "facing": facing}
    d["poses"] = {"type": "grid", "x_m": {"start": 1.2, "stop": 1.2, "num": 1},
                  "y_m": {"start": 1.0, "stop": 1.0, "num": 1}, "z_m": 1.2}
    d["render"].update(max_depth=2, scale=0.25)
    return scene_from_dict(d)


@pytest.mark.slow   # 27 s: a room render
def test_a_lamp_below_the_ceiling_lights_the_side_it_faces():
    """A Lambertian disk of radius r and radiance L facing up, d below a matt ceiling of
    reflectance rho: the ceiling straight above it has irradiance pi L r^2 / (r^2 + d^2), so
    radiance rho L r^2 / (r^2 + d^2) (direct light only); facing down, the disk's unlit back
    leaves that ceiling dark."""
    up = desk_lamp_scene("up")
    lamp = builder.emitters(up)[-1]
    assert lamp.center[2] == 1.0 and lamp.normal == (0.0, 0.0, 1.0)
    assert builder.emitters(desk_lamp_scene("down"))[-1].normal == (0.0, 0.0, -1.0)
    cam = Camera.from_spec(up.camera, up.render.scale)
    pose = Pose(0, np.array([1.2, 1.0, 1.2]), np.eye(3))
    H = builder.ceiling_height(up)
    spot = np.array([[0.7, 1.0, H]])                  # the ceiling straight above the lamp
    u, v = (int(round(c)) for c in cam.project(spot, pose.R_wc, pose.C)[0])
    L, r, d = led_radiance(800.0, 0.1), 0.1, H - 1.0
    want = 0.8 * L * r * r / (r * r + d * d)
    for facing, expect in (("up", want), ("down", 0.0)):
        layers = R.render_pose(desk_lamp_scene(facing), cam, pose, spp=256)
        got = float(layers.ambient[v - 1:v + 2, u - 1:u + 2].mean())
        assert abs(got - expect) < 0.005 * want, (facing, got, expect)   # (measured: 0.02 %, 0)


def test_a_lamp_below_the_ceiling_must_be_below_every_camera():
    d = desk_lamp_scene("up").to_dict()
    assert d["room"]["ambient"]["height_m"] == 1.0
    assert "height_m" not in flicker_scene(None).to_dict()["room"]["ambient"]   # dumps as before
    for h, msg in ((1.3, "room.ambient.height_m: a lamp at 1.3 m is not below every camera"),
                   (2.2, "room.ambient.height_m: 2.2 m is not below the LEDs")):
        d["room"]["ambient"]["height_m"] = h
        with pytest.raises(SceneError) as e:
            scene_from_dict(d)
        assert msg in str(e.value) and "\n" not in str(e.value), str(e.value)
    d["room"]["ambient"] = {"type": "fixture", "center_m": [0.7, 1.0], "facing": "up"}
    with pytest.raises(SceneError, match="facing: up needs height_m"):
        scene_from_dict(d)
