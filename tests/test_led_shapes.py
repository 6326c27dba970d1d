"""LED fixture shapes (``leds.shape``: disk, rectangle, linear, ring; ``leds.yaw_deg``; tilted
fixtures) against an independent exact computation of their image.

The known answer: the image of a uniformly bright (Lambertian) flat fixture is the fixture's area
mapped through the lens, so its intensity-weighted centroid is the area integral of the image
point over the fixture, weighted by the image-area element.  Here that integral is computed in
numpy alone: the fixture's own plane is cut into a fine grid of cells (polar for disks and rings,
Cartesian for rectangles), each cell's corners are projected with :meth:`Camera.project`
(distortion included) and the mapped quadrilaterals' areas and centroids are summed.  The
renderer's direct image (box-filtered pixels) must put its centroid there to 0.02 px.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from benchmark.camera import Camera
from benchmark.geometry import led_map, poses, visible
from benchmark.photometry import shape_radiance
from benchmark.scene import load_scene, scene_from_dict

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SHAPES = {
    "disk": {"type": "disk", "radius_m": 0.08},
    "rectangle": {"type": "rectangle", "size_m": [0.3, 0.2]},
    "linear": {"type": "linear", "length_m": 0.4, "width_m": 0.06},
    "ring": {"type": "ring", "inner_radius_m": 0.06, "outer_radius_m": 0.12},
}


def shaped(shape: dict, yaw=None, tilt_deg=None):
    d = load_scene(os.path.join(ROOT, "scenes", "ci-small.yaml")).to_dict()
    d["leds"]["shape"] = shape
    if yaw is not None:
        d["leds"]["yaw_deg"] = yaw
    if tilt_deg is not None:
        d["errors"] = {"led_tilt": {"sigma_deg": tilt_deg}}
    return scene_from_dict(d)


def _polygon(P):
    """Area and centroid of quadrilaterals ``P`` (..., 4, 2) (shoelace)."""
    x, y = P[..., 0], P[..., 1]
    x1, y1 = np.roll(x, -1, -1), np.roll(y, -1, -1)
    c = x * y1 - x1 * y
    a = c.sum(-1) / 2
    cx = ((x + x1) * c).sum(-1) / (6 * a)
    cy = ((y + y1) * c).sum(-1) / (6 * a)
    return a, np.stack([cx, cy], -1)


def exact_centroid(cam, pose, shape, center, normal, u, n=240):
    """The image centroid of a fixture: its area integral through the lens (see the module)."""
    normal = np.asarray(normal, float)
    u = np.asarray(u, float)
    v = np.cross(normal, u)
    if shape.type in ("disk", "ring"):
        r0 = 0.0 if shape.type == "disk" else shape.inner_radius_m
        r = np.linspace(r0, shape.radius_m, n + 1)
        t = np.linspace(0, 2 * np.pi, 4 * n + 1)
        R, T = np.meshgrid(r, t, indexing="ij")
        A, B = R * np.cos(T), R * np.sin(T)
    else:
        hu, hv = shape.half_m
        A, B = np.meshgrid(np.linspace(-hu, hu, n + 1), np.linspace(-hv, hv, n + 1), indexing="ij")
    X = center + A[..., None] * u + B[..., None] * v
    uv = cam.project(X.reshape(-1, 3), pose.R_wc, pose.C).reshape(*A.shape, 2)
    quad = np.stack([uv[:-1, :-1], uv[1:, :-1], uv[1:, 1:], uv[:-1, 1:]], -2)
    a, c = _polygon(quad)
    a = np.abs(a)
    return (a[..., None] * c).sum((0, 1)) / a.sum(), a.sum()


def axes(scene):
    from benchmark.render import builder
    return {i: (e.center, e.normal, e.u) for i, e in enumerate(builder.emitters(scene)[:scene.leds.n])}


# ------------------------------------------------------------------------------------ schema
def test_shapes_validate_and_a_disk_scene_dumps_as_before():
    base = load_scene(os.path.join(ROOT, "scenes", "ci-small.yaml"))
    assert "yaw_deg" not in base.to_dict()["leds"]
    assert shaped(SHAPES["disk"]).to_dict() == base.to_dict()
    s = shaped(SHAPES["rectangle"], yaw=30)
    assert s.leds.shape.radius_m == pytest.approx(np.hypot(0.15, 0.1))
    assert s.to_dict()["leds"]["yaw_deg"] == 30
    from benchmark.errors import SceneError
    for bad, why in (({"type": "ring", "inner_radius_m": 0.1, "outer_radius_m": 0.05}, "inner_radius_m"),
                     ({"type": "linear", "length_m": 0.4, "width_m": 0.2}, "width_m"),
                     ({"type": "rectangle", "size_m": [0.6, 0.6]}, "overlap")):
        with pytest.raises(SceneError, match=why):
            shaped(bad)
    with pytest.raises(SceneError, match="yaw_deg has 2 values for 9 LEDs"):
        shaped(SHAPES["rectangle"], yaw=[1, 2])


def test_radiance_is_flux_over_area():
    from benchmark.photometry import LUMINOUS_EFFICACY_LM_PER_W as K
    for name, sh in SHAPES.items():
        s = shaped(sh).leds.shape
        assert shape_radiance(450.0, s) == pytest.approx(450.0 / (K * np.pi * s.area_m2), rel=1e-12)


def test_visible_uses_the_fixture_normal():
    """A camera just below a tilted fixture's height, beside it and looking at it, sees its face
    from the side the fixture is tilted towards, and only its back from the other (the level rule,
    "below the LED", would say both)."""
    from dataclasses import replace

    from benchmark.geometry import Pose
    s = shaped(SHAPES["disk"], tilt_deg=10)
    lm = led_map(s)
    assert lm.normals is not None and np.all(lm.normals[:, 2] < -0.9)
    cam = Camera.from_spec(s.camera, 1.0)
    assert visible(cam, poses(s)[0], lm).sum() == 9
    i = int(np.argmax(np.hypot(lm.normals[:, 0], lm.normals[:, 1])))
    p, n = lm.positions[i], lm.normals[i]
    side = np.array([n[0], n[1], 0.0]) / np.hypot(n[0], n[1])
    one = replace(lm, ids=lm.ids[i:i + 1], positions=lm.positions[i:i + 1], radius_m=lm.radius_m[i:i + 1],
                  frequency_hz=lm.frequency_hz[i:i + 1], normals=lm.normals[i:i + 1])
    seen = []
    for sign in (1, -1):
        C = p + sign * 0.5 * side - np.array([0.0, 0.0, 0.02])
        z = (p - C) / np.linalg.norm(p - C)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        seen.append(bool(visible(cam, Pose(0, C, R), one, margin_px=0.0)[0]))
    assert seen == [True, False]


# ----------------------------------------------------------------------------- the renders
CASES = {"disk": (SHAPES["disk"], None, None),
         "rectangle": (SHAPES["rectangle"], 25.0, None),
         "linear": (SHAPES["linear"], [10.0 * i for i in range(9)], None),
         "ring": (SHAPES["ring"], None, None),
         "tilted-disk": (SHAPES["disk"], None, 12.0),
         "tilted-rectangle": (SHAPES["rectangle"], 40.0, 12.0)}


@pytest.fixture(scope="module", params=list(CASES))
def direct(request):
    """The direct image (radiance, no bounce) of three LEDs of each case, ci-small at half scale."""
    pytest.importorskip("mitsuba")
    import benchmark.render as R
    from benchmark.render import builder
    shape, yaw, tilt = CASES[request.param]
    scene = shaped(shape, yaw, tilt)
    cam = Camera.from_spec(scene.camera, 0.5)
    pose = poses(scene)[1]
    r = R._renderer(scene, cam)
    ids = (0, 4, 8)
    with r.lock:
        r.set_pose(pose)
        r.set_emission({builder.led_key(i): c for c, i in enumerate(ids)})
        img = r.render(spp=64, seed=5, integrator=r.integrator("path", max_depth=1))
    return request.param, scene, cam, pose, ids, img


def test_rendered_centroid_is_the_exact_image_centroid(direct):
    name, scene, cam, pose, ids, img = direct
    L = shape_radiance(scene.leds.luminous_flux_lm, scene.leds.shape)
    ax = axes(scene)
    for c, i in enumerate(ids):
        ch = img[..., c].astype(float)
        yy, xx = np.mgrid[:ch.shape[0], :ch.shape[1]]
        got = np.array([(ch * xx).sum(), (ch * yy).sum()]) / ch.sum()
        want, area_px = exact_centroid(cam, pose, scene.leds.shape, *ax[i])
        assert np.linalg.norm(got - want) < 0.02, (name, i, got, want)
        # the image's flux: radiance times its area (the ring's mesh has the annulus' area)
        assert ch.sum() == pytest.approx(L * area_px, rel=2e-3), (name, i)
        if name == "ring":      # the hole is dark
            u0, v0 = cam.project(ax[i][0][None], pose.R_wc, pose.C)[0]
            assert ch[int(round(v0)), int(round(u0))] == 0.0


# --------------------------------------------------------------------------- the detector
def _striped(cx, cy, shape, period, phase, H=240, W=320, ss=8, box=40):
    """A synthetic blob (no renderer): the exact pixel coverage of a shape centred at (cx, cy)
    in pixels (``('rect', w, h, yaw)`` or ``('ring', r_in, r_out)``), supersampled, times a
    rolling shutter's square-wave line gains (lit 1, dark 0.03) of ``period`` lines."""
    o = (np.arange(ss) + 0.5) / ss - 0.5
    x0, y0 = int(cx) - box, int(cy) - box
    yy, xx = np.mgrid[y0:y0 + 2 * box, x0:x0 + 2 * box]
    X = xx[..., None, None] + o[None, None, None, :] - cx
    Y = yy[..., None, None] + o[None, None, :, None] - cy
    if shape[0] == "rect":
        c, s = np.cos(shape[3]), np.sin(shape[3])
        inside = (np.abs(c * X + s * Y) <= shape[1] / 2) & (np.abs(-s * X + c * Y) <= shape[2] / 2)
    else:
        r2 = X * X + Y * Y
        inside = (r2 <= shape[2] ** 2) & (r2 >= shape[1] ** 2)
    cov = np.zeros((H, W))
    cov[y0:y0 + 2 * box, x0:x0 + 2 * box] = inside.mean((2, 3))
    gain = np.where(((np.arange(H) + phase) % period) < period / 2, 1.0, 0.03)
    yy, xx = np.mgrid[0:H, 0:W]
    return cov * gain[:, None], np.array([(cov * xx).sum(), (cov * yy).sum()]) / cov.sum()


