"""Known answers for every solver: exact recovery from noise-free projections, honest failures,
robustness to a mislabelled LED, the 3-LED root rule, the IMU convention and the plug-in API."""
from __future__ import annotations

import textwrap

import numpy as np
import pytest

from benchmark.core.camera import Camera, world_to_camera
from benchmark.core.frames import LedMap, imu_from_rotation, phone_rotation, rot_x, rotation_from_imu, Pose
from benchmark.world.geometry import simulate_imu
from benchmark.core.records import Detections, Observation
from benchmark.core.frames import ImuPrior
from benchmark.core.photometry import led_radiance
from benchmark.scene import load_scene
from solvers import _common as cm
from benchmark.solve.registry import BUILTINS, INPUTS, available_solvers, load_solver, make_solver
from benchmark.core.exceptions import SolverError
from solvers.ica import IcaParams, ica_minimize

ALL = list(BUILTINS)
#: solvers that estimate position from bearings only (the 3-LED rule applies to them)
BEARINGS_ONLY = ["va_ica", "va_lm", "pnp_sqpnp", "p3p_lambdatwist", "aoa_distances"]
#: solvers that vote out inconsistent detections (RANSAC)
ROBUST = ["p3p_lambdatwist", "pnp_robust"]
KAPPA = 3.0e9      # flux_per_intensity of the synthetic photometric calibration

# a 3 x 3 grid 0.5 m apart on a 2.4 m ceiling, slightly irregular so that no three are collinear by accident
_XY = np.array([[x, y] for y in (0.5, 1.0, 1.5) for x in (0.5, 1.0, 1.5)]) + \
    np.array([[0, 0], [0.03, -0.02], [0, 0.01], [-0.02, 0], [0.01, 0.02], [0, -0.03], [0.02, 0], [0, 0], [-0.01, 0.02]])
LEDS = LedMap(np.arange(9), np.column_stack([_XY, np.full(9, 2.4)]), np.full(9, 0.03), np.zeros(9), np.full(9, 500.0))

CAMERAS = {
    # the study's Table II camera at the paper-sim render scale (fx != fy, very wide)
    "paper": Camera.from_spec(load_scene("paper-sim").camera, 0.25),
    # a phone-like camera with strong distortion (ci-small's lens)
    "distorted": Camera.from_spec(load_scene("ci-small").camera, 1.0),
}


def observe(cam: Camera, C, R, ids, *, frame_id="f0", imu: ImuPrior | None | str = "exact",
            uv=None, leds: LedMap = LEDS) -> Observation:
    """A noise-free observation: exact projections, Lambertian fluxes per the rss contract, exact IMU."""
    ids = np.asarray(ids, dtype=int)
    X = leds.lookup(ids)
    Xc = world_to_camera(X, R, C)
    if uv is None:
        uv = cam.project_cam(Xc)
    d = np.linalg.norm(Xc, axis=1)
    xn = Xc[:, :2] / Xc[:, 2:]
    jac = np.abs(np.linalg.det(cam._distort_jacobian(xn)))
    I0 = np.array([led_radiance(f, r) * np.pi * r ** 2 for f, r in
                   zip(leds.luminous_flux_lm[ids], leds.radius_m[ids])])
    flux = KAPPA * I0 * ((X[:, 2] - C[2]) / d) * (Xc[:, 2] / d) * jac / d ** 2
    if isinstance(imu, str):
        g, yaw = imu_from_rotation(R)
        imu = ImuPrior(g, yaw)
    return Observation(frame_id, Detections.from_points(ids, uv, flux), cam, leds, imu, None,
                       {"flux_per_intensity": KAPPA})


def random_pose(g: np.random.Generator, cam: Camera, n_min: int, max_tilt_deg: float = 25.0, z=(0.0, 1.0)):
    """A random pose that sees at least n_min LEDs; returns (C, R, ids of the visible LEDs)."""
    for _ in range(1000):
        C = np.array([g.uniform(0.3, 1.7), g.uniform(0.3, 1.7), g.uniform(*z)])
        R = phone_rotation(g.uniform(-np.pi, np.pi), np.radians(g.uniform(0, max_tilt_deg)), g.uniform(-np.pi, np.pi))
        Xc = world_to_camera(LEDS.positions, R, C)
        vis = np.nonzero(cam.sees(Xc, 2.0))[0]
        if len(vis) >= n_min:
            return C, R, vis
    raise AssertionError("no pose found")


