"""The real world's errors (a scene's ``errors:`` section and the IMU's bias and disturbance) as
seeded draws: pure functions of the scene and the item's ids, each from its own stream
``rng(scene.seed, purpose, ids...)``, so that the same scene gives the same errors and adding an
item (an LED, a pose) does not move the others' draws.

A source the scene does not name draws nothing: the functions then return the truth unchanged
(zero offsets), so that callers need not ask first.

* :func:`calibrated_camera`: the camera a solver is told, from the true one (one per phone);
* :func:`surveyed_leds` / :func:`survey_offsets`: the LED map a solver is told, from the true one;
* :func:`led_normals`: each fixture's true emitting direction (not quite straight down);
* :func:`placement_offsets`: the recorded ground truth's error, per pose;
* :func:`imu_bias`, :func:`magnetic_yaw_error`: the IMU's constant biases (one per phone) and the
  position-dependent compass error of the building.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Iterable

import numpy as np

from benchmark.core.camera import Camera
from benchmark.core.frames import LedMap, rotvec_to_matrix
from benchmark.core.seeds import rng
from benchmark.scene import Scene

MAGNETIC_FEATURES = 64      # random Fourier features of the magnetic field (its covariance is exact
                            # in expectation; 64 make one building's field smooth and near-Gaussian)


def _ids(ids: Iterable[int]) -> list[int]:
    return [int(i) for i in np.asarray(list(ids), dtype=np.int64).ravel()]


# ----------------------------------------------------------------------------------- calibration
def calibrated_camera(scene: Scene, camera: Camera, phone: int = 0) -> Camera:
    """The camera a calibration of ``camera`` (the true one, as rendered: ``Camera.from_spec(
    scene.camera, scene.render.scale)``) reports, drawn once per ``phone`` from
    ``rng(scene.seed, "errors-calibration", phone)``: fx and fy scaled by 1 + N(0,
    focal_rel_sigma), the principal point moved by N(0, principal_point_sigma_px) per axis (pixels
    of ``camera.resolution_px``, scaled to ``camera``'s image), k1 k2 p1 p2 k3 each moved by
    N(0, its distortion_sigma)."""
    cal = scene.errors.calibration if scene.errors is not None else None
    if cal is None:
        return camera
    # always the same 8 draws, so that setting one sigma to 0 leaves the other terms' draws alone
    z = rng(scene.seed, "errors-calibration", int(phone)).standard_normal(8)
    focal = 1.0 + z[0] * cal.focal_rel_sigma
    w0, h0 = scene.camera.resolution_px
    shift = z[1:3] * cal.principal_point_sigma_px * (camera.width / w0, camera.height / h0)
    dist = camera.dist5 + z[3:] * np.asarray(cal.distortion_sigma)
    K = np.array(camera.K, dtype=float)
    K[0, :2] *= focal                  # fx (and skew)
    K[1, 1] *= focal
    K[:2, 2] += shift
    return replace(camera, K=K, dist=dist)


# ------------------------------------------------------------------------------------------ LEDs
def survey_offsets(scene: Scene, led_ids: Iterable[int]) -> np.ndarray:
    """(n, 3) surveyed minus true position of each LED, N(0, sigma_xy_m) along x and y and
    N(0, sigma_z_m) along z, each LED from ``rng(scene.seed, "errors-led-survey", led_id)``."""
    ids = _ids(led_ids)
    sv = scene.errors.led_survey if scene.errors is not None else None
    if sv is None:
        return np.zeros((len(ids), 3))
    sigma = np.array([sv.sigma_xy_m, sv.sigma_xy_m, sv.sigma_z_m])
    return np.array([rng(scene.seed, "errors-led-survey", i).standard_normal(3) * sigma
                     for i in ids]).reshape(-1, 3)


def surveyed_leds(scene: Scene, leds: LedMap) -> LedMap:
    """The LED map a solver is told: ``leds`` (the true one) with surveyed positions."""
    return replace(leds, positions=np.asarray(leds.positions, dtype=float)
                   + survey_offsets(scene, leds.ids))


def led_normals(scene: Scene, led_ids: Iterable[int]) -> np.ndarray:
    """(n, 3) unit normal of each LED's emitting disk (straight down, (0, 0, -1), when level):
    turned by the rotation vector (a, b, 0) with a, b ~ N(0, led_tilt.sigma_deg), each LED from
    ``rng(scene.seed, "errors-led-tilt", led_id)``."""
    down = np.array([0.0, 0.0, -1.0])
    ids = _ids(led_ids)
    if scene.errors is None or scene.errors.led_tilt is None:
        return np.tile(down, (len(ids), 1))
    return np.array([T @ down for T in led_tilts(scene, ids)]).reshape(-1, 3)


def led_tilts(scene: Scene, led_ids: Iterable[int]) -> list[np.ndarray]:
    """Each LED's tilt (a 3x3 rotation, the identity when level), as :func:`led_normals` draws it."""
    ids = _ids(led_ids)
    tilt = scene.errors.led_tilt if scene.errors is not None else None
    if tilt is None:
        return [np.eye(3) for _ in ids]
    s = np.radians(tilt.sigma_deg)
    return [rotvec_to_matrix(np.append(rng(scene.seed, "errors-led-tilt", i).standard_normal(2) * s, 0.0))
            for i in ids]


def led_axes(scene: Scene, led_ids: Iterable[int]) -> tuple[np.ndarray, np.ndarray] | None:
    """(normals, x axes), each (n, 3), of fixtures turned by ``leds.yaw_deg`` about their normal
    and then tilted (``errors.led_tilt``): the x axis is ``tilt @ Rz(yaw) @ (1, 0, 0)``.  None
    where no LED has a yaw (a level or tilted disk keeps the axes it always had)."""
    yaw = scene.leds.yaws_rad()
    if yaw is None:
        return None
    ids = _ids(led_ids)
    T = led_tilts(scene, ids)
    down = np.array([0.0, 0.0, -1.0])
    n = np.array([t @ down for t in T]).reshape(-1, 3)
    u = np.array([t @ np.array([np.cos(yaw[i]), np.sin(yaw[i]), 0.0]) for t, i in zip(T, ids)])
    return n, u.reshape(-1, 3)


# ------------------------------------------------------------------------------------- placement
def placement_offsets(scene: Scene, pose_ids: Iterable[int]) -> np.ndarray:
    """(n, 3) recorded minus true camera centre of each pose (the marked floor point against where
    the phone really was): N(0, sigma_xy_m) along x and y, N(0, sigma_z_m) along z, each pose from
    ``rng(scene.seed, "errors-placement", pose_id)`` (a pose's frames share it)."""
    ids = _ids(pose_ids)
    pl = scene.errors.placement if scene.errors is not None else None
    if pl is None:
        return np.zeros((len(ids), 3))
    sigma = np.array([pl.sigma_xy_m, pl.sigma_xy_m, pl.sigma_z_m])
    return np.array([rng(scene.seed, "errors-placement", i).standard_normal(3) * sigma
                     for i in ids]).reshape(-1, 3)


# ------------------------------------------------------------------------------------------- IMU
@dataclass(frozen=True)
class ImuBias:
    """A phone's constant IMU errors: ``gravity_c`` the accelerometer's bias (camera frame, in units
    of g: the phone reads gravity as ``normalize(g_true_c + gravity_c)``), ``yaw_rad`` the
    compass's heading bias (added to every heading)."""

    gravity_c: np.ndarray
    yaw_rad: float


def imu_bias(scene: Scene, phone: int = 0) -> ImuBias:
    """The constant biases of ``phone``, from ``rng(scene.seed, "errors-imu-bias", phone)``: each
    of gravity_c's three components tan(N(0, imu.gravity_bias_sigma_deg)), the heading bias
    N(0, imu.yaw_bias_sigma_deg); zero where the scene names none."""
    z = rng(scene.seed, "errors-imu-bias", int(phone)).standard_normal(4)
    sg, sy = scene.imu.gravity_bias_sigma_deg, scene.imu.yaw_bias_sigma_deg
    grav = np.tan(z[:3] * np.radians(sg)) if sg is not None else np.zeros(3)
    yaw = float(z[3] * np.radians(sy)) if sy is not None else 0.0
    return ImuBias(grav, yaw)


def magnetic_yaw_error(scene: Scene, xy: np.ndarray) -> np.ndarray:
    """The compass heading error (radians) at floor positions ``xy`` (n, 2), from the building's
    magnetic disturbance (``imu.magnetic_disturbance``): a random field drawn from
    ``rng(scene.seed, "errors-magnetic")`` as ``sigma sqrt(2 / M) sum_m cos(w_m . xy + phi_m)`` with
    M random Fourier features, w_m ~ N(0, I / correlation_m²), phi_m ~ U(0, 2 pi): stationary, with
    variance sigma² and covariance sigma² exp(-d² / (2 correlation_m²)) over the buildings a seed
    draws.  Zero where the scene names none."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    md = scene.imu.magnetic_disturbance
    if md is None:
        return np.zeros(len(xy))
    g = rng(scene.seed, "errors-magnetic")
    w = g.normal(0.0, 1.0 / md.correlation_m, (MAGNETIC_FEATURES, 2))
    phi = g.uniform(0.0, 2 * np.pi, MAGNETIC_FEATURES)
    amp = np.radians(md.sigma_deg) * np.sqrt(2.0 / MAGNETIC_FEATURES)
    return amp * np.cos(xy @ w.T + phi).sum(axis=1)
