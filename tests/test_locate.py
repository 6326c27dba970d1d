"""`occbench locate` on photos of a known pose drawn without the renderer
(:func:`phone_photos.pose_photo`: Luxapose-style bulbs, stripes, ISP, JPEG): the position within
3σ of the truth, σ against the spread over noise draws, the same pose as OpenCV's own solve of
the same detections, ``--json``, and each bad input a one-line exit 2."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from benchmark.core.camera import Camera
from benchmark.detect import DetectInputs
from benchmark.core.frames import LedMap, imu_from_rotation, phone_rotation
from benchmark.run.locate import locate, ypr_deg

from phone_photos import pose_photo

CAM = Camera(K=np.array([[1000.0, 0, 639.5], [0, 1000.0, 479.5], [0, 0, 1]]),
             dist=np.array([-0.05, 0.01, 0.0, 0.0, 0.0]), width=1280, height=960, row_time_s=4e-5)
POS = np.array([[-0.6, -0.45, 2.8], [0.6, -0.45, 2.8], [0.6, 0.45, 2.8], [-0.6, 0.45, 2.8],
                [0.0, 0.0, 2.8], [0.3, -0.1, 2.8]])
FREQ = [2000.0, 2500.0, 3000.0, 3500.0, 4000.0, 4500.0]
R_TRUE = phone_rotation(np.radians(20), np.radians(5), np.radians(30))
C_TRUE = np.array([0.2, -0.1, 1.0])


def led_map(pos=POS) -> LedMap:
    n = len(pos)
    return LedMap(ids=np.arange(n), positions=np.asarray(pos, float), radius_m=np.full(n, 0.05),
                  frequency_hz=np.asarray(FREQ[:n]))


def photo(**kw):
    return pose_photo(CAM, R_TRUE, C_TRUE, POS, FREQ, 7, **kw)


def angle_deg(Ra, Rb) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def test_locate_recovers_the_pose_within_its_sigma():
    loc = locate(DetectInputs(photo().image, CAM, led_map()))
    assert sorted(u.led_id for u in loc.leds_used) == list(range(6))
    err = loc.position_m - C_TRUE
    assert np.all(np.abs(err) < 3 * loc.sigma_m), (err, loc.sigma_m)
    # the bound is a fraction of a millimetre here, not a number that could hide anything
    assert 1e-5 < loc.sigma_m.max() < 1e-3, loc.sigma_m
    assert angle_deg(loc.R_wc, R_TRUE) < 0.05
    assert max(u.residual_px for u in loc.leds_used) < 0.1
    # yaw/pitch/roll reproduce the rotation they describe
    yaw, pitch, roll = np.radians(loc.ypr_deg)
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    Ry = np.array([[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    assert np.allclose(Rz @ Ry @ Rx, loc.R_wc, atol=1e-12)
    assert np.allclose(ypr_deg(np.eye(3)), 0)


def test_sigma_agrees_with_the_spread_over_noise_draws():
    """Sixteen photos that differ by their noise only (enough of it that it, not the detector's
    few-hundredths-of-a-pixel systematics, sets the error): the reported bound (its RMS over the
    draws) against the positions' spread, 3-D, within 30 % (measured: 0.5 %).  Each draw's σ
    comes from 2 · 6 − 6 = 6 degrees of freedom, so it is itself ±30 % from draw to draw: the
    errors in its units are Student-like, their median near 0.9 and one in 16 beyond 3."""
    pos, cov, ratio = [], [], []
    for k in range(16):
        loc = locate(DetectInputs(photo(noise=0.03, noise_seed=k).image, CAM, led_map()))
        assert len(loc.leds_used) == 6
        pos.append(loc.position_m)
        cov.append(loc.cov_m2)
        ratio.append(np.linalg.norm(loc.position_m - C_TRUE) / np.sqrt(np.trace(loc.cov_m2)))
    spread = np.sqrt(np.trace(np.cov(np.array(pos).T)))
    bound = np.sqrt(np.trace(np.mean(cov, axis=0)))
    assert abs(bound / spread - 1) < 0.3, (bound, spread)
    assert np.median(ratio) < 1.5 and np.sum(np.array(ratio) > 3) <= 1, np.round(ratio, 2)


def test_the_position_is_opencvs_own_solve_of_the_same_detections():
    """A noise-free photo: OpenCV's SQPnP on the centroids undistorted by OpenCV, refined by its
    LM in pixels through the same lens, gives the same camera centre to 1e-6 m."""
    loc = locate(DetectInputs(photo(noise=0.0).image, CAM, led_map()))
    uv = np.array([[u.u_px, u.v_px] for u in loc.leds_used])
    X = led_map().lookup([u.led_id for u in loc.leds_used])
    xn = cv2.undistortPoints(uv.reshape(-1, 1, 2), CAM.K, CAM.dist5,
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
    ok, rvec, tvec = cv2.solvePnP(X, xn, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
    assert ok
    rvec, tvec = cv2.solvePnPRefineLM(X, uv, CAM.K, CAM.dist5, rvec, tvec,
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-15))
    R_cw = cv2.Rodrigues(rvec)[0]
    C_cv = -R_cw.T @ tvec.ravel()
    assert np.linalg.norm(loc.position_m - C_cv) < 1e-6, loc.position_m - C_cv
    assert np.linalg.norm(loc.position_m - C_TRUE) < 3e-4


# ---------------------------------------------------------------------------------- the CLI
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("locate")
    ph = photo()
    (d / "photo.jpg").write_bytes(ph.jpeg)
    (d / "camera.json").write_text(json.dumps({"K": CAM.K.tolist(), "distortion": CAM.dist5.tolist(),
                                               "resolution_px": [CAM.width, CAM.height],
                                               "row_time_s": CAM.row_time_s}))
    write_leds(d / "leds.csv", POS)
    return d


def write_leds(path, pos, ids=None):
    ids = range(len(pos)) if ids is None else ids
    pd.DataFrame({"led_id": list(ids), "x_m": pos[:, 0], "y_m": pos[:, 1], "z_m": pos[:, 2],
                  "radius_m": 0.05, "frequency_hz": [FREQ[i] for i in ids]}).to_csv(path, index=False)


def run(files, *extra, photo_name="photo.jpg", leds="leds.csv"):
    from benchmark.run.cli import main

    return main(["locate", str(files / photo_name), "--camera", str(files / "camera.json"),
                 "--leds", str(files / leds), *extra])


def one_error_line(capsys) -> str:
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("occbench: error: "), cap.err
    return lines[0]


def test_cli_prints_the_pose_and_json(files, capsys):
    assert run(files) == 0
    out = capsys.readouterr().out
    assert "position (m)" in out and "1 sigma (m)" in out and "yaw/pitch/roll" in out
    assert run(files, "--json") == 0
    d = json.loads(capsys.readouterr().out)
    assert d["ok"] is True and d["solver"] == "p3p_lambdatwist"
    assert set(d) >= {"position_m", "quaternion_wxyz", "ypr_deg", "sigma_m", "leds_used"}
    err = np.array(d["position_m"]) - C_TRUE
    assert np.all(np.abs(err) < 3 * np.array(d["sigma_m"]) + 1e-6), (err, d["sigma_m"])
    assert [sorted(r) for r in d["leds_used"]][0] == ["led_id", "residual_px", "u_px", "v_px"]
    q = np.array(d["quaternion_wxyz"])
    assert abs(np.linalg.norm(q) - 1) < 1e-6


def test_cli_imu_solver(files, capsys):
    """aoa_imu takes the rotation from --imu (here the exact one): the position comes out as the
    camera-only solve's, within its bound."""
    g, yaw = imu_from_rotation(R_TRUE)
    imu = ",".join(f"{x:.12g}" for x in (*g, np.degrees(yaw)))
    assert run(files, "--solver", "aoa_imu", "--imu", imu, "--json") == 0
    d = json.loads(capsys.readouterr().out)
    assert d["solver"] == "aoa_imu"
    assert np.all(np.abs(np.array(d["position_m"]) - C_TRUE) < 3 * np.array(d["sigma_m"]) + 1e-6)
    # and without a yaw it is refused before any work
    assert run(files, "--solver", "aoa_imu", "--imu", "0,0,-1") == 2
    assert "yaw" in one_error_line(capsys)