# Noise-free recovery, held near what each reaches on the frames of the exact-recovery test (worst
# of its 10): va_ica 5e-15 m (LM-polished), va_ica_paper 5e-10 m (the bare ICA, 5 and 7 LEDs);
# the others to 1e-6 m.
EXACT_TOL = {"va_ica": 5e-14, "va_ica_paper": 5e-9}


def _tol(name):
    return EXACT_TOL.get(name, 1e-6)


def _solver(name, **kw):
    if name == "rss_trilateration":
        kw.setdefault("camera_z_m", 0.0)
    return make_solver(name, **kw)


# --------------------------------------------------------------------------- exact recovery
@pytest.mark.parametrize("camname", list(CAMERAS))
@pytest.mark.parametrize("name", ALL)
def test_every_solver_recovers_the_exact_pose_from_noise_free_frames(name, camname):
    cam = CAMERAS[camname]
    g = np.random.default_rng(11 + ALL.index(name))
    s = _solver(name)
    zr = (0.0, 0.0) if name == "rss_trilateration" else (0.0, 1.0)      # rss: known height (floor)
    for k in range(5):
        C, R, vis = random_pose(g, cam, 5 if k % 2 else 7, z=zr)
        ids = vis if k % 2 else g.permutation(vis)
        e = s.solve(observe(cam, C, R, ids, frame_id=f"{camname}-{k}"))
        assert e.ok, (name, k, e.info)
        err = np.linalg.norm(e.position_m - C)
        assert err < _tol(name), (name, camname, k, err, e.info)
        if e.rotation_wc is not None:
            assert np.abs(e.rotation_wc - R).max() < _tol(name), (name, k)
        assert e.position_m.shape == (3,) and isinstance(e.info.get("reason"), str)


def test_va_ica_reaches_a_millimetre_without_the_polish():
    """The ICA itself does the work: with 300 decades the bare algorithm lands within 1 mm (with the
    default 200 its median error is ~1e-10 m, but a few poses in 60 stall near 1 mm; the polish
    then finishes them)."""
    cam = CAMERAS["paper"]
    g = np.random.default_rng(3)
    s = make_solver("va_ica", polish=False, max_decades=300)
    for k in range(5):
        C, R, vis = random_pose(g, cam, 4)
        e = s.solve(observe(cam, C, R, vis[:4 + k], frame_id=str(k)))
        assert e.ok and not e.info["polished"]
        assert np.linalg.norm(e.position_m - C) < 1e-3, e.info
        assert e.info["iterations"] <= s.max_decades and e.info["ica_stop"] in ("one empire", "max decades")


def test_va_ica_is_seeded_by_frame_and_seed():
    cam = CAMERAS["paper"]
    C, R, vis = random_pose(np.random.default_rng(4), cam, 6)
    o = observe(cam, C, R, vis)
    short = dict(max_decades=30, polish=False)        # stop early, so that the draws show
    a, b = make_solver("va_ica", **short).solve(o), make_solver("va_ica", **short).solve(o)
    assert np.array_equal(a.position_m, b.position_m)
    c = make_solver("va_ica", seed=1, **short).solve(o)
    assert not np.array_equal(c.position_m, a.position_m)
    d = make_solver("va_ica", **short).solve(Observation("other", o.detections, cam, LEDS))
    assert not np.array_equal(d.position_m, a.position_m)
    assert np.linalg.norm(make_solver("va_ica", seed=1).solve(o).position_m - C) < 1e-6


# ----------------------------------------------------------------------------- 3 LEDs: roots
@pytest.mark.parametrize("name", BEARINGS_ONLY)
def test_three_leds_flat_phone_gets_the_true_root_and_says_why(name):
    cam = CAMERAS["paper"]
    g = np.random.default_rng(5)
    s = _solver(name)
    for k in range(5):
        C = np.array([g.uniform(0.3, 1.7), g.uniform(0.3, 1.7), 0.0])
        R = phone_rotation(g.uniform(-np.pi, np.pi))
        ids = g.choice(9, 3, replace=False)
        o = observe(cam, C, R, ids, frame_id=f"k{k}", imu=None)
        e = s.solve(o)
        if not e.ok and "collinear" in e.info["reason"]:
            continue
        assert e.ok, e.info
        assert np.linalg.norm(e.position_m - C) < 1e-6, (name, k, e.info)     # va_ica: 1.3e-13
        assert e.info["root_rule"] in ("unique", "most-upright") and e.info["roots"] >= 1
        assert len(e.info["root_candidates"]) == e.info["roots"]


