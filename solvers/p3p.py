"""Lambda Twist P3P (Persson and Nordberg, ECCV 2018) inside poselib's LO-RANSAC.

Four or more LEDs: ``poselib.estimate_absolute_pose`` (P3P minimal samples, local optimisation,
bundle refinement) on the undistorted normalised points (K = I) with an inlier threshold of
``threshold_px`` pixels (divided by the mean focal length); a consensus needs at least 4 LEDs, since
any 3 are explained exactly by some pose.  The inliers' pose is then refined by LM on the
distorted-pixel reprojection error (``solvers._common.refine_pose_pixels``); LEDs whose refined
residual exceeds the threshold are outliers (``info['outlier_ids']``: mislabelled or misdetected
LEDs), and the refinement is repeated on the rest once.

Exactly 3 LEDs: all Lambda Twist roots; the shared rule (``solvers._common``) picks one; with
``use_imu`` (default) and an IMU prior in the frame it is the root whose gravity agrees best with the
IMU's, otherwise the most upright one.  Only this 3-LED tie-break ever uses the IMU.

Parameters: ``threshold_px``, ``min_iterations``, ``max_iterations``, ``success_prob`` (RANSAC),
``use_imu``, ``max_rms_px`` (a final RMS above it fails), ``seed`` (with the frame id, seeds RANSAC).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import poselib

from benchmark.camera import world_to_camera
from benchmark.records import Estimate, Observation

from . import _common as cm
from . import view_angle as _va  # noqa: F401  (the 3-LED candidates use it; import at build time)


@dataclass
class P3pLambdaTwist:
    """Lambda Twist P3P in LO-RANSAC (poselib), then LM in pixels on the inliers."""

    name: ClassVar[str] = "p3p_lambdatwist"
    description: ClassVar[str] = ("Lambda Twist P3P in LO-RANSAC (poselib) + LM in pixels; "
                                  "IMU gravity breaks the 3-LED tie when present")
    inputs: ClassVar[str] = "bearings"

    threshold_px: float = 4.0
    min_iterations: int = 100
    max_iterations: int = 10000
    success_prob: float = 0.9999
    use_imu: bool = True
    max_rms_px: float = 5.0
    seed: int = 0

    def solve(self, obs: Observation) -> Estimate:
        try:
            prep = cm.prepare(obs, 3, solver=self.name)
        except cm.Degenerate as e:
            return cm.fail(str(e))
        cam = obs.camera
        imu = obs.imu if self.use_imu else None
        if len(prep) == 3:
            cands = cm.three_led_candidates(prep.bearings, prep.X, cm.angle_tolerance(cam, self.max_rms_px))
            k, rinfo = cm.choose_root(cands, prep.X, imu=imu, dedupe_m=1e-4)
            if k is None:
                return cm.fail("no P3P root lies below the LEDs with every LED in front", prep, **rinfo)
            C, R = cands[k]
            R, C, rms, it = cm.refine_pose_pixels(cam, prep.X, prep.uv, R, C)
            return self._finish(prep, C, R, rms, {"iterations": it, "inliers": 3, **rinfo})

        g = cm.frame_rng(self.seed, self.name, obs.frame_id)
        f = float(np.sqrt(cam.fx * cam.fy))
        m = prep.X.mean(0)
        ransac = {"max_reproj_error": self.threshold_px / f, "seed": int(g.integers(0, 2 ** 31 - 1)),
                  "min_iterations": self.min_iterations, "max_iterations": self.max_iterations,
                  "success_prob": self.success_prob}
        pose, rinfo = poselib.estimate_absolute_pose(
            np.ascontiguousarray(prep.xn), np.ascontiguousarray(prep.X - m),
            {"model": "PINHOLE", "width": cam.width, "height": cam.height, "params": [1.0, 1.0, 0.0, 0.0]},
            ransac, {})
        inl = np.asarray(rinfo.get("inliers", []), dtype=bool)
        info = {"ransac_iterations": int(rinfo.get("iterations", 0)),
                "ransac_inliers": int(inl.sum()) if inl.size == len(prep) else 0}
        if inl.size != len(prep) or inl.sum() < 4:
            # with few LEDs every 3-LED sample can be too noisy to predict the others within the
            # threshold: judge the consensus after refining on all of them instead
            inl = np.ones(len(prep), dtype=bool)
        R = np.asarray(pose.R).T.copy()
        C = np.asarray(pose.center()) + m
        it_total = 0
        for _ in range(4):
            R, C, rms, it = cm.refine_pose_pixels(cam, prep.X[inl], prep.uv[inl], R, C)
            it_total += it
            Xc = world_to_camera(prep.X, R, C)
            err = np.full(len(prep), np.inf)
            front = Xc[:, 2] > 0
            err[front] = np.linalg.norm(cam.project_cam(Xc[front]) - prep.uv[front], axis=1)
            new = err <= self.threshold_px
            if np.array_equal(new, inl) or new.sum() < 4:
                inl = new if new.sum() < 4 else inl
                break
            inl = new               # the set changed: refine on it again
        if inl.sum() < 4:
            return cm.fail(f"no consensus: the best pose explains {int(inl.sum())} of {len(prep)} LEDs within "
                           f"{self.threshold_px:g} px (at least 4 needed)", prep, **info)
        info.update(iterations=it_total, inliers=int(inl.sum()),
                    outlier_ids=prep.ids[~inl].tolist())
        return self._finish(prep.take(np.nonzero(inl)[0]), C, R, rms, info, prep.info)

    def _finish(self, prep, C, R, rms, info, prep_info=None) -> Estimate:
        info["residual_px"] = rms
        why = cm.check_pose(C, R, prep.bearings, prep.X, None)
        if why:
            return cm.fail(why, prep, **info)
        if not rms <= self.max_rms_px:
            return cm.fail(f"RMS reprojection error {rms:.3g} px exceeds max_rms_px = {self.max_rms_px:g}",
                           prep, **info)
        return cm.estimate(C, R, prep, **info)
