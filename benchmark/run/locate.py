"""``occbench locate``: where a camera was when it took a photo of mapped LEDs.

:func:`locate` detects and decodes the LEDs in the photo (:func:`benchmark.detect.detect`),
solves the pose with a solver (default :data:`DEFAULT_SOLVER`) and gives a :class:`Location`:

* the position (m, in the LED map's frame) and the rotation ``R_wc`` (camera → world; OpenCV's
  camera axes: x right, y down, z along the optical axis), as a quaternion (w, x, y, z) and as
  yaw, pitch and roll in degrees, ``R_wc = Rz(yaw) · Ry(pitch) · Rx(roll)`` (a camera lying flat
  and looking up has pitch = roll = 0, and yaw is the heading of its x axis);
* each LED used, where it was seen and its reprojection residual (px);
* the position's 1σ per axis: the Cramér–Rao bound of the full pose (rotation a nuisance,
  :func:`benchmark.score.metrics.crlb_position_cov`) at the solved pose and the measured centroid
  noise σ.  σ is the larger of (a) the residuals' RMS over their 2N − 6 degrees of freedom (N
  LEDs, six pose parameters; the unbiased estimate of a centroid's noise variance for a least
  squares fit in pixels, which is what the solvers do) and (b) a floor from the photo itself:
  each blob's centroid cannot beat σ_noise / √(Σ (∂I/∂s)²), the bound for a blob's position along
  s from pixels with white noise σ_noise (the photo's pixel noise), summed over the blob's
  pixels along its lines (the direction its stripes do not vary in, where the gradient is its
  edge's); the floor is their RMS (unknown where the noise outweighs every blob's gradients).
  With 3 LEDs (no degree of freedom left) only (b) is known; with neither, σ is unknown (NaN;
  null in JSON).  For an IMU solver the bound is a camera-only one: the IMU's own error is not
  in it.

**Default solver**: ``p3p_lambdatwist``, the best general one: Lambda Twist P3P inside LO-RANSAC
rejects a misidentified LED (the likeliest fault in a real photo), then LM in pixels on the
inliers gives the maximum-likelihood pose (``pnp_sqpnp`` reaches the same minimum, the same
efficiency against the bound on every leaderboard scene, but fits every LED it is given); with
exactly 3 LEDs it takes the shared root rule, and an IMU's gravity (``--imu``) to break the tie.

**Errors** (one line each): too few LEDs identified (how many blobs were found, how many had an
id, what the solver needs) is a :class:`~benchmark.core.exceptions.DetectError`; so is a map the photo
contradicts: one that puts the camera above its LEDs (a mirrored map: x or y flipped, or z
pointing down), found by fitting the pose without that constraint, and with the map mirrored;
a photo that does not fit the calibration (the readers' check) or is turned against it.  A solver
that gives no pose otherwise is a :class:`~benchmark.core.exceptions.SolverError` with its reason.
A pose that fails a test of :mod:`benchmark.run.plausibility` (position, size, gravity, residual) is
never returned: :class:`~benchmark.core.exceptions.FixRefused` names the test and by how much.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from benchmark.core.camera import Camera
from benchmark.core.exceptions import DetectError, FixRefused, SolverError, UsageError
from benchmark.core.frames import ImuPrior, LedMap, quat_from_matrix
from benchmark.core.records import Detections, Estimate, Observation
from benchmark.run.plausibility import BELOW_MARGIN_M, centroid_sigmas, check_fix

DEFAULT_SOLVER = "p3p_lambdatwist"
MIRROR_RATIO = 10.0      # the mirrored map fits this many times better (RMS px): it is the map's
FIT_PX = 5.0             # an RMS reprojection error within this (px) is a fit (the solvers' limit)


@dataclass(frozen=True, order=True)
class LedUse:
    led_id: int
    u_px: float
    v_px: float
    residual_px: float


@dataclass(frozen=True, eq=False)
class Location:
    """Where the camera was (see the module docstring)."""
    position_m: np.ndarray
    R_wc: np.ndarray
    cov_m2: np.ndarray               # (3, 3) the position's covariance bound
    sigma_px: float                  # the centroid noise it was computed at
    sigma_px_residuals: float        # (a), NaN with fewer than 4 LEDs
    sigma_px_floor: float            # (b)
    leds_used: list[LedUse]
    solver: str
    n_blobs: int
    n_identified: int
    notes: list[str] = field(default_factory=list)

    @property
    def sigma_m(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov_m2))

    @property
    def quaternion_wxyz(self) -> np.ndarray:
        return quat_from_matrix(self.R_wc)

    @property
    def ypr_deg(self) -> np.ndarray:
        return ypr_deg(self.R_wc)

    def to_json(self) -> dict:
        r = lambda a, n: [_num(x, n) for x in a]  # noqa: E731
        return {"ok": True, "solver": self.solver, "position_m": r(self.position_m, 6),
                "quaternion_wxyz": r(self.quaternion_wxyz, 8), "ypr_deg": r(self.ypr_deg, 4),
                "sigma_m": r(self.sigma_m, 6), "sigma_px": _num(self.sigma_px, 4),
                "sigma_px_residuals": _num(self.sigma_px_residuals, 4),
                "sigma_px_floor": _num(self.sigma_px_floor, 4),
                "leds_used": [{"led_id": u.led_id, "u_px": _num(u.u_px, 4), "v_px": _num(u.v_px, 4),
                               "residual_px": _num(u.residual_px, 4)} for u in self.leds_used],
                "blobs_found": self.n_blobs, "leds_identified": self.n_identified, "notes": self.notes}


def _num(x: float, digits: int) -> float | None:
    """A number for JSON: rounded, None where not finite (unknown)."""
    return round(float(x), digits) if math.isfinite(x) else None


def ypr_deg(R_wc: np.ndarray) -> np.ndarray:
    """(yaw, pitch, roll) in degrees with ``R_wc = Rz(yaw) · Ry(pitch) · Rx(roll)``."""
    R = np.asarray(R_wc, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    if abs(R[2, 0]) < 1 - 1e-12:
        yaw, roll = math.atan2(R[1, 0], R[0, 0]), math.atan2(R[2, 1], R[2, 2])
    else:                               # gimbal lock: the roll is folded into the yaw
        yaw, roll = math.atan2(-R[0, 1], R[1, 1]), 0.0
    return np.degrees([yaw, pitch, roll])


def parse_imu(text: str) -> ImuPrior:
    """``--imu gx,gy,gz[,yaw_deg]``: gravity in the camera frame (its direction, towards the
    floor; any length) and, optionally, the compass yaw of the camera's x axis (degrees)."""
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise UsageError(f"--imu {text!r}: expected gx,gy,gz or gx,gy,gz,yaw_deg (numbers)") from None
    if len(v) not in (3, 4) or not all(math.isfinite(x) for x in v):
        raise UsageError(f"--imu {text!r}: expected 3 or 4 finite numbers, gx,gy,gz[,yaw_deg]")
    g = np.array(v[:3])
    if np.linalg.norm(g) == 0:
        raise UsageError(f"--imu {text!r}: the gravity vector is zero")
    return ImuPrior(g / np.linalg.norm(g), math.radians(v[3]) if len(v) == 4 else float("nan"))