def test_three_leds_tilted_phone_with_imu_gets_the_true_root_by_gravity():
    cam = CAMERAS["paper"]
    g = np.random.default_rng(6)
    s = make_solver("p3p_lambdatwist")
    rules = set()
    for k in range(8):
        C, R, vis = random_pose(g, cam, 3, max_tilt_deg=35)
        ids = g.choice(vis, 3, replace=False)
        e = s.solve(observe(cam, C, R, ids, frame_id=f"t{k}"))
        if not e.ok and "collinear" in e.info["reason"]:
            continue
        assert e.ok and np.linalg.norm(e.position_m - C) < 1e-6, e.info
        rules.add(e.info["root_rule"])
    assert "imu-gravity" in rules


def test_va_ica_with_three_leds_reports_which_zero_it_found():
    cam = CAMERAS["paper"]
    C = np.array([0.7, 1.1, 0.0])
    e = make_solver("va_ica").solve(observe(cam, C, phone_rotation(0.4), [0, 2, 6], imu=None))
    assert e.ok and np.linalg.norm(e.position_m - C) < 1e-6
    assert e.info["ica_root"] is not None and 0 <= e.info["ica_root"] < e.info["roots"]


# ------------------------------------------------------------------------------ degenerate
@pytest.mark.parametrize("name", ALL)
def test_too_few_leds_fail_with_a_reason(name):
    cam = CAMERAS["paper"]
    C, R = np.array([1.0, 1.0, 0.0]), phone_rotation(0.2)
    n = 1 if name == "aoa_imu" else (3 if name in ("pnp_epnp", "pnp_ippe", "pnp_iterative") else 2)
    e = _solver(name).solve(observe(cam, C, R, [4, 5, 1][:n]))
    assert not e.ok and "needs at least" in e.info["reason"], e.info
    assert np.all(np.isnan(e.position_m))
    e = _solver(name).solve(Observation("empty", Detections.empty(), cam, LEDS))
    assert not e.ok and e.info["reason"]


@pytest.mark.parametrize("name", [n for n in ALL if n != "aoa_imu"])
def test_collinear_leds_fail_with_a_reason(name):
    cam = CAMERAS["paper"]
    line = LedMap(np.arange(5), np.array([[0.5 + 0.25 * i, 1.0, 2.4] for i in range(5)]), np.full(5, 0.03),
                  np.zeros(5), np.full(5, 500.0))
    C, R = np.array([0.9, 0.6, 0.0]), phone_rotation(0.3, 0.1, 0.5)
    for ids in ([0, 2, 4], [0, 1, 2, 3, 4]):
        e = _solver(name).solve(observe(cam, C, R, ids, leds=line))
        assert not e.ok, (name, ids)
        assert "collinear" in e.info["reason"] or "needs at least 4" in e.info["reason"], e.info


def test_aoa_imu_handles_collinear_leds_since_the_rotation_is_known():
    cam = CAMERAS["paper"]
    line = LedMap(np.arange(3), np.array([[0.5, 1.0, 2.4], [1.0, 1.0, 2.4], [1.5, 1.0, 2.4]]), np.full(3, 0.03),
                  np.zeros(3), np.full(3, 500.0))
    C, R = np.array([0.9, 0.6, 0.3]), phone_rotation(0.3, 0.1, 0.5)
    e = make_solver("aoa_imu").solve(observe(cam, C, R, [0, 1, 2], leds=line))
    assert e.ok and np.linalg.norm(e.position_m - C) < 1e-9
    assert not make_solver("aoa_imu").solve(observe(cam, C, R, [0, 1, 2], leds=line, imu=None)).ok


@pytest.mark.parametrize("name", [n for n in ALL if n != "rss_trilateration"])
def test_leds_behind_the_camera_fail_with_a_reason(name):
    """A camera looking at the floor cannot image the ceiling; a pinhole still maps points behind it
    to pixels.  No solver may return a position from such a frame."""
    cam = CAMERAS["paper"]
    C, R = np.array([0.8, 0.9, 0.0]), rot_x(np.pi) @ phone_rotation(0.3)
    for ids in (np.arange(9), np.array([0, 2, 6])):
        X = LEDS.lookup(ids)
        assert np.all(world_to_camera(X, R, C)[:, 2] < 0)
        e = _solver(name).solve(observe(cam, C, R, ids))
        assert not e.ok and e.info["reason"], (name, len(ids), e.position_m)


