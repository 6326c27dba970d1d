"""The real world's errors: the scene's ``errors:`` section (strict, off unless named, absent from a
clean scene's dump) and its seeded draws (reproducible, with the stated sigma: Monte Carlo checks
whose tolerances follow from the sample size)."""
import json
import math

import numpy as np
import pytest

from benchmark.world import errors as em
from benchmark.core.camera import Camera
from benchmark.world.geometry import led_map
from benchmark.core.exceptions import SceneError
from benchmark.scene import load_scene, scene_from_dict
from scene_edits import base

N = 4000      # Monte Carlo draws per check

FULL = {"calibration": {"focal_rel_sigma": 0.005, "principal_point_sigma_px": 5.0,
                        "distortion_sigma": [0.01, 0.005, 0.0005, 0.0005, 0.0]},
        "led_survey": {"sigma_xy_m": 0.003, "sigma_z_m": 0.005},
        "led_tilt": {"sigma_deg": 1.0},
        "placement": {"sigma_xy_m": 0.005, "sigma_z_m": 0.002},
        "motion": {"speed_m_s": 1.0, "angular_rate_deg_s": 30.0}}
IMU = {"gravity_bias_sigma_deg": 0.3, "yaw_bias_sigma_deg": 5.0,
       "magnetic_disturbance": {"sigma_deg": 10.0, "correlation_m": 1.5}}


def scene(errors=FULL, imu=IMU, **top):
    d = base()
    if errors is not None:
        d["errors"] = errors
    d["imu"] = {**d["imu"], **(imu or {})}
    return scene_from_dict({**d, **top}, "errors.yaml")


def reseeded(s, seeds):
    return [s.model_copy(update={"seed": int(k)}) for k in seeds]


def assert_sigma(x, sigma, what):
    """The sample's mean is 0 and its standard deviation sigma, each within 4 standard errors
    (sigma / sqrt(n) for the mean, about sigma / sqrt(2 (n - 1)) for the deviation of a normal)."""
    x = np.asarray(x, dtype=float).ravel()
    n = len(x)
    assert abs(x.mean()) < 4 * sigma / math.sqrt(n), (what, x.mean())
    assert abs(x.std(ddof=1) / sigma - 1) < 4 / math.sqrt(2 * (n - 1)), (what, x.std(ddof=1), sigma)


# ------------------------------------------------------------------------------------------ schema
CLEAN_KEYS = {"schema", "name", "seed", "room", "leds", "camera", "poses", "imu", "render"}


@pytest.mark.parametrize("name", ["ci-small", "paper-sim", "paper-exp", "random-offices"])
def test_a_scene_without_errors_dumps_exactly_as_before(name):
    s = load_scene(f"scenes/{name}.yaml")
    for d in (s.to_dict(), s.model_dump(), json.loads(s.model_dump_json())):     # (schema_: no alias)
        assert {k.rstrip("_") for k in d} == CLEAN_KEYS
        assert set(d["imu"]) == {"tilt_sigma_deg", "yaw_sigma_deg"}
    assert s.errors is None and s.imu.magnetic_disturbance is None


def test_an_errors_section_round_trips_holding_only_what_is_named():
    s = scene()
    d = s.to_dict()
    assert d["errors"] == FULL
    assert d["imu"] == {"tilt_sigma_deg": 0.5, "yaw_sigma_deg": 3.0, **IMU}
    assert scene_from_dict(d) == s
    one = scene(errors={"led_tilt": {"sigma_deg": 2.0}}, imu=None)
    assert one.to_dict()["errors"] == {"led_tilt": {"sigma_deg": 2.0}} and set(one.to_dict()["imu"]) == {
        "tilt_sigma_deg", "yaw_sigma_deg"}
    assert scene(errors={"calibration": {"focal_rel_sigma": 0.01}}).errors.calibration.distortion_sigma == (0,) * 5