def locate_files(photo, camera_json, leds_csv, solver: str = DEFAULT_SOLVER,
                 imu: ImuPrior | None = None, **gate) -> Location:
    """``occbench locate``: a photo file, its camera.json and the leds.csv → :class:`Location`.

    A photo of another size than the calibration's is taken as the camera's image scaled (the
    readers' rule); one turned against it is refused: which way it was turned decides where the
    camera looked, and the photo does not say."""
    from benchmark.detect import read_camera_json, read_inputs

    inputs = read_inputs(photo, camera_json, leds_csv)
    cam, _ = read_camera_json(camera_json)
    h, w = inputs.image.shape[:2]
    if w != h and (w > h) != (cam.width > cam.height):
        raise DetectError(f"{photo}: image is {w}x{h} but {camera_json} says {cam.width}x{cam.height}: "
                          "turned against the calibration; locate needs the photo the camera's way up "
                          "(turn it back by 90 degrees, or give a camera.json for this orientation)")
    return locate(inputs, solver, imu, photo=str(photo), led_map=str(leds_csv), **gate)


def locate(inputs, solver: str = DEFAULT_SOLVER, imu: ImuPrior | None = None,
           photo: str = "photo", led_map: str = "leds", *, margin_m: float = BELOW_MARGIN_M,
           centroid_sigma_px: float | None = None) -> Location:
    """The camera's pose from a photo's :class:`~benchmark.detect.DetectInputs` (``photo`` and
    ``led_map`` name the files in errors), refused (:class:`~benchmark.core.exceptions.FixRefused`)
    where it fails a test of :mod:`benchmark.run.plausibility` (``margin_m``: how far below its LEDs
    the camera must be; ``centroid_sigma_px``: each centroid's 1σ, instead of the estimate)."""
    from benchmark.detect import detect
    from benchmark.solve.registry import make_solver

    slv = make_solver(solver)
    name = str(getattr(slv, "name", solver))
    need = _min_leds(slv)
    if getattr(slv, "inputs", "") == "bearings+imu" and (imu is None or not math.isfinite(imu.yaw_rad)):
        raise UsageError(f"{name} takes its rotation from the IMU: give --imu gx,gy,gz,yaw_deg")
    cam, leds = inputs.camera, inputs.leds
    det = detect(inputs.image, cam, leds, mode="decoded")
    known = np.nonzero(det.led_id >= 0)[0]
    if len(known) < need:
        raise DetectError(f"{photo}: {len(known)} LED(s) identified ({len(det)} blob(s) found, "
                          f"{len(det) - len(known)} without an id); {name} needs at least {need}")
    used_det = det.take(known)
    est = slv.solve(Observation(photo, used_det, cam, leds, imu=imu))
    if not est.ok:
        _explain_failure(est, used_det, cam, leds, name, photo, led_map)
    C = np.asarray(est.position_m, dtype=float)
    R = _rotation(est, C, used_det, cam, leds)
    out = set(est.info.get("outlier_ids", []))
    keep = np.array([int(i) not in out for i in used_det.led_id])
    used = used_det.take(np.nonzero(keep)[0])
    X = leds.lookup(used.led_id)
    res = _residuals(cam, X, used.uv, R, C)
    floors = centroid_floors_px(inputs.image, used)
    sigmas = centroid_sigmas(floors, np.sqrt(used.area / np.pi), centroid_sigma_px)
    radius = np.asarray(leds.radius_m, dtype=float)[leds.row_of_id[np.asarray(used.led_id, dtype=np.int64)]]
    refusal = check_fix(cam, R, C, X, res, sigmas, radius, used.area, imu, margin_m)
    if refusal is not None:
        raise FixRefused(f"{photo}: the fix is refused ({refusal.test} test): {refusal.reason}", refusal.test)
    s_res = _residual_sigma(res)
    s_floor = _rms_finite(floors)
    sigma = float(np.fmax(s_res, s_floor))            # NaN only where neither is known
    from benchmark.score.metrics import crlb_position_cov

    cov = crlb_position_cov(cam, (R, C), X, sigma)
    notes = list(inputs.notes) + _notes(est, used, out)
    return Location(C, R, cov, sigma, s_res, s_floor,
                    sorted(LedUse(int(i), float(u), float(v), float(r))
                           for i, u, v, r in zip(used.led_id, used.u, used.v, res)),
                    name, len(det), len(known), notes)