@pytest.mark.parametrize("name", ALL)
def test_ids_not_on_the_map_are_dropped_and_named(name):
    cam = CAMERAS["paper"]
    C, R, vis = random_pose(np.random.default_rng(8), cam, 6, z=(0.0, 0.0))
    o = observe(cam, C, R, vis)
    bad = o.detections.led_id.copy()
    bad[:] = [40 + i for i in range(len(bad))]
    bad[-1] = -1
    e = _solver(name).solve(Observation("u", Detections.from_points(bad, o.detections.uv, o.detections.flux),
                                        cam, LEDS, o.imu, None, o.photometric))
    assert not e.ok and "id not on the LED map" in e.info["reason"]
    # one unknown id among good ones: dropped, listed, and the answer still exact
    bad = o.detections.led_id.copy()
    bad[0] = 99
    e = _solver(name).solve(Observation("u1", Detections.from_points(bad, o.detections.uv, o.detections.flux),
                                        cam, LEDS, o.imu, None, o.photometric))
    assert e.ok and e.info["dropped"] == {"id not on the LED map": [99]}
    assert np.linalg.norm(e.position_m - C) < 1e-6          # va_ica_paper: 5e-9 on this frame


def test_rss_needs_its_calibration_and_unsaturated_blobs():
    cam = CAMERAS["paper"]
    C, R, vis = random_pose(np.random.default_rng(9), cam, 5, z=(0, 0))
    o = observe(cam, C, R, vis)
    s = make_solver("rss_trilateration")
    assert not s.solve(Observation("x", o.detections, cam, LEDS, None, None, None)).ok
    d = o.detections
    sat = np.ones(len(d), dtype=bool)
    sat[:2] = False
    o2 = Observation("y", Detections(d.led_id, d.u, d.v, d.area, d.flux, sat), cam, LEDS, None, None, o.photometric)
    e = s.solve(o2)
    assert not e.ok and "unsaturated" in e.info["reason"]


PANEL_TABLE = {"type": "table", "angles_deg": [0, 30, 60, 90], "relative_intensity": [2.0, 1.8, 0.6, 0.0]}


def _table_observation(cam, C, R, ids, leds):
    """Noise-free fluxes of 0.6 m square panels with PANEL_TABLE's diffuser, from what the renderer
    emits: radiance L₀ t(φ) / (t(0) cos φ) (benchmark.core.photometry.shape_radiance) over the panel's
    projected area A cos φ; the camera's side of the rss contract as in :func:`observe`."""
    from benchmark.core.photometry import shape_radiance
    from benchmark.scene.schema import Diffuser, RectangleShape as Rectangle
    shape, diff = Rectangle(type="rectangle", size_m=[0.6, 0.6]), Diffuser(**PANEL_TABLE)
    X = leds.lookup(ids)
    Xc = world_to_camera(X, R, C)
    d = np.linalg.norm(Xc, axis=1)
    phi = np.degrees(np.arccos((X[:, 2] - C[2]) / d))
    t = np.interp(phi, PANEL_TABLE["angles_deg"], PANEL_TABLE["relative_intensity"])
    intensity = shape_radiance(500.0, shape, diff) * shape.area_m2 * t / PANEL_TABLE["relative_intensity"][0]
    xn = Xc[:, :2] / Xc[:, 2:]
    jac = np.abs(np.linalg.det(cam._distort_jacobian(xn)))
    flux = KAPPA * intensity * (Xc[:, 2] / d) * jac / d ** 2
    return Observation("t", Detections.from_points(ids, cam.project_cam(Xc), flux), cam, leds, None, None,
                       {"flux_per_intensity": KAPPA})


def test_rss_ranges_from_the_fixtures_diffuser_profile():
    """A panel behind a diffuser that is not Lambertian (PANEL_TABLE): rss recovers the exact
    position when the map carries the profile, and is centimetres off when it assumes Lambertian."""
    from dataclasses import replace
    cam = CAMERAS["paper"]
    prof = (tuple(PANEL_TABLE["angles_deg"]), tuple(PANEL_TABLE["relative_intensity"]))
    leds = replace(LEDS, intensity_profile=prof)
    g = np.random.default_rng(21)
    s = make_solver("rss_trilateration", camera_z_m=0.0)
    for k in range(4):
        C, R, vis = random_pose(g, cam, 5, z=(0, 0))
        e = s.solve(_table_observation(cam, C, R, vis, leds))
        assert e.ok and np.linalg.norm(e.position_m - C) < 1e-6, (k, e.info)
        o = _table_observation(cam, C, R, vis, leds)
        lamb = s.solve(Observation("l", o.detections, cam, LEDS, None, None, o.photometric))
        assert not lamb.ok or np.linalg.norm(lamb.position_m - C) > 0.2, k      # 0.29-0.47 m