@pytest.mark.parametrize("shape,model,rms_max,rms_disk_min", [
    (("rect", 30.0, 18.0, 0.3), "any", 0.3, 1.0),     # measured: any 0.16/0.21 px, disk fit 0.29/1.18
    (("rect", 30.0, 18.0, 0.9), "any", 0.3, 1.0),     # any 0.16/0.23, disk fit 0.82/1.26
    (("ring", 6.0, 12.0), "disk", 0.1, None)])        # disk fit 0.01/0.06 (any: 0.005/0.82)
def test_detector_centre_of_striped_panels_and_rings(shape, model, rms_max, rms_disk_min):
    """Over the stripes' phase (16 phases of an 8-line period): the detector's centre against
    the blob's exact image centroid, for the model :func:`benchmark.pipeline.detect_params`
    picks, unbiased (the mean over phases) and within ``rms_max`` px rms per axis; on a panel the
    disk fit errs by more than ``rms_disk_min`` along the stripes."""
    from benchmark import detect as D
    from benchmark.detect import DetectParams
    from benchmark.geometry import LedMap
    cam = Camera.from_spec(load_scene(os.path.join(ROOT, "scenes", "ci-small.yaml")).camera, 0.5)
    leds = LedMap(np.arange(1), np.zeros((1, 3)), np.full(1, 0.1), np.zeros(1))
    err = {"disk": [], "any": []}
    for phase in np.arange(0, 8, 0.5):
        cov, want = _striped(160.3, 120.6, shape, 8, phase)
        for m in err:
            d = D.detect(20 + 800 * cov, cam, leds, black_level=20, mode="oracle",
                         expected={0: tuple(want)}, gate_px=20, params=DetectParams(shape_model=m))
            assert len(d) == 1          # one blob: a ring's hole and the dark stripes split nothing
            err[m].append((d.u[0] - want[0], d.v[0] - want[1]))
    e = np.array(err[model])
    assert np.all(np.abs(e.mean(0)) < 0.05), e.mean(0)
    assert np.all(np.sqrt((e ** 2).mean(0)) < rms_max), np.sqrt((e ** 2).mean(0))
    if rms_disk_min is not None:
        assert np.sqrt((np.array(err["disk"]) ** 2).mean(0)).max() > rms_disk_min