def _min_leds(slv) -> int:
    """The LEDs a solver needs: its ``min_leds``, else 2 for an IMU solver (it has the rotation),
    else 3 (a camera's six pose parameters)."""
    n = getattr(slv, "min_leds", None)
    return int(n) if n else (2 if getattr(slv, "inputs", "") == "bearings+imu" else 3)


def _rotation(est: Estimate, C: np.ndarray, det: Detections, cam: Camera, leds: LedMap) -> np.ndarray:
    """The solver's rotation, or (a position-only solver) the one that best maps the bearings
    onto the directions of the LEDs from its position."""
    if est.rotation_wc is not None:
        return np.asarray(est.rotation_wc, dtype=float)
    from solvers._common import rotation_from_position

    return rotation_from_position(C, cam.bearings(det.uv), leds.lookup(det.led_id))


def _residuals(cam: Camera, X: np.ndarray, uv: np.ndarray, R: np.ndarray, C: np.ndarray) -> np.ndarray:
    return np.hypot(*(cam.project(X, R, C) - uv).T)


def _residual_sigma(res: np.ndarray) -> float:
    """A centroid's noise σ (px, per coordinate) from the residuals of a 6-parameter fit to 2N
    coordinates: √(Σ r² / (2N − 6)); NaN with no degree of freedom left."""
    dof = 2 * len(res) - 6
    return float(np.sqrt(np.sum(res ** 2) / dof)) if dof > 0 else float("nan")