BAD = [
    ({"calibration": {"focal_rel_sigma": -0.01}}, None, "errors.calibration.focal_rel_sigma", "greater than"),
    ({"calibration": {"distortion_sigma": [0.01, 0.005]}}, None, "errors.calibration.distortion_sigma", "5 values"),
    ({"calibration": {"distortion_sigma": [0.0] * 6}}, None, "errors.calibration.distortion_sigma", "got 6"),
    ({"calibration": {"distortion_sigma": [0, -1e-3, 0, 0, 0]}}, None, "errors.calibration.distortion_sigma.1", "greater"),
    ({"led_survey": {"sigma_xy_m": -0.003}}, None, "errors.led_survey.sigma_xy_m", "greater than"),
    ({"led_survey": {"sigma_x_m": 0.003}}, None, "errors.led_survey.sigma_x_m", "unknown key"),
    ({"led_tilt": {}}, None, "errors.led_tilt.sigma_deg", "missing"),
    ({"led_tilt": {"sigma_deg": float("inf")}}, None, "errors.led_tilt.sigma_deg", "finite"),
    ({"placment": {"sigma_xy_m": 0.005}}, None, "errors.placment", "unknown key"),
    ({"motion": {"speed_m_s": "fast"}}, None, "errors.motion.speed_m_s", "number"),
    ({"motion": {"angular_rate_deg_s": -30}}, None, "errors.motion.angular_rate_deg_s", "greater"),
    (None, {"yaw_bias_sigma_deg": -5}, "imu.yaw_bias_sigma_deg", "greater"),
    (None, {"magnetic_disturbance": {"correlation_m": 1.0}}, "imu.magnetic_disturbance.sigma_deg", "missing"),
    (None, {"magnetic_disturbance": {"sigma_deg": 10, "correlation_m": 0}}, "imu.magnetic_disturbance.correlation_m", "greater"),
    (None, {"compass_bias_deg": 5}, "imu.compass_bias_deg", "unknown key"),
]


@pytest.mark.parametrize("errors,imu,key,reason", BAD, ids=[b[2] + ":" + b[3] for b in BAD])
def test_bad_errors_are_refused_naming_the_key(errors, imu, key, reason):
    with pytest.raises(SceneError) as e:
        scene(errors=errors, imu=imu)
    msg = str(e.value)
    assert msg.startswith(f"errors.yaml: {key}: ") and reason in msg and "\n" not in msg, msg


# ------------------------------------------------------------------------------------------- draws
def test_no_source_named_draws_nothing():
    s = load_scene("scenes/ci-small.yaml")
    cam = Camera.from_spec(s.camera)
    assert em.calibrated_camera(s, cam) is cam
    leds = led_map(s)
    np.testing.assert_array_equal(em.surveyed_leds(s, leds).positions, leds.positions)
    np.testing.assert_array_equal(em.led_normals(s, leds.ids), np.tile([0.0, 0.0, -1.0], (len(leds), 1)))
    np.testing.assert_array_equal(em.placement_offsets(s, range(5)), np.zeros((5, 3)))
    b = em.imu_bias(s)
    assert b.yaw_rad == 0.0 and not b.gravity_c.any()
    assert not em.magnetic_yaw_error(s, np.ones((3, 2))).any()


def test_draws_are_reproducible_and_each_item_its_own_stream():
    s, t = scene(), scene(seed=8)
    cam = Camera.from_spec(s.camera)
    a = em.calibrated_camera(s, cam)
    np.testing.assert_array_equal(a.K, em.calibrated_camera(scene(), cam).K)
    assert not np.array_equal(a.K, em.calibrated_camera(t, cam).K)
    assert not np.array_equal(a.K, em.calibrated_camera(s, cam, phone=1).K)
    for f in (em.survey_offsets, em.led_normals, em.placement_offsets):
        many = f(s, range(50))
        np.testing.assert_array_equal(f(s, [3, 7]), many[[3, 7]])        # LED 3 is LED 3 in any map
        assert not np.allclose(many, f(t, range(50)))
    assert not np.allclose(em.survey_offsets(s, range(20)), em.placement_offsets(s, range(20)))
    xy = np.array([[0.3, 0.4], [1.2, 0.9]])
    np.testing.assert_array_equal(em.magnetic_yaw_error(s, xy), em.magnetic_yaw_error(scene(), xy))


