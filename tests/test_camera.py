"""The camera model against OpenCV, and its inverse and Jacobians against numbers."""
import cv2
import numpy as np
import pytest

from benchmark.core.camera import Camera, world_to_camera
from benchmark.core.frames import phone_rotation, rotvec_to_matrix
from benchmark.scene import load_scene


def random_camera(g, strong=False):
    f = g.uniform(300, 1500)
    K = np.array([[f, 0, g.uniform(300, 340)], [0, f * g.uniform(0.9, 1.1), g.uniform(220, 260)], [0, 0, 1]])
    s = 1.0 if strong else 0.3
    dist = np.array([g.uniform(-0.3, 0.1) * s, g.uniform(-0.05, 0.1) * s, g.uniform(-2e-3, 2e-3),
                     g.uniform(-2e-3, 2e-3), g.uniform(-0.02, 0.02) * s])
    return Camera(K, dist, 640, 480)


@pytest.mark.parametrize("trial", range(20))
def test_project_equals_cv2_projectPoints(trial):
    g = np.random.default_rng(trial)
    cam = random_camera(g)
    R_wc = rotvec_to_matrix(g.normal(0, 0.4, 3))
    C = g.uniform(-1, 1, 3)
    Xc = np.column_stack([g.uniform(-0.5, 0.5, (50, 2)), g.uniform(1, 3, 50)])
    Xw = Xc @ R_wc.T + C
    R_cw = R_wc.T
    rvec, _ = cv2.Rodrigues(R_cw)
    tvec = -R_cw @ C
    ref, _ = cv2.projectPoints(Xw, rvec, tvec, cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(Xw, R_wc, C), ref[:, 0], atol=1e-6, rtol=0)


def test_undistort_inverts_distort_and_matches_bearings():
    g = np.random.default_rng(1)
    for _ in range(5):
        cam = random_camera(g, strong=True)
        Xc = np.column_stack([g.uniform(-0.35, 0.35, (200, 2)), np.ones(200)])
        uv = cam.project_cam(Xc)
        np.testing.assert_allclose(cam.undistort_normalized(uv), Xc[:, :2], atol=1e-12)
        b = cam.bearings(uv)
        np.testing.assert_allclose(b, Xc / np.linalg.norm(Xc, axis=1, keepdims=True), atol=1e-12)


def test_pose_jacobian_matches_finite_differences():
    g = np.random.default_rng(2)
    cam = random_camera(g)
    R = rotvec_to_matrix([0.1, -0.2, 0.3])
    C = np.array([0.5, 0.4, 0.1])
    Xw = np.column_stack([g.uniform(0, 1, (6, 2)), np.full(6, 2.0)])
    J = cam.pose_jacobian(Xw, R, C)
    h = 1e-7
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        Rp, Cp = R @ rotvec_to_matrix(d[:3]), C + d[3:]
        Rm, Cm = R @ rotvec_to_matrix(-d[:3]), C - d[3:]
        num = (cam.project(Xw, Rp, Cp) - cam.project(Xw, Rm, Cm)) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], num, atol=1e-3, rtol=1e-6)


def test_scaled_intrinsics_keep_pixel_edges():
    scene = load_scene("scenes/paper-sim.yaml")
    full = Camera.from_spec(scene.camera, 1.0)
    quarter = Camera.from_spec(scene.camera, 0.25)
    assert (full.fx, full.fy) == (500.0, 1000.0)          # the study's table, literally
    assert (full.cx, full.cy) == (1548.0, 2064.0)
    assert (quarter.width, quarter.height) == (774, 1032)
    # the same ray lands on the same physical point of the sensor: u' = (u + 0.5) s - 0.5
    Xc = np.array([[0.3, -0.2, 1.0], [-0.5, 0.4, 1.0]])
    np.testing.assert_allclose(quarter.project_cam(Xc), (full.project_cam(Xc) + 0.5) * 0.25 - 0.5, atol=1e-9)


def test_phone_flat_looking_up_is_identity():
    np.testing.assert_allclose(phone_rotation(0.0), np.eye(3), atol=1e-15)
    # a point straight overhead projects to the principal point
    cam = Camera(np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]]), np.zeros(5), 640, 480)
    uv = cam.project(np.array([[1.0, 1.0, 2.0]]), np.eye(3), np.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(uv, [[320, 240]])
    # world +x is image +u, world +y is image +v (OpenCV's y down)
    uv2 = cam.project(np.array([[1.5, 1.2, 2.0]]), np.eye(3), np.array([1.0, 1.0, 0.0]))
    assert uv2[0, 0] > 320 and uv2[0, 1] > 240
    assert world_to_camera(np.array([[0, 0, 1.0]]), np.eye(3), np.zeros(3))[0, 2] == 1.0


def test_a_turned_and_scaled_photo_gets_one_note_and_the_resized_turned_camera(capsys):
    """camera_for_image: a photo both turned and halved projects like the turned camera resized
    (pixel edges scale), and says so in one note."""
    from benchmark.detect import camera_for_image

    cam = Camera(np.array([[900.0, 0, 640.3], [0, 910.0, 359.1], [0, 0, 1]]),
                 np.array([0.05, -0.1, 0.002, -0.001, 0.02]), 1280, 720, row_time_s=1e-5)
    c = camera_for_image(cam, 360, 640, "photo.jpg")
    err = capsys.readouterr().err
    assert err.count("note:") == 1 and "turned by 90 degrees and scaled by 0.5" in err
    assert (c.width, c.height) == (360, 640) and c.row_time_s == pytest.approx(2e-5)
    # a point seen by the turned camera at full size lands at (u + 0.5) / 2 - 0.5 in the photo
    g = np.random.default_rng(3)
    Xc = np.column_stack([g.uniform(-0.3, 0.3, (20, 2)), np.ones(20)])
    full = camera_for_image(cam, 720, 1280, "photo.jpg")
    assert np.allclose(c.project_cam(Xc), (full.project_cam(Xc) + 0.5) / 2 - 0.5, atol=1e-9)
    # the turned camera sees (x, y) where the original sees (y, x)
    assert np.allclose(full.project_cam(Xc)[:, ::-1], cam.project_cam(Xc[:, [1, 0, 2]]), atol=1e-9)