def test_radiant_intensity_is_what_the_renderer_emits():
    """photometry.radiant_intensity (the rss model) against the renderer's radiance times the
    fixture's projected area: a Lambertian disk, a Lambertian panel and a panel with a table."""
    from benchmark.core.photometry import radiant_intensity, shape_radiance
    from benchmark.scene.schema import Diffuser, DiskShape as Disk, RectangleShape as Rectangle
    cos_phi = np.cos(np.radians([0.0, 20.0, 45.0, 70.0]))
    disk = Disk(type="disk", radius_m=0.05)
    panel = Rectangle(type="rectangle", size_m=[0.6, 0.3])
    for shape in (disk, panel):
        np.testing.assert_allclose(radiant_intensity(800.0, cos_phi),
                                   shape_radiance(800.0, shape) * shape.area_m2 * cos_phi, rtol=1e-12)
    diff = Diffuser(**PANEL_TABLE)
    t = np.interp(np.degrees(np.arccos(cos_phi)), PANEL_TABLE["angles_deg"], PANEL_TABLE["relative_intensity"])
    prof = (PANEL_TABLE["angles_deg"], PANEL_TABLE["relative_intensity"])
    np.testing.assert_allclose(radiant_intensity(800.0, cos_phi, prof),
                               shape_radiance(800.0, panel, diff) * panel.area_m2 * t
                               / PANEL_TABLE["relative_intensity"][0], rtol=1e-12)
    # and independently: the intensity over the hemisphere, 2π ∫ I(θ) sin θ dθ, is the flux Φ / K
    from benchmark.core.photometry import LUMINOUS_EFFICACY_LM_PER_W as K
    th = np.linspace(0.0, np.pi / 2, 200001)
    for p in (None, prof):
        I = radiant_intensity(800.0, np.cos(th), p) * np.sin(th)
        assert 2 * np.pi * np.sum((I[1:] + I[:-1]) / 2 * np.diff(th)) == pytest.approx(800.0 / K, rel=1e-8)


# ------------------------------------------------------------------------- mislabelled LED
def test_a_mislabelled_led_among_seven_is_survived_by_ransac_and_refused_by_the_others():
    cam = CAMERAS["distorted"]
    g = np.random.default_rng(10)
    for k in range(5):
        C, R, vis = random_pose(g, cam, 7)
        ids = vis[:7]
        o = observe(cam, C, R, ids, frame_id=f"m{k}")
        wrong = ids.copy()
        missing = [i for i in range(9) if i not in ids]
        wrong[3] = missing[0] if missing else ids[4]        # the blob of one LED carries another's id
        bad = Observation(o.frame_id, Detections.from_points(wrong, o.detections.uv, o.detections.flux), cam, LEDS,
                          o.imu, None, o.photometric)
        for name in ROBUST:
            e = make_solver(name).solve(bad)
            assert e.ok and np.linalg.norm(e.position_m - C) < 1e-6, (name, e.info)
            assert e.info["outlier_ids"] == [int(wrong[3])], name
        # every other bearing solver refuses the frame (rss is left out: these poses are not at its
        # known height, and its flux-residual tolerance must absorb rolling-shutter stripes)
        for name in [n for n in ALL if n not in ("rss_trilateration", *ROBUST)]:
            r = _solver(name).solve(bad)
            assert not r.ok and r.info["reason"], (name, r.position_m, C, r.info)


# ------------------------------------------------------------------- compiled refinement (poselib)
_TANGENTIAL = Camera(CAMERAS["distorted"].K, np.array([0.06, -0.12, 0.004, -0.003, 0.05]),
                     CAMERAS["distorted"].width, CAMERAS["distorted"].height)


@pytest.mark.parametrize("camname", [*CAMERAS, "tangential"])
def test_poselib_camera_projects_exactly_as_the_camera_model(camname):
    cam = _TANGENTIAL if camname == "tangential" else CAMERAS[camname]
    g = np.random.default_rng(21)
    Xc = np.column_stack([g.uniform(-0.6, 0.6, (200, 2)), np.ones(200)])
    pl = cm.poselib_camera(cam)
    uv = np.asarray(pl.project(Xc[:, :2]))
    assert np.abs(uv - cam.project_cam(Xc)).max() < 1e-9


