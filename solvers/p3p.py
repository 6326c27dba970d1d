"""Lambda Twist P3P (Persson and Nordberg, ECCV 2018) inside poselib's LO-RANSAC.

Four or more LEDs: ``poselib.estimate_absolute_pose`` (P3P minimal samples, local optimisation,
then LM on the inliers) in distorted pixels through the camera's own lens model (poselib's
``FULL_OPENCV`` with k4..k6 = 0 is OpenCV's 5-coefficient model) with an inlier threshold of
``threshold_px`` pixels and the squared loss: its answer is the pixel-space maximum-likelihood pose of
the consensus, all in compiled code (about 20 µs of the solver's ~70).  A consensus needs at least
4 LEDs, since any 3 are explained exactly by some pose.  Where poselib's inliers are not all the
LEDs, or not exactly those within the threshold, the pose is refined on them by
``solvers._common.refine_pose_pixels``; LEDs whose refined residual exceeds the threshold are
outliers (``info['outlier_ids']``: mislabelled or misdetected LEDs), and the refinement is repeated
on the rest.  (A skewed K, which poselib's camera models lack, runs RANSAC on normalised points and
always refines.)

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

from benchmark.core.records import Estimate, Observation
from benchmark.core.seeds import seed_int
from solvers import _common as cm
from solvers import view_angle as _va  # noqa: F401  (the 3-LED candidates use it; import at build time)


@dataclass
class P3pLambdaTwist:
    """Lambda Twist P3P in LO-RANSAC (poselib), then LM in pixels on the inliers."""
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {"threshold_px": (0.0, None), "min_iterations": (0, 10_000_000), "max_iterations": (1, 10_000_000), "success_prob": (0.0, 1.0), "max_rms_px": (0.0, None), "seed": (0, None)}

    name: ClassVar[str] = "p3p_lambdatwist"
    description: ClassVar[str] = ("Lambda Twist P3P in LO-RANSAC (poselib) + LM in pixels; "
                                  "IMU gravity breaks the 3-LED tie when present")
    inputs: ClassVar[str] = "bearings"

    threshold_px: float = 4.0
    min_iterations: int = 10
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

        m = prep.X.sum(0) / len(prep)
        pc = cm.poselib_camera(cam)
        ransac = {"seed": seed_int(self.seed, "solver", self.name, str(obs.frame_id)),
                  "min_iterations": self.min_iterations, "max_iterations": self.max_iterations,
                  "success_prob": self.success_prob}
        if pc is not None:
            # in distorted pixels through the real lens, with poselib's final LM on the inliers in the
            # squared loss: the pixel-space maximum-likelihood pose of the consensus, all compiled
            ransac["max_reproj_error"] = self.threshold_px
            pose, rinfo = poselib.estimate_absolute_pose(prep.uv, prep.X - m, pc, ransac, cm.POSELIB_LM)
        else:   # a skewed K, which poselib's models lack: normalised points, refined below
            ransac["max_reproj_error"] = self.threshold_px / float(np.sqrt(cam.fx * cam.fy))
            pose, rinfo = poselib.estimate_absolute_pose(
                np.ascontiguousarray(prep.xn), prep.X - m,
                {"model": "PINHOLE", "width": cam.width, "height": cam.height, "params": [1.0, 1.0, 0.0, 0.0]},
                ransac, {})
        inliers = rinfo.get("inliers", [])
        n_in = sum(inliers) if len(inliers) == len(prep) else 0
        info = {"ransac_iterations": int(rinfo.get("iterations", 0)), "ransac_inliers": n_in}
        C, R = cm.from_poselib(pose, m)
        err = cm.reprojection_errors(cam, prep.X, prep.uv, R, C)
        if pc is not None and n_in == len(prep) and (err <= self.threshold_px).all():
            # every LED an inlier of poselib's pose, which is then the refinement's fixed point (the
            # loop below would refine on all of them and stop)
            info.update(iterations=0, inliers=n_in, outlier_ids=[])
            return self._finish(prep, C, R, cm.rms(err), info)
        inl = np.array(inliers, dtype=bool) if n_in >= 4 else np.ones(len(prep), dtype=bool)
        # with few LEDs every 3-LED sample can be too noisy to predict the others within the
        # threshold: then judge the consensus after refining on all of them
        it_total = 0
        for _ in range(4):
            R, C, rms, it = cm.refine_pose_pixels(cam, prep.X[inl], prep.uv[inl], R, C)
            it_total += it
            new = cm.reprojection_errors(cam, prep.X, prep.uv, R, C) <= self.threshold_px
            if np.array_equal(new, inl) or new.sum() < 4:
                inl = new if new.sum() < 4 else inl
                break
            inl = new               # the set changed: refine on it again
        n_final = int(inl.sum())
        if n_final < 4:
            return cm.fail(f"no consensus: the best pose explains {n_final} of {len(prep)} LEDs within "
                           f"{self.threshold_px:g} px (at least 4 needed)", prep, **info)
        info.update(iterations=it_total, inliers=n_final, outlier_ids=prep.ids[~inl].tolist())
        return self._finish(prep if n_final == len(prep) else prep.take(np.nonzero(inl)[0]), C, R, rms, info)

    def _finish(self, prep, C, R, rms, info) -> Estimate:
        info["residual_px"] = rms
        why = cm.check_pose(C, R, prep.X)
        if why:
            return cm.fail(why, prep, **info)
        if not rms <= self.max_rms_px:
            return cm.fail(f"RMS reprojection error {rms:.3g} px exceeds max_rms_px = {self.max_rms_px:g}",
                           prep, **info)
        return cm.estimate(C, R, prep, **info)
