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

from benchmark.core.camera import Camera
from benchmark.world.geometry import led_map, poses
from benchmark.core.frames import visible
from benchmark.core.photometry import shape_radiance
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
    from benchmark.core.exceptions import SceneError
    for bad, why in (({"type": "ring", "inner_radius_m": 0.1, "outer_radius_m": 0.05}, "inner_radius_m"),
                     ({"type": "linear", "length_m": 0.4, "width_m": 0.2}, "width_m"),
                     ({"type": "rectangle", "size_m": [0.6, 0.6]}, "overlap")):
        with pytest.raises(SceneError, match=why):
            shaped(bad)
    with pytest.raises(SceneError, match="yaw_deg has 2 values for 9 LEDs"):
        shaped(SHAPES["rectangle"], yaw=[1, 2])


def test_radiance_is_flux_over_area():
    from benchmark.core.photometry import LUMINOUS_EFFICACY_LM_PER_W as K
    for name, sh in SHAPES.items():
        s = shaped(sh).leds.shape
        assert shape_radiance(450.0, s) == pytest.approx(450.0 / (K * np.pi * s.area_m2), rel=1e-12)


def test_visible_uses_the_fixture_normal():
    """A camera just below a tilted fixture's height, beside it and looking at it, sees its face
    from the side the fixture is tilted towards, and only its back from the other (the level rule,
    "below the LED", would say both)."""
    from dataclasses import replace

    from benchmark.core.frames import Pose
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
    (("rect", 30.0, 18.0, 0.3), "any", 0.3, 1.0),     # measured: any 0.18/0.21 px, disk fit 0.29/1.18
    (("rect", 30.0, 18.0, 0.9), "any", 0.3, 1.0),     # any 0.16/0.23, disk fit 0.82/1.26
    (("ring", 6.0, 12.0), "disk", 0.1, None)])        # disk fit 0.01/0.06 (any: 0.05/0.82)
def test_detector_centre_of_striped_panels_and_rings(shape, model, rms_max, rms_disk_min):
    """Over the stripes' phase (16 phases of an 8-line period): the detector's centre against
    the blob's exact image centroid, for the model :func:`benchmark.detect.params.detect_params`
    picks, unbiased (the mean over phases) and within ``rms_max`` px rms per axis; on a panel the
    disk fit errs by more than ``rms_disk_min`` along the stripes."""
    from benchmark import detect as D
    from benchmark.detect import DetectParams
    from benchmark.core.frames import LedMap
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


# ----------------------------------------------------------------------------- the diffuser
TABLE = {"type": "table", "angles_deg": [0, 30, 60, 90], "relative_intensity": [2.0, 1.8, 0.6, 0.0]}


def _profile(theta):
    """The table's radiance factor t(θ) / (t(0) cos θ), in numpy."""
    t = np.interp(np.degrees(theta), TABLE["angles_deg"], TABLE["relative_intensity"]) / 2.0
    return t / np.cos(theta)


def profiled(shape=SHAPES["disk"]):
    d = shaped(shape).to_dict()
    d["leds"]["diffuser"] = TABLE
    return scene_from_dict(d)


def test_diffuser_validates_and_normalises_the_flux():
    from benchmark.core.exceptions import SceneError
    from benchmark.core.photometry import LUMINOUS_EFFICACY_LM_PER_W as K
    from benchmark.core.photometry import profile_integral
    assert "diffuser" not in shaped(SHAPES["disk"]).to_dict()["leds"]
    for bad, why in (({"type": "table", "angles_deg": [0, 90], "relative_intensity": [1, 0.2]}, "0 at 90"),
                     ({"type": "table", "angles_deg": [0, 50, 40, 90], "relative_intensity": [1, 1, 1, 0]},
                      "increase"),
                     ({"type": "lambertian", "angles_deg": [0, 90]}, "only for type table")):
        d = shaped(SHAPES["disk"]).to_dict()
        d["leds"]["diffuser"] = bad
        with pytest.raises(SceneError, match=why):
            scene_from_dict(d)
    # the exact integral against a fine quadrature; a cos table is Lambertian (the same radiance)
    th = np.linspace(0, np.pi / 2, 200001)
    t = np.interp(np.degrees(th), TABLE["angles_deg"], TABLE["relative_intensity"])
    f = t * np.sin(th)
    assert profile_integral(TABLE["angles_deg"], TABLE["relative_intensity"]) == pytest.approx(
        (f[1:] + f[:-1]).sum() / 2 * (th[1] - th[0]), rel=1e-9)
    s = profiled()
    L0 = shape_radiance(450.0, s.leds.shape, s.leds.diffuser)
    # Φ = ∫ L(θ) cos θ dΩ A, by quadrature over the hemisphere
    Lth = L0 * _profile(th[:-1]) * np.cos(th[:-1])
    flux_w = s.leds.shape.area_m2 * 2 * np.pi * ((Lth * np.sin(th[:-1])).sum() * (th[1] - th[0]))
    assert flux_w * K == pytest.approx(450.0, rel=1e-4)


