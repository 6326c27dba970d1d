"""OpenCV's Perspective-n-Point solvers, each refined by Levenberg–Marquardt in pixels.

Every variant calls ``cv2.solvePnP`` on the undistorted normalised image points (K = I, no
distortion) and the LED world points, centred on their centroid for conditioning (IPPE also rotates
them into their own plane: OpenCV's IPPE returns wrong poses for a plane that is not z = 0 in
object coordinates).  The pose ``(R_cw, t)`` becomes ``C = −R_cwᵀ t``, ``R_wc = R_cwᵀ``, and is then
refined by LM on the distorted-pixel reprojection error through the real camera model
(:func:`solvers._common.refine_pose_pixels`, the maximum-likelihood pose under isotropic centroid
noise; OpenCV's ``solvePnPRefineLM`` in normalised coordinates would weight x and y by the inverse
focal lengths instead).

Minimum LEDs (OpenCV's own limits): SQPnP 3, EPnP 4, IPPE 4 coplanar (to ``PLANAR_TOLERANCE``),
iterative 4 coplanar or 6.
With exactly 3 LEDs SQPnP's answer is one of up to four exact solutions: ``pnp_sqpnp`` adds the
Lambda Twist roots and returns the one the shared rule picks (``solvers._common``: most upright).

Parameters: ``refine`` (default True), ``max_rms_px`` (a frame whose refined RMS reprojection error
exceeds it fails: a mislabelled LED, not noise), ``max_iter`` of the refinement.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np

from benchmark.core.records import Estimate, Observation
from solvers import _common as cm
from solvers import view_angle as _va  # noqa: F401  (the 3-LED candidates use it; import at build time)

#: how far (out-of-plane singular value over the largest) LEDs may lie off their best plane for IPPE.
#: A surveyed ceiling is planar only to its survey (a few mm over metres: ~0.003); IPPE then solves
#: on the points in that plane and the LM refinement uses the real 3-D points, so a map this close
#: to planar costs nothing.  Two ceiling heights (a soffit 0.3 m up over 2 m: 0.1) are refused.
PLANAR_TOLERANCE = 0.02

#: K of the undistorted normalised points
_I3 = np.eye(3)
_I3.flags.writeable = False


@dataclass
class _OpenCvPnp:
    #: each numeric option's inclusive range, checked before any work (None: unbounded)
    OPTION_RANGES: ClassVar[dict] = {"max_rms_px": (0.0, None), "max_iter": (0, 100_000)}
    refine: bool = True
    max_rms_px: float = 5.0
    max_iter: int = 50

    flag: ClassVar[int] = cv2.SOLVEPNP_SQPNP
    min_leds: ClassVar[int] = 4
    planar_only: ClassVar[bool] = False

    def _raw(self, Xw: np.ndarray, xn: np.ndarray) -> tuple[np.ndarray, np.ndarray] | str:
        """OpenCV's pose (C, R_wc) or the reason it gave none."""
        m = Xw.sum(0) / len(Xw)
        obj = Xw - m
        Q = None
        if self.planar_only:
            _, s, Vt = np.linalg.svd(obj)
            if s[2] > PLANAR_TOLERANCE * max(s[0], 1e-12):
                return (f"IPPE needs coplanar LEDs: they lie {s[2] / s[0]:.2g} of their extent off their "
                        f"best plane (at most {PLANAR_TOLERANCE:g})")
            Q = Vt.T
            if np.linalg.det(Q) < 0:
                Q[:, 2] *= -1
            obj = obj @ Q
            obj[:, 2] = 0.0                     # onto the plane: OpenCV's IPPE tests z == 0
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, xn.reshape(-1, 1, 2), _I3, None, flags=self.flag)
        except cv2.error as e:
            return "OpenCV: " + str(e).strip().splitlines()[-1][:200]
        if not ok or rvec is None or not math.isfinite(float(rvec.sum() + tvec.sum())):
            return "OpenCV found no pose"
        R_obj = cv2.Rodrigues(rvec)[0]          # object frame → camera
        C_obj = -R_obj.T @ tvec.ravel()         # camera centre, object frame
        if Q is None:
            return m + C_obj, R_obj.T
        return m + Q @ C_obj, Q @ R_obj.T       # object frame → world

    def solve(self, obs: Observation) -> Estimate:
        try:
            prep = cm.prepare(obs, self.min_leds, solver=self.name)
        except cm.Degenerate as e:
            return cm.fail(str(e))
        raw = self._raw(prep.X, prep.xn)
        rootinfo: dict = {}
        if len(prep) == 3:
            cands = cm.three_led_candidates(prep.bearings, prep.X, cm.angle_tolerance(obs.camera, self.max_rms_px),
                                            extra=[] if isinstance(raw, str) else [raw])
            k, rootinfo = cm.choose_root(cands, prep.X, dedupe_m=1e-4)
            if k is None:
                return cm.fail("no P3P root lies below the LEDs with every LED in front", prep, **rootinfo)
            raw = cands[k]
        if isinstance(raw, str):
            return cm.fail(raw, prep)
        C, R = raw
        info = {"raw_position": np.round(C, 9).tolist()}
        it = 0
        if self.refine:
            R, C, rms, it = cm.refine_pose_pixels(obs.camera, prep.X, prep.uv, R, C, self.max_iter)
        else:
            rms = cm.rms(cm.reprojection_errors(obs.camera, prep.X, prep.uv, R, C))   # inf: an LED behind
        info.update(iterations=it, residual_px=rms, **rootinfo)
        why = cm.check_pose(C, R, prep.X)
        if why:
            return cm.fail(why, prep, **info)
        if not rms <= self.max_rms_px:
            return cm.fail(f"RMS reprojection error {rms:.3g} px exceeds max_rms_px = {self.max_rms_px:g} "
                           "(inconsistent input: a mislabelled LED or a wrong local minimum)", prep, **info)
        return cm.estimate(C, R, prep, **info)