@pytest.mark.parametrize("camname", list(CAMERAS))
def test_compiled_refinement_reaches_the_numpy_lm_minimum(camname):
    """poselib's LM and the numpy LM minimise the same pixel cost from a perturbed start: same pose
    to 1e-8 m, same RMS; a skewed K, which poselib lacks, takes the numpy path."""
    cam = CAMERAS[camname]
    g = np.random.default_rng(22)
    for k in range(10):
        C, R, vis = random_pose(g, cam, 5)
        X = LEDS.lookup(vis)
        uv = cam.project(X, R, C) + g.normal(0, 0.3, (len(vis), 2))
        R0 = R @ rot_x(0.02)
        C0 = C + g.normal(0, 0.02, 3)
        Ra, Ca, ra, _ = cm.refine_pose_pixels(cam, X, uv, R0, C0)
        Rb, Cb, rb, _ = cm.refine_pose_pixels_numpy(cam, X, uv, R0, C0)
        assert np.linalg.norm(Ca - Cb) < 1e-8 and np.abs(Ra - Rb).max() < 1e-8 and abs(ra - rb) < 1e-9, k
    skewed = Camera(cam.K + np.array([[0, 2.0, 0], [0, 0, 0], [0, 0, 0]]), cam.dist, cam.width, cam.height)
    assert cm.poselib_camera(skewed) is None


@pytest.mark.parametrize("camname", [*CAMERAS, "tangential", "skewed"])
def test_compiled_reprojection_errors_match_the_camera_model(camname):
    cam = {"tangential": _TANGENTIAL, "skewed": Camera(_TANGENTIAL.K + [[0, 3.0, 0], [0, 0, 0], [0, 0, 0]],
                                                       _TANGENTIAL.dist, 100, 100)}.get(camname) or CAMERAS[camname]
    g = np.random.default_rng(24)
    C, R, vis = random_pose(g, CAMERAS["paper"], 4)
    X = LEDS.positions
    uv = cam.project(X, R, C) + g.normal(0, 0.5, (len(X), 2))
    Xc = world_to_camera(X, R, C)
    ref = np.where(Xc[:, 2] > 1e-9, np.linalg.norm(cam.project_cam(Xc) - uv, axis=1), np.inf)
    err = cm.reprojection_errors(cam, X, uv, R, C)
    assert np.allclose(err, ref, rtol=1e-12, atol=1e-9)
    behind = C + np.array([0.0, 0.0, 5.0])            # every LED behind a camera above the ceiling
    assert np.isinf(cm.reprojection_errors(cam, X, uv, R, behind)).all()


def test_gathered_points_are_the_map_lookup():
    from solvers import _kernels
    ids = np.array([2, 9, 5, -1, 7, 100, 0])
    m = LedMap(np.array([5, 2, 9, 0]), np.arange(12.0).reshape(4, 3), np.ones(4), np.zeros(4))
    u, v = np.arange(7.0), -np.arange(7.0)
    X, uv, good = _kernels.gather(ids, u, v, m.row_of_id, m.positions)
    assert np.array_equal(X, m.lookup(ids), equal_nan=True) and np.array_equal(uv, np.column_stack([u, v]))
    assert not good
    X, uv, good = _kernels.gather(ids[[0, 1, 2, 6]], u[:4], v[:4], m.row_of_id, m.positions)
    assert good
    u[1] = np.nan
    assert not _kernels.gather(ids[[0, 1, 2, 6]], u[:4], v[:4], m.row_of_id, m.positions)[2]


def test_three_led_candidates_recover_roots_that_noise_removed_from_p3p():
    """On the danger cylinder (the vertical cylinder through the three LEDs) two P3P roots merge,
    and noise turns them complex: P3P alone then has no root near the truth.  The reprojection
    error still has a minimum there, which the candidates' LM finds."""
    cam = CAMERAS["paper"]
    X = np.array([[0.5, 0.5, 2.4], [1.5, 0.6, 2.4], [0.9, 1.5, 2.4]])
    a, b, c = X[:, :2]
    M = 2 * np.array([b - a, c - a])
    centre = np.linalg.solve(M, [b @ b - a @ a, c @ c - a @ a])
    r = np.linalg.norm(a - centre)
    g = np.random.default_rng(25)
    tol = cm.angle_tolerance(cam, 5.0)
    p3p_err, cand_err = [], []
    for _ in range(40):
        t = g.uniform(0, 2 * np.pi)
        C = np.array([*(centre + r * np.array([np.cos(t), np.sin(t)])), g.uniform(0.0, 1.2)])
        uv = cam.project(X, np.eye(3), C) + g.normal(0, 0.5, (3, 2))
        bear = cam.bearings(uv)
        best = lambda cands: min(np.linalg.norm(p - C) for p, _ in cands)  # noqa: E731
        p3p_err.append(best(cm.three_led_roots(bear, X)))
        cand_err.append(best(cm.three_led_candidates(bear, X, tol)))
    assert np.median(cand_err) < 0.5 * np.median(p3p_err), (np.median(cand_err), np.median(p3p_err))