@pytest.fixture(scope="module")
def profiled_render():
    pytest.importorskip("mitsuba")
    import benchmark.render as R
    from benchmark.render import builder
    scene = profiled()
    cam = Camera.from_spec(scene.camera, 0.5)
    r = R._renderer(scene, cam)
    return scene, cam, r, R, builder


def test_profiled_fixture_shows_its_radiance_at_its_angle(profiled_render):
    """The direct image of a fixture with a table diffuser: each interior pixel's radiance is
    L₀ t(θ) / (t(0) cos θ) at the angle θ of its own ray from the fixture's normal."""
    import scipy.ndimage as ndi
    scene, cam, r, R, builder = profiled_render
    from benchmark.core.frames import Pose, phone_rotation
    L0 = shape_radiance(scene.leds.luminous_flux_lm, scene.leds.shape, scene.leds.diffuser)
    # a phone off to one side and tilted, so that the LEDs are seen from 20-50 degrees
    pose = Pose(0, np.array([0.2, 0.3, 0.6]), phone_rotation(0.3, np.radians(35), np.radians(50)))
    with r.lock:
        r.set_pose(pose)
        r.set_emission({builder.led_key(i): i % 3 for i in range(9)})
        img = r.render(spp=16, seed=1, integrator=r.integrator("path", max_depth=1))
    lm = led_map(scene)
    seen = []
    for i in range(9):
        ch = img[..., i % 3]
        uv = cam.project(lm.positions[i][None], pose.R_wc, pose.C)[0]
        if not cam.in_image(uv[None], 10.0)[0]:
            continue
        lab, _ = ndi.label(ch > 0)
        here = lab == lab[int(round(uv[1])), int(round(uv[0]))]
        inner = ndi.binary_erosion(here, iterations=2)
        vv, uu = np.nonzero(inner)
        xn = cam.undistort_normalized(np.column_stack([uu, vv]).astype(float))
        d = np.column_stack([xn, np.ones(len(xn))]) @ pose.R_wc.T
        X = pose.C + ((lm.positions[i][2] - pose.C[2]) / d[:, 2])[:, None] * d
        to_cam = pose.C - X
        theta = np.arccos(-to_cam[:, 2] / np.linalg.norm(to_cam, axis=1))     # normal (0, 0, -1)
        want = L0 * _profile(theta)
        assert np.abs(ch[vv, uu] / want - 1).max() < 2e-3, i
        seen.append(np.degrees(theta).mean())
    assert len(seen) >= 3 and max(seen) > 40 and min(seen) < 30, seen


def test_profiled_fixture_lights_the_floor_by_its_intensity(profiled_render):
    """Next-event estimation from the floor: the floor's radiance (one bounce: max_depth 2) is
    ρ/π ∫ L(θ_e) cos θ_e cos θ_r / r² dA over the fixture, integrated here in numpy."""
    scene, cam, r, R, builder = profiled_render
    from benchmark.core.frames import Pose, rot_x
    lm = led_map(scene)
    p = lm.positions[4]
    pose = Pose(0, np.array([p[0], p[1], 1.0]), rot_x(np.pi))   # looking straight down
    with r.lock:
        r.set_pose(pose)
        r.set_emission({builder.led_key(4): 0})
        img = r.render(spp=64, seed=2, integrator=r.integrator("path", max_depth=2))[..., 0]
    L0 = shape_radiance(scene.leds.luminous_flux_lm, scene.leds.shape, scene.leds.diffuser)
    rho = scene.room.materials.floor.reflectance
    rr, tt = np.meshgrid((np.arange(200) + 0.5) / 200 * scene.leds.shape.radius_m,
                         (np.arange(256) + 0.5) / 256 * 2 * np.pi, indexing="ij")
    E = np.c_[rr.ravel() * np.cos(tt.ravel()), rr.ravel() * np.sin(tt.ravel())] + p[:2]
    dA = (scene.leds.shape.radius_m / 200) * rr.ravel() * (2 * np.pi / 256)
    for du, dv in ((0, 0), (60, 0), (0, -70), (-90, 50)):
        u, v = cam.width / 2 + du, cam.height / 2 + dv
        xn = cam.undistort_normalized(np.array([[u, v]]))[0]
        d = np.array([*xn, 1.0]) @ pose.R_wc.T
        P = pose.C + (-pose.C[2] / d[2]) * d                     # the floor point
        w = np.c_[E - P[:2], np.full(len(E), p[2])]
        r2 = (w ** 2).sum(1)
        cos = p[2] / np.sqrt(r2)                                 # at the fixture and at the floor
        want = rho / np.pi * (L0 * _profile(np.arccos(cos)) * cos * cos / r2 * dA).sum()
        got = img[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3].mean()
        assert got == pytest.approx(want, rel=1e-3), (du, dv, got / want)     # measured: 1e-4