def test_too_few_leds_identified(files, capsys):
    write_leds(files / "two.csv", POS[:2])
    assert run(files, leds="two.csv") == 2
    line = one_error_line(capsys)
    assert "2 LED(s) identified (6 blob(s) found, 4 without an id)" in line
    assert "needs at least 3" in line


def test_mirrored_map_is_named(files, capsys):
    """The map with x negated (a left-handed frame): only a camera above the ceiling explains the
    photo, and the error says so."""
    write_leds(files / "mirrored.csv", POS * np.array([-1.0, 1.0, 1.0]))
    assert run(files, "--json", leds="mirrored.csv") == 2
    cap = capsys.readouterr()
    assert json.loads(cap.out) == {"ok": False, "status": "error",
                                   "error": cap.err.strip()[len("occbench: error: "):]}
    assert "above the LEDs" in cap.err and "mirrored" in cap.err and len(cap.err.strip().splitlines()) == 1


def test_mirrored_map_of_lights_at_several_heights():
    """LEDs at several heights: no pose at all explains the photo with the mirrored map, and the
    map mirrored back (x negated) fits it; the error says so."""
    from benchmark.core.exceptions import DetectError

    pos = POS.copy()
    pos[:, 2] = [2.6, 3.0, 2.7, 2.95, 2.8, 2.65]
    img = pose_photo(CAM, R_TRUE, C_TRUE, pos, FREQ, 8).image
    assert np.linalg.norm(locate(DetectInputs(img, CAM, led_map(pos))).position_m - C_TRUE) < 1e-3
    with pytest.raises(DetectError, match=r"map looks mirrored: with x_m \(or y_m\) negated"):
        locate(DetectInputs(img, CAM, led_map(pos * np.array([1.0, -1.0, 1.0]))))