def test_closed_form_eigenvalues_match_lapack():
    g = np.random.default_rng(23)
    for k in range(500):
        A = g.normal(size=(int(g.integers(2, 9)), 3)) * g.choice([1e-3, 1.0, 10.0], 3)
        if k % 3 == 0:
            A[:, 2] = 0.0                       # coplanar, as ceiling LEDs are
        c = A - A.mean(0)
        M = c.T @ c
        ref = np.linalg.eigvalsh(M)[::-1]
        assert np.abs(np.array(cm.sym3_eigenvalues(M)) - ref).max() <= 1e-8 * ref[0], k
    assert cm.sym3_eigenvalues(np.zeros((3, 3))) == (0.0, 0.0, 0.0)


def test_led_map_lookup_gives_nan_for_ids_not_on_it():
    m = LedMap(np.array([5, 2, 9]), np.arange(9.0).reshape(3, 3), np.ones(3), np.zeros(3))
    out = m.lookup(np.array([2, 9, 5, -1, 7, 100]))
    assert np.array_equal(out[:3], [[3, 4, 5], [6, 7, 8], [0, 1, 2]]) and np.isnan(out[3:]).all()
    assert np.isnan(LedMap(np.zeros(0, int), np.zeros((0, 3)), np.zeros(0), np.zeros(0)).lookup([1])).all()


# ------------------------------------------------------------------------------------- ICA
def test_ica_minimises_a_multimodal_function_and_its_empires_collapse():
    def rastrigin(P):
        return 10 * P.shape[1] + (P ** 2 - 10 * np.cos(2 * np.pi * P)).sum(1)

    box = np.array([[-5.12, 5.12]] * 3)
    found = 0
    for seed in range(5):
        r = ica_minimize(rastrigin, box, np.random.default_rng(seed), IcaParams(n_countries=200, max_decades=400))
        assert r.f < 2.0            # at worst the neighbouring basin of Rastrigin's 1000 local minima
        found += r.f < 1e-6 and np.abs(r.x).max() < 1e-4
    assert found >= 3
    r = ica_minimize(lambda P: (P ** 2).sum(1), box, np.random.default_rng(1),
                     IcaParams(n_countries=30, n_imperialists=3, max_decades=5000, revolution_rate=0.0))
    assert r.stop == "one empire" and r.empires_left == 1 and r.decades < 5000 and r.f < 0.05


# ----------------------------------------------------------------------------------- IMU
def test_imu_convention_round_trips_and_matches_phone_rotation():
    g = np.random.default_rng(12)
    for _ in range(200):
        R = phone_rotation(g.uniform(-np.pi, np.pi), np.radians(g.uniform(0, 85)), g.uniform(-np.pi, np.pi))
        grav, yaw = imu_from_rotation(R)
        assert np.allclose(grav, R.T @ [0, 0, -1]) and np.allclose(rotation_from_imu(grav, yaw), R, atol=1e-12)
    grav, yaw = imu_from_rotation(phone_rotation(0.7))
    assert np.allclose(grav, [0, 0, -1]) and np.isclose(yaw, 0.7)


def test_simulated_imu_is_seeded_and_has_the_scene_noise():
    scene = load_scene("paper-sim")
    pose = Pose(3, np.array([1.0, 1.0, 0.0]), phone_rotation(0.5, np.radians(10), 1.0))
    a, b = simulate_imu(scene, pose, 7), simulate_imu(scene, pose, "7")
    assert np.array_equal(a.gravity_c, b.gravity_c) and a.yaw_rad == b.yaw_rad
    g0, y0 = imu_from_rotation(pose.R_wc)
    tilt, dyaw = [], []
    for f in range(2000):
        s = simulate_imu(scene, pose, f)
        assert np.isclose(np.linalg.norm(s.gravity_c), 1.0)
        tilt.append(np.degrees(np.arccos(np.clip(s.gravity_c @ g0, -1, 1))))
        dyaw.append(np.degrees(np.angle(np.exp(1j * (s.yaw_rad - y0)))))
    # tilt error: 2-D Gaussian, RMS = sqrt(2) sigma; yaw: 1-D
    assert np.sqrt(np.mean(np.square(tilt))) == pytest.approx(np.sqrt(2) * scene.imu.tilt_sigma_deg, rel=0.1)
    assert np.std(dyaw) == pytest.approx(scene.imu.yaw_sigma_deg, rel=0.1)
    assert a.tilt_sigma_rad == pytest.approx(np.radians(scene.imu.tilt_sigma_deg))