def test_calibration_draws_have_the_stated_sigma():
    s = scene()
    cam = Camera.from_spec(s.camera)
    cal = s.errors.calibration
    told = [em.calibrated_camera(r, cam) for r in reseeded(s, range(N))]
    focal = np.array([c.K[0, 0] / cam.K[0, 0] - 1 for c in told])
    np.testing.assert_allclose([c.K[1, 1] / cam.K[1, 1] - 1 for c in told], focal, rtol=1e-12)
    assert_sigma(focal, cal.focal_rel_sigma, "focal")
    pp = np.array([c.K[:2, 2] - cam.K[:2, 2] for c in told])
    assert_sigma(pp[:, 0], cal.principal_point_sigma_px, "cx")
    assert_sigma(pp[:, 1], cal.principal_point_sigma_px, "cy")
    assert abs(np.corrcoef(pp.T)[0, 1]) < 4 / math.sqrt(N)
    dd = np.array([c.dist5 - cam.dist5 for c in told])
    for i, sig in enumerate(cal.distortion_sigma):
        if sig:
            assert_sigma(dd[:, i], sig, f"distortion {i}")
        else:
            assert not dd[:, i].any()
    # half the image: the same draw, in half-size pixels
    half = Camera.from_spec(s.camera, 0.5)
    np.testing.assert_allclose(em.calibrated_camera(s, half).K[:2, 2] - half.K[:2, 2], 0.5 * pp[s.seed], rtol=1e-12)


def test_led_survey_and_tilt_draws_have_the_stated_sigma():
    s = scene()
    off = em.survey_offsets(s, range(N))
    assert_sigma(off[:, 0], s.errors.led_survey.sigma_xy_m, "x")
    assert_sigma(off[:, 1], s.errors.led_survey.sigma_xy_m, "y")
    assert_sigma(off[:, 2], s.errors.led_survey.sigma_z_m, "z")
    leds = led_map(s)
    np.testing.assert_allclose(em.surveyed_leds(s, leds).positions - leds.positions, off[leds.ids], atol=1e-15)
    n = em.led_normals(s, range(N))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    # n = R(a, b, 0) (0, 0, -1) = (-b, a, 0) sin(th) / th - (0, 0, cos th), th = |(a, b)|
    th = np.arccos(-n[:, 2])
    a, b = n[:, 1] * th / np.sin(th), -n[:, 0] * th / np.sin(th)
    sig = math.radians(s.errors.led_tilt.sigma_deg)
    assert_sigma(a, sig, "tilt a")
    assert_sigma(b, sig, "tilt b")


def test_placement_draws_have_the_stated_sigma():
    s = scene()
    off = em.placement_offsets(s, range(N))
    assert_sigma(off[:, :2], s.errors.placement.sigma_xy_m, "xy")
    assert_sigma(off[:, 2], s.errors.placement.sigma_z_m, "z")


def test_imu_bias_and_magnetic_disturbance_have_the_stated_sigma():
    s = scene()
    biases = [em.imu_bias(r) for r in reseeded(s, range(N))]
    g = np.array([b.gravity_c for b in biases])
    assert_sigma(np.arctan(g), math.radians(s.imu.gravity_bias_sigma_deg), "gravity bias")
    assert_sigma([b.yaw_rad for b in biases], math.radians(s.imu.yaw_bias_sigma_deg), "yaw bias")
    md = s.imu.magnetic_disturbance
    p = np.array([[0.7, 1.1], [0.7 + md.correlation_m, 1.1]])      # two points a correlation length apart
    e = np.array([em.magnetic_yaw_error(r, p) for r in reseeded(s, range(N))])
    assert_sigma(e[:, 0], math.radians(md.sigma_deg), "magnetic")
    rho = np.corrcoef(e.T)[0, 1]                                 # exp(-1/2); SE (1 - rho²) / sqrt(N)
    assert abs(rho - math.exp(-0.5)) < 4 * (1 - math.exp(-1)) / math.sqrt(N), rho