def test_photo_that_does_not_fit_the_calibration(files, capsys):
    img = cv2.imdecode(np.frombuffer((files / "photo.jpg").read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    cv2.imwrite(str(files / "cropped.jpg"), img[:700, :1000])
    assert run(files, photo_name="cropped.jpg") == 2
    line = one_error_line(capsys)
    assert "1000x700" in line and "1280x960" in line
    cv2.imwrite(str(files / "turned.jpg"), np.ascontiguousarray(np.rot90(img)))
    assert run(files, photo_name="turned.jpg") == 2
    assert "turned" in one_error_line(capsys)


def test_bad_imu_option(files, capsys):
    assert run(files, "--imu", "1,2") == 2
    assert "--imu" in one_error_line(capsys)


# ----------------------------------------------------------------- the plausibility gate
def write_camera(path, row_time_s):
    path.write_text(json.dumps({"K": CAM.K.tolist(), "distortion": CAM.dist5.tolist(),
                                "resolution_px": [CAM.width, CAM.height], "row_time_s": row_time_s}))


@pytest.mark.parametrize("factor", [0.8, 1.25, 1.5])
def test_a_wrong_line_time_never_gives_a_confident_wrong_fix(files, capsys, factor):
    """A camera.json whose row_time_s is off scales every decoded frequency: the ids come out
    wrong or not at all. Either locate refuses (exit 2, one line) or it is right to 5 cm."""
    write_camera(files / f"camera_{factor}.json", CAM.row_time_s * factor)
    from benchmark.run.cli import main
    code = main(["locate", str(files / "photo.jpg"), "--camera", str(files / f"camera_{factor}.json"),
                 "--leds", str(files / "leds.csv"), "--json"])
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    if code == 0:
        assert np.linalg.norm(np.array(doc["position_m"]) - C_TRUE) < 0.05, doc
    else:
        assert code == 2 and doc["ok"] is False and doc["status"] in ("refused", "error"), doc
        assert len(cap.err.strip().splitlines()) == 1, cap.err


def test_an_imu_gravity_far_from_the_fix_is_refused(files, capsys):
    g_true, _ = imu_from_rotation(R_TRUE)
    axis = np.cross(g_true, [1.0, 0.0, 0.0])
    axis /= np.linalg.norm(axis)
    a = np.radians(77)                      # Rodrigues: g turned 77 degrees about an axis ⟂ to it
    g = g_true * np.cos(a) + np.cross(axis, g_true) * np.sin(a)
    assert run(files, "--json", "--imu", ",".join(f"{x:.6f}" for x in g)) == 2
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert doc["status"] == "refused" and doc["test"] == "gravity", doc
    assert "77.0 deg from the IMU's" in doc["error"] and len(cap.err.strip().splitlines()) == 1
    assert run(files, "--imu", ",".join(f"{x:.6f}" for x in g_true)) == 0     # the true one passes


def test_position_test_refuses_a_camera_on_the_led_plane():
    from benchmark.run.plausibility import position_test
    X = led_map().positions
    assert position_test(CAM, R_TRUE, C_TRUE, X) is None
    on_plane = np.array([0.2, -0.1, 2.75])
    r = position_test(CAM, R_TRUE, on_plane, X)
    assert r.test == "position" and "0.050 m below" in r.reason
    assert position_test(CAM, R_TRUE, np.array([0.2, -0.1, 2.0]), X, margin_m=1.0).test == "position"
    behind = phone_rotation(0.0, np.radians(180), 0.0)          # looking down at the floor
    assert "outside the camera's view" in position_test(CAM, behind, C_TRUE, X).reason


def test_residual_test_is_a_chi_square_test_at_its_level():
    """A good fix's residuals (Rayleigh-distributed norms at σ per coordinate) pass at the test's
    rate; ones 3 times too large do not."""
    from scipy.stats import chi2
    from benchmark.run.plausibility import RESIDUAL_P, residual_test
    g = np.random.default_rng(3)
    n, sigma = 6, 0.3
    sig = np.full(n, sigma)
    refused = sum(residual_test(np.hypot(*g.normal(0, sigma, (2, n))), sig) is not None
                  for _ in range(4000))
    # with the pose fitted the residual has 2n - 6 dof, here 2n: the test refuses a little more
    # often than its level, at most P(chi2_{2n} > chi2_{2n-6}^-1(1 - p))
    bound = chi2.sf(chi2.isf(RESIDUAL_P, 2 * n - 6), 2 * n)
    assert refused / 4000 <= bound + 4 * np.sqrt(bound / 4000), (refused, bound)
    big = residual_test(np.hypot(*g.normal(0, 3 * sigma, (2, n))), sig)
    assert big is not None and big.test == "residual" and "over 6 degrees of freedom" in big.reason
    assert residual_test(np.full(3, 100.0), np.full(3, 0.1)) is None      # 3 LEDs: no dof


def test_centroid_sigmas_add_the_model_term_in_quadrature():
    from benchmark.run.plausibility import SHAPE_FRACTION, centroid_sigmas
    s = centroid_sigmas(np.array([0.03, np.nan]), np.array([4.0, 10.0]))
    np.testing.assert_allclose(s, [np.hypot(0.03, SHAPE_FRACTION * 4.0), SHAPE_FRACTION * 10.0])
    np.testing.assert_allclose(centroid_sigmas(np.array([0.03]), np.array([4.0]), 0.7), [0.7])


def test_a_map_whose_leds_moved_is_refused_by_the_residuals(files, capsys):
    """Every LED about 4 mm off where the map says (a wrong survey), solved by a PnP that fits every LED
    it is given, with the detector's accuracy stated (0.3 px): the residuals (a few px) contradict
    it, and the fix is refused rather than printed with a σ of micrometres."""
    g = np.random.default_rng(11)
    moved = POS + np.c_[g.normal(0, 0.004, (len(POS), 2)), np.zeros(len(POS))]
    write_leds(files / "moved.csv", moved)
    args = ("--json", "--solver", "pnp_sqpnp", "--centroid-sigma", "0.3")
    assert run(files, *args, leds="moved.csv") == 2
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "refused" and doc["test"] == "residual", doc
    assert run(files, *args) == 0                   # the true map passes the same test
