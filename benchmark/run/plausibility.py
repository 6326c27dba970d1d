"""Whether a fix is plausible: the gate every pose that ``occbench locate`` prints has passed.

A fix is refused, never printed, when one of four tests fails; each uses only what a phone user
has (the photo, ``camera.json``, ``leds.csv``, ``--imu``):

* **residual**: the reprojection residuals against each blob's centroid uncertainty, a χ² test
  with 2N − 6 degrees of freedom (N LEDs, six pose parameters), refused at p < :data:`RESIDUAL_P`.
  A blob's 1σ per coordinate is √(floor² + (:data:`SHAPE_FRACTION` · radius)²): the floor is what
  its own pixels allow against the photo's noise (:func:`benchmark.run.locate.centroid_floors_px`),
  the second what the centroid model leaves over on a real bulb: a clipped core inside an
  asymmetric glow puts the fitted centre a fraction of the blob's radius off its light's centre.
  A tenth of the radius is chosen, not measured here: real phone photos of bulb rigs have been
  reported to fit with residuals of about 1.4 px RMS on blobs of 12 to 15 px radius, which this
  passes, while wrong ids leave residuals of many pixels, which it refuses.  ``--centroid-sigma
  PX`` replaces the estimate with a given σ.  With 3 LEDs no degree of freedom is left, and there
  is no residual test.
* **position**: the camera below every LED it used by at least ``margin_m`` (the lights face down;
  a fix at or above the LED plane is what wrong ids or a mirrored map give), and every used LED in
  front of the camera and inside its image.
* **size**: each used blob's size against its LED's (``radius_m`` of ``leds.csv``) seen from the
  fix: the equivalent radius √(area / π) within a factor :data:`SIZE_FACTOR` of √(fx·fy) · r / depth.
  A pose too near the lights or too far from them (what three wrong ids fit exactly, with no
  residual left to test) makes every LED's image the wrong size; the factor leaves room for a
  glow around a bulb, a striped blob's dark lines and a tilted disk's foreshortening.
* **gravity**: with ``--imu``, the fix's gravity ``R_wcᵀ (0, 0, −1)`` within
  ``max(`` :data:`GRAVITY_TOL_DEG` ``, 3 σ_tilt)`` of the IMU's.

The σ a fix reports is the larger of the residuals' and the noise floor's (see
:mod:`benchmark.run.locate`), so it is never smaller than the data allow.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from benchmark.core.camera import Camera
from benchmark.core.frames import ImuPrior

RESIDUAL_P = 1e-3          # a good fix is refused by the χ² test this rarely
SHAPE_FRACTION = 0.1       # a blob's centroid model error, per coordinate, as a share of its radius
BELOW_MARGIN_M = 0.1       # the camera at least this far below the LEDs it used (``--margin``)
GRAVITY_TOL_DEG = 10.0     # the fix's gravity against the IMU's, at least this lenient
IMAGE_MARGIN_PX = 2.0      # a used LED's projection may lie this far outside the image
SIZE_FACTOR = 4.0          # a blob's radius within this factor of its LED's seen from the fix


@dataclass(frozen=True)
class Refusal:
    """A failed test: its name (``residual``, ``position``, ``gravity``) and one line of why."""
    test: str
    reason: str


def centroid_sigmas(floors_px: np.ndarray, radii_px: np.ndarray, given_px: float | None = None) -> np.ndarray:
    """Each blob's centroid 1σ per coordinate (px): ``given_px`` where given, else the floor and
    the model term added in quadrature (an unknown floor counts as 0)."""
    if given_px is not None:
        return np.full(len(radii_px), float(given_px))
    floors = np.nan_to_num(np.asarray(floors_px, dtype=float), nan=0.0)
    return np.hypot(floors, SHAPE_FRACTION * np.asarray(radii_px, dtype=float))


def residual_test(residuals_px: np.ndarray, sigmas_px: np.ndarray) -> Refusal | None:
    from scipy.stats import chi2

    r, s = np.asarray(residuals_px, dtype=float), np.asarray(sigmas_px, dtype=float)
    dof = 2 * len(r) - 6
    if dof <= 0:
        return None
    x2 = float(np.sum((r / s) ** 2))
    p = float(chi2.sf(x2, dof))
    if p >= RESIDUAL_P:
        return None
    return Refusal("residual", f"the reprojection residuals do not fit the centroids' uncertainty: "
                               f"chi-square {x2:.3g} over {dof} degrees of freedom (p = {p:.1e} < "
                               f"{RESIDUAL_P:g}; RMS {math.sqrt(np.mean(r ** 2)):.3g} px against σ "
                               f"{math.sqrt(np.mean(s ** 2)):.3g} px): wrong ids, a wrong camera.json or "
                               "leds.csv, or pass --centroid-sigma with your detector's accuracy")


def position_test(cam: Camera, R_wc: np.ndarray, C: np.ndarray, X: np.ndarray,
                  margin_m: float = BELOW_MARGIN_M) -> Refusal | None:
    below = float(np.min(X[:, 2]) - C[2])
    if below < margin_m:
        return Refusal("position", f"the camera is {below:.3f} m below the lowest LED it used (z = "
                                   f"{C[2]:.3f} m, LEDs from z = {np.min(X[:, 2]):.3f} m); a fix needs "
                                   f"at least {margin_m:g} m (--margin): the ids or the map are wrong")
    depth = (X - C) @ R_wc[:, 2]
    uv = cam.project(X, R_wc, C)
    m = IMAGE_MARGIN_PX
    out = (depth <= 0) | (uv[:, 0] < -m) | (uv[:, 0] > cam.width - 1 + m) | \
        (uv[:, 1] < -m) | (uv[:, 1] > cam.height - 1 + m)
    if out.any():
        return Refusal("position", f"{int(out.sum())} of the {len(X)} LEDs used would be outside the "
                                   "camera's view from this pose: the ids or the map are wrong")
    return None


def size_test(cam: Camera, R_wc: np.ndarray, C: np.ndarray, X: np.ndarray, radius_m: np.ndarray,
              area_px: np.ndarray) -> Refusal | None:
    depth = (X - C) @ R_wc[:, 2]
    predicted = math.sqrt(cam.fx * cam.fy) * np.asarray(radius_m, dtype=float) / depth
    seen = np.sqrt(np.asarray(area_px, dtype=float) / math.pi)
    ratio = seen / predicted
    ok = ~np.isfinite(ratio) | ((ratio >= 1 / SIZE_FACTOR) & (ratio <= SIZE_FACTOR))
    if ok.all():
        return None
    k = int(np.argmax(np.abs(np.log(np.where(ok, 1.0, ratio)))))
    return Refusal("size", f"{int((~ok).sum())} of the {len(X)} LEDs used look {ratio[k]:.2g} times the "
                           f"size their radius_m gives from this pose ({seen[k]:.1f} px against "
                           f"{predicted[k]:.1f} px at {depth[k]:.2f} m; at most {SIZE_FACTOR:g} times "
                           "either way): the ids, the map's radius_m or camera.json are wrong")


def gravity_test(R_wc: np.ndarray, imu: ImuPrior | None) -> Refusal | None:
    if imu is None:
        return None
    g_fix = R_wc.T @ np.array([0.0, 0.0, -1.0])
    g_imu = np.asarray(imu.gravity_c, dtype=float) / np.linalg.norm(imu.gravity_c)
    angle = math.degrees(math.acos(float(np.clip(g_fix @ g_imu, -1.0, 1.0))))
    tol = max(GRAVITY_TOL_DEG, 3.0 * math.degrees(imu.tilt_sigma_rad))
    if angle <= tol:
        return None
    return Refusal("gravity", f"the fix's gravity is {angle:.1f} deg from the IMU's (--imu), more than "
                              f"the {tol:g} deg allowed: the ids, the map or --imu are wrong")


def check_fix(cam: Camera, R_wc: np.ndarray, C: np.ndarray, X: np.ndarray, residuals_px: np.ndarray,
              sigmas_px: np.ndarray, radius_m: np.ndarray, area_px: np.ndarray, imu: ImuPrior | None,
              margin_m: float = BELOW_MARGIN_M) -> Refusal | None:
    """The first test the fix fails (position, size, gravity, residual), or None."""
    return (position_test(cam, R_wc, C, X, margin_m) or size_test(cam, R_wc, C, X, radius_m, area_px)
            or gravity_test(R_wc, imu) or residual_test(residuals_px, sigmas_px))
