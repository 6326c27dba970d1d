"""Sensor-aided angle of arrival: the rotation from the phone's IMU, the position from the rays.

The study's Table III lists such systems (gyroscope, inclinometer + magnetometer).  The IMU prior
(``Observation.imu``: gravity in the camera frame and the compass yaw, the convention of
:class:`benchmark.core.frames.ImuPrior`) gives ``R_wc`` (:func:`benchmark.core.frames.rotation_from_imu`).
Each LED's bearing, rotated to the world, defines a ray ``L_i − s w_i``; the camera centre is the
point closest to all rays in the least-squares sense, in closed form:

    C = [Σ (I − w_i w_iᵀ)]⁻¹ Σ (I − w_i w_iᵀ) L_i

Two LEDs whose rays are not parallel suffice (collinear LEDs are fine here).  A frame fails when
there is no IMU prior, when the rays are (nearly) parallel, when an LED would be behind the camera,
or when the rays miss the solution by more than ``max_miss_deg`` RMS (default: three times the
IMU's stated noise plus ``max_rms_px`` of centroid error; the IMU's error cannot be told from a
mislabel below that).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from benchmark.core.frames import rotation_from_imu
from benchmark.core.records import Estimate, Observation
from solvers import _common as cm


@dataclass
class AoaImu:
    """IMU rotation (gravity + compass yaw), position by linear least squares over the bearing rays."""
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {"max_rms_px": (0.0, None), "max_miss_deg": (0.0, 180.0), "min_ray_angle_deg": (0.0, 90.0)}

    name: ClassVar[str] = "aoa_imu"
    description: ClassVar[str] = "IMU rotation (gravity + yaw), position by least squares over bearing rays"
    inputs: ClassVar[str] = "bearings+imu"

    max_rms_px: float = 5.0
    max_miss_deg: float | None = None
    min_ray_angle_deg: float = 0.5

    def solve(self, obs: Observation) -> Estimate:
        if obs.imu is None:
            return cm.fail("no IMU prior in the observation (aoa_imu needs gravity and yaw)")
        try:
            prep = cm.prepare(obs, 2, solver=self.name, check_collinear=False)
        except cm.Degenerate as e:
            return cm.fail(str(e))
        try:
            R = rotation_from_imu(obs.imu.gravity_c, obs.imu.yaw_rad)
        except ValueError as e:
            return cm.fail(f"IMU prior unusable: {e}", prep)
        W = prep.bearings @ R.T
        X = prep.X
        widest = np.degrees(np.arccos(np.clip(np.min(np.abs(W @ W.T)), -1, 1)))   # widest pair of rays
        if widest < self.min_ray_angle_deg:
            return cm.fail(f"the bearing rays are parallel to within {self.min_ray_angle_deg:g} deg: "
                           "the range along them is unknown", prep)
        Pm = np.eye(3)[None] - W[:, :, None] * W[:, None, :]
        A = Pm.sum(0)
        B = np.einsum("nij,nj->i", Pm, X)
        C = np.linalg.solve(A, B)
        s = ((X - C) * W).sum(1)
        info = {"iterations": 1, "condition": float(np.linalg.cond(A)),
                "imu_tilt_sigma_deg": float(np.degrees(obs.imu.tilt_sigma_rad)),
                "imu_yaw_sigma_deg": float(np.degrees(obs.imu.yaw_sigma_rad))}
        if np.any(s <= 0):
            return cm.fail(f"{int(np.sum(s <= 0))} of {len(prep)} LEDs would be behind the camera", prep, **info)
        miss = np.linalg.norm(np.cross(X - C, W), axis=1) / np.linalg.norm(X - C, axis=1)
        rms = float(np.sqrt(np.mean(np.arcsin(np.clip(miss, 0, 1)) ** 2)))
        info["residual_rad"] = rms
        tol = (np.radians(self.max_miss_deg) if self.max_miss_deg is not None else
               3 * float(np.hypot(obs.imu.tilt_sigma_rad, obs.imu.yaw_sigma_rad))
               + cm.angle_tolerance(obs.camera, self.max_rms_px))
        why = cm.check_pose(C, R, X)
        if why:
            return cm.fail(why, prep, **info)
        if rms > tol:
            return cm.fail(f"the rays miss the solution by {np.degrees(rms):.3g} deg RMS, more than the "
                           f"tolerance {np.degrees(tol):.3g} deg (IMU far off, or mislabelled LEDs)", prep, **info)
        return cm.estimate(C, R, prep, **info)