def _rms_finite(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if x.size else float("nan")


def centroid_floors_px(image: np.ndarray, det: Detections) -> np.ndarray:
    """Each blob's σ_noise / √(Σ (∂I/∂s)²) (px; NaN where its noise outweighs its gradients): s is
    the axis along which the blob's pixels vary least (along its lines: stripes vary across them),
    the gradient the central difference of the grey values, less its noise's own share."""
    from benchmark.detect.background import diff_sigma, to_gray

    gray = to_gray(image)
    noise = diff_sigma(gray)
    H, W = gray.shape
    out = []
    for u, v, area in zip(det.u, det.v, det.area):
        r = int(math.ceil(math.sqrt(max(area, 1.0) / math.pi))) + 4
        y0, y1 = max(int(v) - r, 0), min(int(v) + r + 2, H)
        x0, x1 = max(int(u) - r, 0), min(int(u) + r + 2, W)
        sub = gray[y0:y1, x0:x1].astype(np.float64)
        energy = -1.0
        if min(sub.shape) >= 3:
            gy = 0.5 * (sub[2:, 1:-1] - sub[:-2, 1:-1])
            gx = 0.5 * (sub[1:-1, 2:] - sub[1:-1, :-2])
            energy = min(float(np.sum(gx * gx)), float(np.sum(gy * gy))) - 0.5 * noise ** 2 * gx.size
        out.append(math.sqrt(noise ** 2 / energy) if energy > 0 else float("nan"))
    return np.asarray(out, dtype=float)


def _notes(est: Estimate, used: Detections, outliers: set) -> list[str]:
    notes = []
    if outliers:
        notes.append(f"LED(s) {', '.join(str(i) for i in sorted(outliers))} left out: their ids do not "
                     "fit the others' pose (misread ids, or the map is off there)")
    if len(used) == 3:
        rule = est.info.get("root_rule", "")
        margin = est.info.get("root_margin_deg")
        notes.append("3 LEDs: the pose is exactly determined (no check from the residuals) and up to "
                     f"four poses fit; this one by the rule {rule!r}"
                     + (f" (margin {margin:.1f} deg)" if margin is not None else ""))
    return notes


# ------------------------------------------------------------------------- what went wrong
def _explain_failure(est: Estimate, det: Detections, cam: Camera, leds: LedMap, name: str,
                     photo: str, led_map: str) -> None:
    """Raise the error that says why the solver found no pose: a map the photo shows mirrored
    (the camera above the LEDs, or the map with x negated fitting far better), or the solver's
    reason."""
    reason = est.info.get("reason", "no reason given")
    X = leds.lookup(det.led_id)
    if len(det) >= 4:
        free = free_fit(cam, X, det.uv)
        mirrored = free_fit(cam, X * np.array([-1.0, 1.0, 1.0]), det.uv)
        where = f"{led_map} (led_id {', '.join(str(int(i)) for i in sorted(det.led_id))})"
        if free is not None and free[2] <= FIT_PX and free[1][2] >= X[:, 2].min():
            raise DetectError(
                f"{where}: the photo fits only with the camera above the LEDs (z = {free[1][2]:.3f} m, "
                f"LEDs at z ≥ {X[:, 2].min():.3f} m; RMS {free[2]:.2f} px): the map is mirrored "
                "(x or y flipped, or z pointing down); LEDs face down and the camera looks up at them")
        if (mirrored is not None and mirrored[2] <= FIT_PX and mirrored[1][2] < X[:, 2].min()
                and (free is None or mirrored[2] * MIRROR_RATIO < free[2])):
            raise DetectError(
                f"{where}: the map looks mirrored: with x_m (or y_m) negated the photo fits with RMS "
                f"{mirrored[2]:.2f} px (as given: {'no fit' if free is None else f'{free[2]:.1f} px'}); "
                "give the map in a right-handed frame with z up")
    raise SolverError(f"{photo}: {name} found no pose: {reason}")


def free_fit(cam: Camera, X: np.ndarray, uv: np.ndarray):
    """(R_wc, C, RMS px) of the pose that best explains the pixels, wherever it puts the camera
    (SQPnP on the undistorted points, then LM in pixels); None where OpenCV finds none."""
    import cv2

    from solvers._common import refine_pose_pixels

    m = X.mean(0)
    xn = cam.undistort_normalized(uv)
    try:
        ok, rvec, tvec = cv2.solvePnP(X - m, xn.reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
    except cv2.error:
        return None
    if not ok:
        return None
    R_cw = cv2.Rodrigues(rvec)[0]
    R, C, rms, _ = refine_pose_pixels(cam, X, uv, R_cw.T, m - R_cw.T @ tvec.ravel())
    return (R, C, rms) if math.isfinite(rms) else None


# ------------------------------------------------------------------------------------ text
def format_location(loc: Location, photo: str) -> str:
    """The human-readable report of ``occbench locate``."""
    p, s, (yaw, pitch, roll) = loc.position_m, loc.sigma_m, loc.ypr_deg
    q = loc.quaternion_wxyz
    how = ("unknown: 3 LEDs and no noise floor from the photo" if math.isnan(loc.sigma_px) else
           "from the residuals" if loc.sigma_px == loc.sigma_px_residuals else "the photo's noise floor")
    lines = [
        f"{photo}: located by {loc.solver} from {len(loc.leds_used)} LED(s) "
        f"({loc.n_blobs} blob(s) found, {loc.n_identified} with an id)",
        f"position (m)        x {p[0]: .5f}   y {p[1]: .5f}   z {p[2]: .5f}   (the LED map's frame)",
        f"1 sigma (m)         x {s[0]: .1e}   y {s[1]: .1e}   z {s[2]: .1e}   "
        f"(Cramér–Rao bound at {loc.sigma_px:.3g} px centroid noise, {how})",
        f"yaw/pitch/roll (deg) {yaw: .2f}  {pitch: .2f}  {roll: .2f}   "
        "(R_wc = Rz(yaw) Ry(pitch) Rx(roll), camera to world; camera x right, y down, z forward)",
        f"quaternion w,x,y,z  {q[0]: .6f} {q[1]: .6f} {q[2]: .6f} {q[3]: .6f}",
        "LEDs used:",
        "  led_id       u_px       v_px  residual_px",
    ]
    lines += [f"  {u.led_id:6d} {u.u_px:10.2f} {u.v_px:10.2f} {u.residual_px:12.3f}" for u in loc.leds_used]
    return "\n".join(lines)