# ------------------------------------------------------------------------------ plug-in API
def test_available_solvers_lists_the_builtins_with_descriptions_and_inputs():
    av = available_solvers()
    assert list(av)[: len(BUILTINS)] == ALL
    for name in ALL:
        info = av[name]
        assert info.builtin and info.inputs in INPUTS and info.description and "\n" not in info.description
        s = make_solver(name)
        assert s.name == name and s.inputs == info.inputs


def test_entry_points_and_files_load(tmp_path, monkeypatch):
    from importlib import metadata

    from benchmark.solve import registry

    ep = metadata.EntryPoint(name="my_pnp", value="solvers.pnp:PnpSqpnp", group=registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry.metadata, "entry_points", lambda group=None: [ep] if group else {})
    av = registry.available_solvers()
    assert av["my_pnp"].origin.startswith("entry point") and av["my_pnp"].inputs == "bearings"
    assert make_solver("my_pnp").solve is not None
    f = tmp_path / "mine.py"
    f.write_text(textwrap.dedent('''
        import numpy as np
        from benchmark.core.records import Estimate
        class Centre:
            name = "centre"
            description = "the LEDs' centroid, on the floor"
            inputs = "bearings"
            def __init__(self, z=0.0):
                self.z = z
            def solve(self, obs):
                p = obs.leds.positions.mean(0)
                return Estimate(np.array([p[0], p[1], self.z]))
    '''))
    cls = load_solver(f"{f}:Centre")
    s = make_solver(f"{f}:Centre", z=0.5)
    assert isinstance(s, cls) and s.z == 0.5 and s._occbench_spec[0] == f"{f.resolve()}:Centre"
    with pytest.raises(SolverError, match="bad parameters"):
        make_solver(f"{f}:Centre", nope=1)
    with pytest.raises(SolverError, match="no Missing"):
        load_solver(f"{f}:Missing")


def test_ippe_takes_a_surveyed_ceiling_that_is_planar_only_to_its_survey():
    """A map surveyed to 3 mm in z is not exactly planar: IPPE solves on its best plane and the LM
    refinement on the real points gives the exact pose back; two ceiling heights are refused."""
    cam = CAMERAS["paper"]
    pos = LEDS.positions.copy()
    pos[:, 2] += np.random.default_rng(31).normal(0, 0.003, len(pos))
    C, R = np.array([1.0, 1.2, 0.0]), phone_rotation(0.2, 0.1, 0.3)
    for dz, ok in ((0.0, True), (0.3, False)):                  # as surveyed; a soffit 0.3 m up
        p = pos.copy()
        p[:3, 2] += dz
        leds = LedMap(LEDS.ids, p, LEDS.radius_m, LEDS.frequency_hz, LEDS.luminous_flux_lm)
        e = make_solver("pnp_ippe").solve(observe(cam, C, R, LEDS.ids[:6], leds=leds))
        if ok:
            assert e.ok and np.linalg.norm(e.position_m - C) < 1e-6, e.info
        else:
            assert not e.ok and "coplanar" in e.info["reason"], e.info


def test_every_builtin_numeric_option_declares_its_range():
    from benchmark.solve.registry import available_solvers, option_table
    for name, info in available_solvers().items():
        if not info.builtin:
            continue
        for opt, typ, default, span in option_table(info.factory):
            if typ in ("int", "float"):
                assert span, f"{name}: option {opt} ({typ}) declares no range in OPTION_RANGES"
            if span and default is not None:   # every default lies inside its own range
                lo, hi = info.factory.OPTION_RANGES[opt]
                assert (lo is None or default >= lo) and (hi is None or default <= hi), (name, opt)


@pytest.mark.parametrize("spec", ["va_ica:n_countries=-10", "va_ica:revolution_rate=1.5",
                                  "p3p_lambdatwist:success_prob=2", "pnp_sqpnp:max_iter=-1"])
def test_an_option_outside_its_range_is_refused_before_any_work(spec):
    from benchmark.core.exceptions import SolverError
    from benchmark.solve.registry import make_solver
    key = spec.split(":")[1].split("=")[0]
    with pytest.raises(SolverError, match=rf"option {key}=.* is outside its range \["):
        make_solver(spec)
    with pytest.raises(SolverError, match="outside its range"):    # the same from Python
        make_solver(spec.split(":")[0], **{key: -10**6})


def test_solvers_options_lists_types_defaults_and_ranges(capsys):
    from benchmark.run.cli import main
    assert main(["solvers", "--options"]) == 0
    out = capsys.readouterr().out
    assert "n_countries" in out and "[2, 100000]" in out and "success_prob" in out
