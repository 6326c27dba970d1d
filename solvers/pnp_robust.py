"""An outlier-robust PnP: LO-RANSAC over the detections, one detection per LED, then a Cauchy LM.

What goes wrong in a real room, and what each does to the input:

* a mislabel: a blob carries the id of another LED.  Where that LED is out of view, one detection
  points the wrong way; where it is in view too, two detections share its id (and one id is missing);
* a reflection: a glossy surface (a window, a polished panel, a mirror-like fixture) shows an LED
  a second time, blinking with its code, so the decoder gives the reflection the same id: two
  detections share one id, one of them the LED, the other a point no LED is at.

So every detection is a hypothesis of its own (``solvers._common.prepare`` keeps each, duplicates
included, and lists ``duplicate_ids``), and a consensus holds at most one detection per id.

Four or more detections: poselib's LO-RANSAC (``estimate_absolute_pose``: Lambda Twist P3P samples,
local optimisation) in distorted pixels through the camera's own lens (as ``p3p_lambdatwist``),
inlier threshold ``threshold_px``.  Then, until the consensus stops changing: every detection within
the threshold of the pose is an inlier, where two share an id the one nearer the pose is kept, and the
pose is refined on the consensus by LM in pixels with the Cauchy loss of scale ``cauchy_scale_px``
(poselib's ``refine_absolute_pose``): a point near the threshold — a reflection close to its LED, a
centroid pulled by a merged blob — weighs less than under the squared loss, while on clean input the
answer is the squared loss's (every residual far below the scale).  A consensus needs at least 4
distinct LEDs, since any 3 are explained exactly by some pose; with fewer the frame fails.
(A skewed K, which poselib's camera models lack, runs RANSAC on normalised points and refines with
the squared loss.)

Exactly 3 detections: nothing can vote, so this is ``p3p_lambdatwist``'s 3-LED answer (all Lambda Twist
roots, the shared root rule, IMU gravity to break the tie when present) and ``info['outlier_check']``
is False.

``info``: ``inlier_ids`` (sorted), ``outlier_ids`` (the ids of the detections left out, in detection
order; a reflection's id can be in both lists), ``outlier_detections`` (their rows in
``obs.detections``), ``ransac_iterations``, ``residual_px`` (RMS over the consensus).

Parameters: ``threshold_px`` (4 px), ``cauchy_scale_px`` (2 px), ``min_iterations`` (100),
``max_iterations``, ``success_prob`` (RANSAC), ``use_imu`` (the 3-LED tie-break), ``max_rms_px`` (a
final RMS above it fails), ``seed`` (with the frame id, seeds RANSAC).

Where it wins and loses (``python tests/test_baselines.py`` measures it): with a wrong id it keeps
the accuracy of the other LEDs where the plain PnPs refuse the frame, and with a second blob near an
LED carrying its id (a ghost within the threshold) it drops it where ``p3p_lambdatwist`` and SQPnP
average it in (15.7 mm against 21.8 mm).  It cannot vote with 3 LEDs, nor with 4 of which one is
wrong; it spends RANSAC's time; and its threshold and Cauchy scale cost a little accuracy where the
centroid noise approaches them (at 1 px noise: 56.0 mm against SQPnP's 54.4 mm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import poselib

from benchmark.core.records import Estimate, Observation
from benchmark.core.seeds import seed_int
from solvers import _common as cm
from solvers.p3p import P3pLambdaTwist


@dataclass
class PnpRobust:
    """LO-RANSAC over the detections (one per id), then LM in pixels with the Cauchy loss on the consensus."""
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {"threshold_px": (0.0, None), "cauchy_scale_px": (0.0, None), "min_iterations": (0, 10_000_000), "max_iterations": (1, 10_000_000), "success_prob": (0.0, 1.0), "max_rms_px": (0.0, None), "seed": (0, None)}

    name: ClassVar[str] = "pnp_robust"
    description: ClassVar[str] = ("LO-RANSAC (P3P, poselib) over every detection, one per LED id, "
                                  "+ Cauchy LM in pixels on the consensus")
    inputs: ClassVar[str] = "bearings"

    threshold_px: float = 4.0
    cauchy_scale_px: float = 2.0
    min_iterations: int = 100
    max_iterations: int = 10000
    success_prob: float = 0.9999
    use_imu: bool = True
    max_rms_px: float = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        cm.require_positive(self, "threshold_px", "cauchy_scale_px")

    def solve(self, obs: Observation) -> Estimate:
        try:
            prep = cm.prepare(obs, 3, solver=self.name)
        except cm.Degenerate as e:
            return cm.fail(str(e))
        if len(prep) == 3:
            e = P3pLambdaTwist(use_imu=self.use_imu, max_rms_px=self.max_rms_px).solve(obs)
            return Estimate(e.position_m, e.rotation_wc, e.ok, {**e.info, "outlier_check": False})
        R, C, info = self._ransac(obs, prep)
        inl, it_total = None, 0
        for _ in range(5):           # refine on the consensus until it stops changing
            new = self._consensus(prep, R, C)
            if inl is not None and np.array_equal(new, inl):
                break
            inl = new
            if len(set(prep.ids[inl].tolist())) < 4:
                break
            R, C, it = self._refine(obs, prep.X[inl], prep.uv[inl], R, C)
            it_total += it
        n_ids = len(set(prep.ids[inl].tolist()))
        if n_ids < 4:
            return cm.fail(f"no consensus: the best pose explains {n_ids} distinct LEDs of {len(prep)} detections "
                           f"within {self.threshold_px:g} px (at least 4 needed)", prep, **info)
        rms = cm.rms(cm.reprojection_errors(obs.camera, prep.X[inl], prep.uv[inl], R, C))
        info.update(iterations=it_total, inliers=int(inl.sum()), residual_px=rms,
                    inlier_ids=sorted(prep.ids[inl].tolist()), outlier_ids=prep.ids[~inl].tolist(),
                    outlier_detections=prep.index[~inl].tolist(), outlier_check=True)
        used = prep if inl.all() else prep.take(np.nonzero(inl)[0])
        why = cm.check_pose(C, R, used.X)
        if why:
            return cm.fail(why, used, **info)
        if not rms <= self.max_rms_px:
            return cm.fail(f"RMS reprojection error {rms:.3g} px over the consensus exceeds max_rms_px = "
                           f"{self.max_rms_px:g}", used, **info)
        return cm.estimate(C, R, used, **info)

    def _ransac(self, obs: Observation, prep: cm.Prepared) -> tuple[np.ndarray, np.ndarray, dict]:
        """poselib's LO-RANSAC pose (R_wc, C) over every detection, and its counts."""
        cam = obs.camera
        m = prep.X.sum(0) / len(prep)
        pc = cm.poselib_camera(cam)
        opts = {"seed": seed_int(self.seed, "solver", self.name, str(obs.frame_id)),
                "min_iterations": self.min_iterations, "max_iterations": self.max_iterations,
                "success_prob": self.success_prob}
        if pc is not None:
            opts["max_reproj_error"] = self.threshold_px
            pose, rinfo = poselib.estimate_absolute_pose(prep.uv, prep.X - m, pc, opts, self._loss())
        else:
            opts["max_reproj_error"] = self.threshold_px / math.sqrt(cam.fx * cam.fy)
            pose, rinfo = poselib.estimate_absolute_pose(
                np.ascontiguousarray(prep.xn), prep.X - m,
                {"model": "PINHOLE", "width": cam.width, "height": cam.height, "params": [1.0, 1.0, 0.0, 0.0]},
                opts, {})
        C, R = cm.from_poselib(pose, m)
        return R, C, {"ransac_iterations": int(rinfo.get("iterations", 0)),
                      "ransac_inliers": int(sum(rinfo.get("inliers", [])))}

    def _consensus(self, prep: cm.Prepared, R: np.ndarray, C: np.ndarray) -> np.ndarray:
        """Detections within the threshold of the pose, the nearer one where two share an id."""
        err = cm.reprojection_errors(prep.camera, prep.X, prep.uv, R, C)
        inl = err <= self.threshold_px
        for i in np.nonzero(inl)[0]:
            same = inl & (prep.ids == prep.ids[i])
            if same.sum() > 1 and err[i] > err[same].min():
                inl[i] = False
        return inl

    def _loss(self) -> dict:
        # tolerances below POSELIB_LM's, which leave the Cauchy LM 1e-9 m short on noise-free frames
        # (at about 20 compiled iterations a frame, measured on noisy ones)
        return {**cm.POSELIB_LM, "loss_type": "CAUCHY", "loss_scale": self.cauchy_scale_px,
                "gradient_tol": 1e-16, "step_tol": 1e-16}

    def _refine(self, obs: Observation, X: np.ndarray, uv: np.ndarray, R: np.ndarray,
                C: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """LM in pixels with the Cauchy loss on the consensus (squared, for a skewed K)."""
        pc = cm.poselib_camera(obs.camera)
        if pc is None:
            R, C, _, it = cm.refine_pose_pixels(obs.camera, X, uv, R, C)
            return R, C, it
        m = X.sum(0) / len(X)
        out, info = poselib.refine_absolute_pose(np.ascontiguousarray(uv), X - m, cm.to_poselib(R, C, m), pc,
                                                 {**self._loss(), "max_iterations": 100})
        Cn, Rn = cm.from_poselib(out, m)
        if not math.isfinite(float(Cn.sum() + Rn.sum())):
            return R, C, int(info["iterations"])
        return Rn, Cn, int(info["iterations"])