@dataclass
class PnpSqpnp(_OpenCvPnp):
    """OpenCV SQPnP (Terzakis and Lourakis 2020, globally optimal) + LM in pixels."""

    name: ClassVar[str] = "pnp_sqpnp"
    description: ClassVar[str] = "OpenCV SQPnP (global) + LM refinement in pixels"
    inputs: ClassVar[str] = "bearings"
    flag: ClassVar[int] = cv2.SOLVEPNP_SQPNP
    min_leds: ClassVar[int] = 3


@dataclass
class PnpEpnp(_OpenCvPnp):
    """OpenCV EPnP (Lepetit et al. 2009) + LM in pixels; needs 4 LEDs."""

    name: ClassVar[str] = "pnp_epnp"
    description: ClassVar[str] = "OpenCV EPnP + LM refinement in pixels"
    inputs: ClassVar[str] = "bearings"
    flag: ClassVar[int] = cv2.SOLVEPNP_EPNP


@dataclass
class PnpIppe(_OpenCvPnp):
    """OpenCV IPPE (Collins and Bartoli 2014, planar targets) + LM in pixels; needs 4 coplanar LEDs."""

    name: ClassVar[str] = "pnp_ippe"
    description: ClassVar[str] = "OpenCV IPPE (planar) + LM refinement in pixels"
    inputs: ClassVar[str] = "bearings"
    flag: ClassVar[int] = cv2.SOLVEPNP_IPPE
    planar_only: ClassVar[bool] = True


@dataclass
class PnpIterative(_OpenCvPnp):
    """OpenCV's iterative PnP (DLT or homography init + LM) + LM in pixels."""

    name: ClassVar[str] = "pnp_iterative"
    description: ClassVar[str] = "OpenCV iterative PnP (DLT/homography + LM) + LM refinement in pixels"
    inputs: ClassVar[str] = "bearings"
    flag: ClassVar[int] = cv2.SOLVEPNP_ITERATIVE
