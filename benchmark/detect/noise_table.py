"""Each blob's centroid noise, measured where it arises: the same frame exposed again and again.

The sensor's noise is applied after the linear radiance layers are composed, so a frame can be
exposed again with other noise draws at the cost of its noise alone.  For every frame the render
exposes the frame's own radiance again (below: how many times, and what else), each exposure
seeded by ``rng(scene seed, "centroid_noise", frame id, k)``, and detects each LED in each exposure with the
dataset's own detector (:func:`benchmark.detect.detect`, oracle ids, the detector settings of
``occbench evaluate``).  What stays fixed is what one camera taking one frame keeps fixed: the
radiance (the frame's rolling-shutter stripe phase included) and the sensor's fixed patterns
(PRNU, DSNU), which are therefore part of a blob's bias, not of its noise.

Only windows around each visible LED are exposed and detected (:meth:`Sensor.capture_windows`
gives those pixels exactly as a whole exposure would), and each window is detected with the frame's
own background, noise and threshold level (``detect(levels=...)``): with the fused noise kernel
the centroid of a window is the centroid that the whole frame's detection finds for the same pixels
(``tests/test_centroid_noise.py``).  An 8-bit photo (JPEG, gamma) is detected window by window as
a small photo, its background mapped from the window: close to, not identical with, the whole
photo's detection.

How: a first-order model, checked and completed by a few exposures
-------------------------------------------------------------------
Exposing every frame K = 200 times (what a σ good to 1/sqrt(2 (K − 1)) = 5 % takes by sampling
alone) cost 9× (ci-small) to 16× (paper-sim) the render's CPU, 80 % of it in the disk fit.  So a
raw frame's noise (:func:`linearised`) is measured in two parts:

1. **The first-order model** (:meth:`FrameNoise.linear`): the window's noise-free exposure
   (:meth:`Sensor.mean_windows`: the mean DN and each pixel's variance — shot noise, read noise,
   rounding; none where clipped) is detected once, with each centroid's derivative G by each
   pixel (``detect(gradients=...)``: the disk fit's by the implicit function theorem, the weighted
   centroid's, the local background's).  The pixels' noise is independent, so the centroid's
   covariance to first order is ``cov_lin = G diag(var) Gᵀ`` — exactly, with no sampling error —
   and the noise-free centroid is the mean to first order.  (tests: for a fifth of the sensor's
   noise the detector's centroid moves by G ε to 1 %.)
2. **The rest, by exposures** (:func:`control_pool`).  At the sensor's real noise the detector is
   not quite linear (a pixel crossing the threshold changes the blob's box, hence the pixels it
   fits): the model alone comes out some 7 % low in σ on ci-small (up to 25 % on a blob).  So a
   few exposures are detected as before and each compared with the model's prediction G ε_k for
   the same pixels: ``cov = cov_lin + Δ``, Δ = cov(centroids) − cov(predictions), and the bias
   from the mean of ``centroid − prediction``.  That is an unbiased estimate of the detector's
   full covariance (the prediction is a control variate of known covariance) whose error is that
   of the nonlinear part alone.  Δ and the bias's offset from the noise-free centroid are pooled
   per LED over its pose's frames (the same LED seen from the same place; the frames differ in
   the stripes' phase and which neighbours are lit), and each LED gets :data:`CONTROL_DOF`
   degrees of freedom over the pose (:func:`control_counts`: 1 + ceil(7 / n) exposures, at least
   :data:`CONTROL_MIN`, in each of the n frames it is lit in; every window is still exposed, so that the peak is the
   frame's, but only those LEDs detected).  On ci-small (pose 0's first frame, 4 blobs, against
   200 plain exposures, whose own error is 5 %) σ comes out 0.99 ± 0.03 of the plain σ, 7 % rms
   over the blobs' axes, as with 8 exposures in each frame before the pooling
   (tests/test_centroid_noise.py); on paper-sim (pose 0, frames 0 and 6, 12 blobs) 1.01 ± 0.01,
   6 % rms, against 5 % with 8 exposures in every frame (the plain σ's own error is 5 %).  The frame's levels (background, noise, peak, stripe axis)
   come from :func:`benchmark.detect.frame_levels`: what a whole detection sets, without its fits.

   Cost (``python -m benchmarks noise SCENE --poses 2``, CPU seconds of the render per pose with
   the table over without it, on the shared 2-core machine, each side the quicker of two runs):
   paper-sim 1.21, paper-exp-realistic 2.78 (1.24 and 4.62 in the same session with 16 plain
   exposures in every frame of a photo and the disk fit through scipy's ``least_squares``); one
   run each, beforehand: ci-small 1.06, office-panels 1.33.  What remains is the exposures' disk fits (LM;
   a fit warm-started from the noise-free one stops elsewhere, by up to 1.7 σ on ci-small: not
   the detector's own noise) and each window's noise-free detection with its gradient.

An ISP (Bayer, a tone curve, JPEG) makes the pixels' noise neither independent nor additive, and
a panel's line centroid (``shape_model == 'any'``) is not the disk fit whose gradient the model
has: such a frame is measured by plain exposures, :data:`PLAIN_DOF` degrees of freedom per LED
and pose (:func:`control_counts`; panels detected without the disk fits that their centre does
not use, :func:`benchmark.detect.line_centres`), each LED's covariance pooled over the frames of
its pose (:func:`pool_pose`; paper-exp-realistic and the other photo scenes, office-panels), with
the detector settings of the scene's evaluation (:func:`benchmark.detect.params.detect_params`).
Why not the first-order model through the ISP: on a photo it explains too little.  The detector's
gradient by each grey pixel of the decoded photo, applied to each exposure's own decoded pixels
(so JPEG's loss included), predicts a centroid shift that correlates 0.5 to 0.95 with the
detector's and has 0.25 to 0.6 of its σ (paper-exp-realistic, pose 0's 9-LED frame, 100
exposures; the same with the gradient taken at a noisy exposure, and with the edge fit's first
pass at the last pass's tolerance).  The rest is the edge fit's: a photo's blob is fitted on
bands around its edge (:func:`benchmark.detect.measure._fit_edge`), a step per line that a
tone-mapped, compressed edge does not follow exactly, so which pixels the band holds moves the
centre.  As a control variate such a prediction would save most blobs about a quarter of their
exposures (the variance of cov(x) − cov(prediction) over that of cov(x): 0.75 typically, 0.26
for the best-predicted axis), and its own covariance would have to be sampled too.
``OCCBENCH_CENTROID_EXPOSURES`` sets the number of exposures per frame of either method (the
dataset's manifest records it in ``meta.centroid_noise``, with a hash of this code: the table is
its own product, so that a dataset rendered before it existed, or by other code of it, is
completed by a rerun of ``occbench render`` without its images being rendered afresh).

Never singular
--------------
The bound inverts each blob's covariance, so a singular one (ρ = ±1, or σ = 0) claims a blob
known exactly along some direction: a bound too small to beat, a confident wrong answer.  The
table used to hold such rows (ci-small at ¼ scale: pose 3's 9-LED frame, LED 7, ρ = −1 and
σ_v 0.011 px for a blob whose centroid scatters by 1.5 px over 200 exposures).  The cause was
the control variate outside its model's range: that dim, striped blob's first-order model gave
σ_v 3.5 px, more than twice what the detector does, and with the LED's 8 exposures the sampling
error of Δ = cov(centroids) − cov(predictions), of the size of cov(predictions), left
``cov_lin + Δ`` indefinite; its negative eigenvalue clipped to zero, it came out singular.  Now:

- a blob whose model's σ reaches :data:`LINEAR_MAX_SIGMA_PX` (half a pixel) on an axis in its
  frame, where exposures move pixels across the threshold, is not linearised: it gets
  :data:`PLAIN_DOF` + 1 plain exposures of that frame (σ to 10 %), its row their statistics
  (:func:`model_in_range`; on that LED 0.76 and 0.93 of the 200 exposures' σ's, ρ 0.20 against
  0.34; two blobs of ci-small at ¼ scale, none at full scale nor in paper-sim's pose 0, whose
  largest model σ is 0.012 px);
- where the pooled control variate still leaves some frame's ``cov_lin + Δ`` under half its model
  in some direction (:func:`_model_explains`), the same exposures' plain covariance, pooled over
  the pose, replaces it (:func:`_plain_pool`; 3 of the 50 other rows of ci-small at ¼ scale, none
  at full scale nor in paper-sim's pose 0: their rows are unchanged);
- every covariance is written positive definite (:func:`covariance_stats`): σ at least
  :data:`MIN_SIGMA_PX`, and |ρ| at most ν/(ν + 1) for an estimate of ν degrees of freedom
  (exposures that moved u and v together in every one, for instance): the correlation those
  exposures would give pooled with one more of the same σ's and uncorrelated axes.  The σ's are
  kept, so the covariance grows nowhere along an axis, and its off-diagonal moves by at most
  |c|/(ν + 1), less than its own sampling error σ_u σ_v √((1 + ρ²)/ν): no more than the data
  leave open.  No row of ci-small's, paper-sim's, paper-exp's, paper-exp-realistic's or
  office-panels' tables as rendered before is beyond that cap (the largest |ρ|, 0.90 in
  office-panels, has at least 48 degrees of freedom: a cap of 48/49).

:func:`read_table` refuses what the bound could not trust, naming the row and column
(:func:`check_table`).

Each LED's row has its centroid covariance (``sigma_u_px, sigma_v_px, rho``), its bias, the mean
centroid minus the projected centre of ``truth/led_pixels.csv`` (``bias_u_px, bias_v_px``), and
the exposures in which it was detected (``n_exposures``).  LEDs switched on but not visible, or
detected in fewer than :data:`MIN_DETECTED` of the exposures, get a row with NaN statistics: every
frame has rows, which is how a resumed render knows what is done.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import pandas as pd

from benchmark.core.camera import Camera
from benchmark.core.frames import Pose, visible
from benchmark.core.seeds import rng
from benchmark.scene import Scene
from benchmark.scene.solids import occluded
from benchmark.world.geometry import led_map

#: degrees of freedom, per LED and pose, of plain exposures (a photo pipeline's frames, panels),
#: pooled over the pose's frames (:func:`control_counts`, :func:`pool_pose`): σ to
#: 1/sqrt(2 · 48) = 10 % whatever the scene's frames per pose (office-panels: one, so 49
#: exposures; paper-exp-realistic: seven, 8 to 49 exposures per frame)
PLAIN_DOF = 48
#: degrees of freedom, per LED and pose, of the exposures beside the first-order model
#: (:func:`control_counts`, :func:`control_pool`): σ to about 4 % (module docstring)
CONTROL_DOF = 7
#: ... and at least this many exposures in each frame: with 2 in each of paper-sim's 7 frames the
#: pooled σ came out 3 % high on average and 6 % off per blob (against 200 plain exposures; 3: 1 %
#: and 4 %, as 14 degrees of freedom did; 8 in every frame, before the pooling: 1 %)
CONTROL_MIN = 3
ENV = "OCCBENCH_CENTROID_EXPOSURES"
#: a blob detected in fewer of the exposures than this fraction has no statistics (NaN)
MIN_DETECTED = 0.5
#: the first-order model's σ (px, its larger axis) from which a frame's blob is measured by plain
#: exposures instead (:func:`model_in_range`): a shift of half a pixel in a typical exposure
#: moves pixels across the threshold, outside the range of the detector's derivative
LINEAR_MAX_SIGMA_PX = 0.5
#: the least σ written (px): a blob that every exposure put on the same spot (one wholly
#: clipped, say) has a noise below the centroid's resolution, not none
MIN_SIGMA_PX = 1e-6
#: window margin around the LED's projected disk: px, and a fraction of its radius
MARGIN_PX, MARGIN_REL = 8, 0.5
TABLE = "truth/centroid_noise.csv"
#: a pose's rows while the render runs (dot-prefixed: work in progress, not a dataset file; merged
#: into TABLE and removed at the end)
PART = "truth/.centroid_noise_{}_pose_{:04d}.csv"
COLUMNS = ["frame_id", "led_id", "sigma_u_px", "sigma_v_px", "rho", "bias_u_px", "bias_v_px",
           "n_exposures"]
TYPES = {"frame_id": "int", "led_id": "int", "n_exposures": "int"}


def exposure_count() -> int | None:
    """Exposures per frame where ``OCCBENCH_CENTROID_EXPOSURES`` is set (an integer >= 3; the
    dataset's producer records it, so that no dataset mixes two), else None: linearised where
    the output allows (:func:`uses_exposures`)."""
    raw = os.environ.get(ENV, "").strip()
    if not raw:
        return None
    if not raw.isdigit() or int(raw) < 3:
        from benchmark.core.exceptions import UsageError
        raise UsageError(f"{ENV}={raw!r}: must be an integer of at least 3 (exposures per frame)")
    return int(raw)


# ------------------------------------------------------------------------------------ windows
def windows(camera: Camera, pose: Pose, leds, ids: Sequence[int], spec) -> list[tuple[int, int, int, int]]:
    """(y0, y1, x0, x1) per LED id: its projected disk, a margin, the blooming reach along the
    readout, aligned to the ISP's blocks (2 px for a Bayer mosaic, 16 for JPEG), clipped to the frame."""
    from benchmark.sensor import BLOOM_STEPS
    out = []
    t = np.linspace(0.0, 2 * math.pi, 32, endpoint=False)
    align = 16 if spec.output == "jpeg" else 2 if spec.bayer else 1
    for i in ids:
        j = int(np.flatnonzero(leds.ids == i)[0])
        r = float(leds.radius_m[j])
        rim = leds.positions[j] + r * np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], axis=1)
        uv = camera.project(rim, pose.R_wc, pose.C)
        (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
        m = MARGIN_PX + MARGIN_REL * 0.5 * max(u1 - u0, v1 - v0)
        bloom = BLOOM_STEPS if spec.blooming else 0        # a streak's reach
        mu, mv = m + (bloom if spec.readout == "columns" else 0), m + (bloom if spec.readout == "rows" else 0)
        x0 = max(0, int(math.floor(u0 - mu)) // align * align)
        y0 = max(0, int(math.floor(v0 - mv)) // align * align)
        x1 = min(camera.width, -(-int(math.ceil(u1 + mu + 1)) // align) * align)
        y1 = min(camera.height, -(-int(math.ceil(v1 + mv + 1)) // align) * align)
        out.append((y0, y1, x0, x1))
    return out


def _gray_peak(crops: Sequence[np.ndarray], black: float) -> float:
    """The peak above black (DN) of images as the detector measures it (float32, grey)."""
    from benchmark.detect import to_gray
    return max((float(to_gray(c).max() - np.float32(black)) for c in crops), default=-np.inf)


# -------------------------------------------------------------------------------- one frame
class FrameNoise:
    """Detects one frame's LEDs in windows of its exposures, as its whole frame is detected."""

    def __init__(self, scene: Scene, sensor, pose: Pose, active: Sequence[int], image: np.ndarray):
        from benchmark.detect.params import detect_params
        from benchmark.sensor import photometric_calibration
        self.scene, self.sensor, self.pose = scene, sensor, pose
        self.camera = Camera.from_spec(scene.camera, scene.render.scale)
        self.leds = led_map(scene)
        spec = scene.camera.sensor
        self.spec = spec
        cam, leds = self.camera, self.leds
        vis = visible(cam, pose, leds) & ~occluded(scene, pose, leds)
        uv = cam.project(leds.positions, pose.R_wc, pose.C)
        self.active = [int(i) for i in active]
        self.expected = {int(leds.ids[i]): (float(uv[i, 0]), float(uv[i, 1])) for i in self.active if vis[i]}
        self.ids = list(self.expected)
        photometric = photometric_calibration(scene.camera, scene.render.scale)
        self.kw = dict(black_level=float(photometric["black_level_dn"]),
                       saturation_dn=photometric["saturation_dn"], mode="oracle",
                       row_time_s=cam.row_time_s, modulation=scene.leds.modulation,
                       params=detect_params(scene))
        self.boxes = windows(cam, pose, leds, self.ids, spec)
        self.levels = self._frame_levels(image) if self.ids else {}

    def _frame_levels(self, image: np.ndarray) -> dict:
        """The whole frame's background, noise, stripe axis, and its peak outside the windows."""
        from benchmark.detect import frame_levels
        lv = frame_levels(image, self.camera, self.leds, **self.kw)
        if "axis" not in lv:       # (no blob at all: the readout's axis, as stripes would have it)
            lv["axis"] = 0 if self.spec.readout == "rows" else 1
        lv["outside_peak"] = self._outside_peak(image)
        return lv

    def _outside_peak(self, image: np.ndarray) -> float:
        """The peak above black of the frame with its windows zeroed (as the detector measures a
        peak); an unsigned mono frame's by a masked maximum, without a copy of the frame."""
        if image.ndim == 2 and image.dtype in (np.uint8, np.uint16):
            mask = np.full(image.shape, 255, np.uint8)
            for y0, y1, x0, x1 in self.boxes:
                mask[y0:y1, x0:x1] = 0
            top = cv2.minMaxLoc(image, mask)[1] if mask.any() else 0.0   # (≥ the windows' zeros)
            return float(np.float32(top) - np.float32(self.kw["black_level"]))
        rest = np.array(image, copy=True)
        for y0, y1, x0, x1 in self.boxes:
            rest[y0:y1, x0:x1] = 0
        return _gray_peak([rest], self.kw["black_level"])

    def exposure(self, radiance: np.ndarray, g: np.random.Generator,
                 sel: Sequence[int] | None = None) -> list:
        """The windows of one exposure, as the dataset's image file would hold them: those of
        ``sel`` (indices of ``self.ids``; default all; the others None)."""
        from benchmark.sensor import decode, encode, needs_isp
        idx = range(len(self.boxes)) if sel is None else list(sel)
        boxes = [self.boxes[j] for j in idx]
        crops = self.sensor.capture_windows([radiance[y0:y1, x0:x1] for y0, y1, x0, x1 in boxes],
                                            [(y0, x0) for y0, _, x0, _ in boxes], g)
        if needs_isp(self.spec):      # through the file, as the detector sees it (JPEG's loss)
            crops = [decode(encode(c, self.spec)) for c in crops]
        out: list = [None] * len(self.boxes)
        for j, c in zip(idx, crops):
            out[j] = c
        return out

    def linear(self, radiance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(covariance (n_leds, 2, 2), centroid (n_leds, 2)) of each LED's centroid, to first
        order in the pixels' noise: the noise-free exposure of its window
        (:meth:`Sensor.mean_windows`) detected as the frame is, with the centroid's derivative
        by each pixel (``detect(gradients=...)``), and Σ = Gᵀ diag(var) G over the pixels (their
        noise is independent).  NaN where the noise-free window shows no blob for the LED."""
        from benchmark.detect import detect
        means = self.sensor.mean_windows([radiance[y0:y1, x0:x1] for y0, y1, x0, x1 in self.boxes],
                                         [(y0, x0) for y0, _, x0, _ in self.boxes])
        cov = np.full((len(self.ids), 2, 2), np.nan)
        mean = np.full((len(self.ids), 2), np.nan)
        self.lin: list = [None] * len(self.ids)         # (the window's mean, G, the crop's box)
        for j, (lid, (y0, _, x0, _), (dn, var)) in enumerate(zip(self.ids, self.boxes, means)):
            exp = {k: (u - x0, v - y0) for k, (u, v) in self.expected.items()}
            grads: list = []
            d = detect(dn, self.camera, self.leds, expected=exp, levels=self.levels, gradients=grads,
                       **self.kw)
            hit = np.flatnonzero(d.led_id == lid)
            if not hit.size:
                continue
            (cx, cy), G = grads[hit[0]]
            h, w = G.shape[1:]
            v = var[cy:cy + h, cx:cx + w]
            cov[j] = np.einsum("aij,ij,bij->ab", G, v, G)
            mean[j] = d.u[hit[0]] + x0, d.v[hit[0]] + y0
            self.lin[j] = (dn[cy:cy + h, cx:cx + w], G, (slice(cy, cy + h), slice(cx, cx + w)))
        return cov, mean

    def predicted(self, crops: Sequence[np.ndarray], sel: Sequence[int] | None = None) -> np.ndarray:
        """(n_leds, 2) the centroid shifts that the first-order model (:meth:`linear`, called
        first) predicts for an exposure's windows: G · (pixels − their mean); NaN where none, or
        not in ``sel`` (indices of ``self.ids``; default all)."""
        out = np.full((len(self.ids), 2), np.nan)
        for j in range(len(self.ids)) if sel is None else sel:
            if self.lin[j] is not None:
                m, G, box = self.lin[j]
                out[j] = np.einsum("aij,ij->a", G, crops[j][box].astype(np.float64) - m)
        return out

    def centroids(self, crops: Sequence[np.ndarray], sel: Sequence[int] | None = None) -> np.ndarray:
        """(n_leds, 2) centroids (frame pixels) of each LED in its window; NaN where not found,
        or not in ``sel`` (indices of ``self.ids``; default all: every window still sets the
        peak, as in the whole frame)."""
        lv = dict(self.levels)
        if self.spec.output != "jpeg":            # (a photo maps its own background)
            lv["peak"] = max(lv["outside_peak"], _gray_peak(crops, self.kw["black_level"]))
        out = np.full((len(self.ids), 2), np.nan)
        for j in range(len(self.ids)) if sel is None else sel:
            lid, (y0, _, x0, _), c = self.ids[j], self.boxes[j], crops[j]
            exp = {k: (u - x0, v - y0) for k, (u, v) in self.expected.items()}
            d = self._detect(c, exp, lv)
            hit = np.flatnonzero(d.led_id == lid)
            if hit.size:
                out[j] = d.u[hit[0]] + x0, d.v[hit[0]] + y0
        return out

    def _detect(self, crop: np.ndarray, expected: dict, levels: dict):
        """The detector's ids and centres in a window; for panels (``shape_model == 'any'``)
        without the disk fits that their centres do not use (:func:`benchmark.detect.line_centres`:
        the same numbers)."""
        from benchmark.detect import detect, line_centres
        if self.kw["params"].shape_model != "disk":
            d = line_centres(crop, self.camera, self.leds, expected=expected, levels=levels, **self.kw)
            if d is not None:
                return d
        return detect(crop, self.camera, self.leds, expected=expected, levels=levels, **self.kw)


def linearised(spec, params=None) -> bool:
    """Whether a frame's noise is measured with the first-order model as a control variate
    (:func:`control_pool`): where the pixels' noise is independent and additive (a raw frame) and
    the detector's gradient is its centroid's (``detect(gradients=...)``: the disk fit's).  An ISP
    (Bayer, a tone curve, JPEG) mixes and bends the noise, and a panel's centre is its line
    centroid (``params.shape_model == 'any'``, :mod:`benchmark.detect.shapes`), not the disk
    fit's, and no smooth function of the pixels at the noise's scale (a pixel crossing its line's
    plateau level moves the line's gain by a step): there the exposures alone measure it,
    pooled over the pose (:func:`pool_pose`)."""
    from benchmark.sensor import needs_isp
    return not needs_isp(spec) and (params is None or params.shape_model == "disk")


def control_counts(frames, dof: int = CONTROL_DOF) -> dict[int, int]:
    """Exposures per frame for each LED id lit in ``frames`` (one pose's): ``1 + ceil(dof / n)``
    (at least :data:`CONTROL_MIN`) for an LED lit in n of them, so that what the exposures measure has at least ``dof`` degrees
    of freedom pooled over the pose (:func:`control_pool`: the nonlinear part beside the
    first-order model, :data:`CONTROL_DOF`; :func:`pool_pose`: plain exposures,
    :data:`PLAIN_DOF`)."""
    from collections import Counter
    lit = Counter(int(i) for fr in frames for i in fr.active)
    return {i: max(CONTROL_MIN, 1 + math.ceil(dof / n)) for i, n in lit.items()}


def measure_frame(scene: Scene, sensor, frame, radiance: np.ndarray, dn: np.ndarray, data: bytes,
                  exposures: int | None = None, pose_frames: Sequence | None = None) -> list[dict]:
    """The rows of ``truth/centroid_noise.csv`` for one frame (a ``pipeline.FramePlan``), before
    its pose's pooling (:func:`pose_rows`): ``radiance`` is its composed radiance, ``dn`` the
    sensor's output and ``data`` the image file written (the detector's frame levels come from
    the image as a reader decodes it).  ``exposures``: that many exposures of every LED (default
    :func:`exposure_count`; else, where :func:`linearised`, :func:`control_counts` over
    ``pose_frames``, the frames of its pose (default: this one alone), beside the first-order
    model; else plain exposures alone, :data:`PLAIN_DOF` degrees of freedom per LED and pose).
    A blob outside its first-order model's range (:func:`model_in_range`) gets plain exposures
    of this frame instead, :data:`PLAIN_DOF` + 1 (or ``exposures``), and its row is theirs."""
    from benchmark.detect.params import detect_params
    from benchmark.sensor import decode
    linear = linearised(scene.camera.sensor, detect_params(scene))
    K = exposure_count() if exposures is None else int(exposures)
    image = dn if dn.ndim == 2 and scene.camera.sensor.output != "jpeg" else decode(data)
    fn = FrameNoise(scene, sensor, frame.pose, frame.active, image)
    centres = [fn.expected[i] for i in fn.ids]
    if K is None:
        per = control_counts(pose_frames or [frame], CONTROL_DOF if linear else PLAIN_DOF)
        counts = np.array([per[i] for i in fn.ids], dtype=int)
    else:
        counts = np.full(len(fn.ids), K, dtype=int)
    plain = np.zeros(len(fn.ids), bool)
    if linear:
        cov, mean = fn.linear(radiance) if fn.ids else (np.zeros((0, 2, 2)), np.zeros((0, 2)))
        plain = ~model_in_range(cov)
        counts[plain] = PLAIN_DOF + 1 if K is None else K     # (this frame's blob alone: unpooled)
    Kf = int(counts.max(initial=0))
    samples, pred = np.full((Kf, len(fn.ids), 2), np.nan), np.full((Kf, len(fn.ids), 2), np.nan)
    for k in range(Kf):
        g = rng(scene.seed, "centroid_noise", frame.frame_id, k)
        sel = np.flatnonzero(k < counts)           # (the LEDs that still want exposures)
        # every window of a raw frame (the peak is the frame's); a photo maps its own background
        crops = fn.exposure(radiance, g, sel if scene.camera.sensor.output == "jpeg" else None)
        samples[k] = fn.centroids(crops, sel)
        if linear:
            pred[k] = fn.predicted(crops, sel)
    if not linear:         # (marked: pooled over the pose by pose_rows)
        return [{**r, "_plain": True}
                for r in rows(frame.frame_id, fn.active, fn.ids, centres, samples, counts, pooled=True)]
    done = {lid: blob_stats(samples[:counts[j], j], centres[j]) for j, lid in enumerate(fn.ids) if plain[j]}
    cvs = {lid: dict(cov=cov[j], c0=mean[j], xy=samples[:counts[j], j], pred=pred[:counts[j], j],
                     centre=centres[j]) for j, lid in enumerate(fn.ids) if not plain[j]}
    return [{"frame_id": int(frame.frame_id), "led_id": int(i), **done.get(int(i), _NAN_ROW),
             **({"_cv": cvs[int(i)]} if int(i) in cvs else {})} for i in fn.active]


def model_in_range(cov: np.ndarray) -> np.ndarray:
    """Per LED, whether its first-order covariance (n, 2, 2; :meth:`FrameNoise.linear`) is within
    the model's range, σ under :data:`LINEAR_MAX_SIGMA_PX` on both axes; NaN (no blob in the
    noise-free window) counts as in range, and gets its NaN row from :func:`control_pool`.
    Measured: 2.2 and 3.5 px on the two blobs of ci-small at ¼ scale where the model failed
    (the detector's own σ 1.1 and 1.5 px: :func:`_model_explains`), at most 0.14 px on the others
    and 0.012 px at full scale."""
    var = np.diagonal(np.asarray(cov, dtype=float), axis1=1, axis2=2)
    return ~(np.nan_to_num(var, nan=0.0) >= LINEAR_MAX_SIGMA_PX ** 2).any(axis=1)


def rows(frame_id: int, active: Sequence[int], ids: Sequence[int], centres: Sequence[tuple[float, float]],
         samples: np.ndarray, counts: Sequence[int] | None = None, pooled: bool = False) -> list[dict]:
    """Per active LED: the statistics of its (K, 2) centroid samples, the first ``counts[j]`` of
    them (default all; NaN rows for the others); ``pooled`` as :func:`blob_stats`'s."""
    K = len(samples)
    stats = {lid: blob_stats(samples[:K if counts is None else counts[j], j], c, pooled)
             for j, (lid, c) in enumerate(zip(ids, centres))}
    return [{"frame_id": int(frame_id), "led_id": int(i), **stats.get(int(i), _NAN_ROW)} for i in active]


_NAN_ROW = dict(sigma_u_px=np.nan, sigma_v_px=np.nan, rho=np.nan, bias_u_px=np.nan, bias_v_px=np.nan,
                n_exposures=0)


def control_pool(cvs: Sequence[dict]) -> list[dict]:
    """One LED's centroid covariance and bias in each of its pose's frames, the first-order model
    as a control variate, its nonlinear part pooled over the frames.

    Each ``cv`` (a frame): ``cov`` = G diag(var) Gᵀ, the exact covariance of the model's
    prediction G ε of an exposure's centroid shift; ``c0`` the noise-free window's centroid;
    ``xy`` (K, 2) the detector's centroids of K exposures and ``pred`` (K, 2) the predictions
    G ε_k of the same exposures; ``centre`` the projected centre.  The frame's covariance is
    ``cov + Δ``, Δ = cov(xy) − cov(pred) (sample covariances of the same draws), pooled over the
    frames as Σ (n_f − 1) Δ_f / Σ (n_f − 1): unbiased where Δ is the same in every frame, and its
    error is that of the detector's nonlinear part alone (a pixel crossing the threshold changes
    the blob's box, so the pixels fitted), a small part: a far smaller error than the same
    exposures' plain sample covariance (tests/test_centroid_noise.py; the module docstring).  The
    frames of a pose see the LED from the same place through the same lens; they differ in the
    stripes' phase and in which neighbours glow beside it.  The bias: ``c0`` plus the pooled
    mean of ``xy − pred − c0``, minus the projected centre.  Where ``cov + Δ`` of some frame is
    not at least half its model's covariance in every direction (:func:`_model_explains`: the
    model is no control there), the same exposures' plain statistics (:func:`_plain_pool`).  A
    frame that detected the LED in fewer than 2 or :data:`MIN_DETECTED` of its exposures, or an
    LED with fewer than 2 degrees of freedom over the pose: NaN rows."""
    acc, dof, offs, good, ns = np.zeros((2, 2)), 0, [], [], []
    for cv in cvs:
        x, p = cv["xy"], cv["pred"]
        ok = np.isfinite(x).all(axis=1) & np.isfinite(p).all(axis=1)
        n = int(ok.sum())
        ns.append(n)
        good.append(n >= max(2, MIN_DETECTED * len(x)) and bool(np.all(np.isfinite(cv["cov"])))
                    and bool(np.all(np.isfinite(cv["c0"]))))
        if good[-1]:
            acc += (n - 1) * (np.cov(x[ok].T, ddof=1) - np.cov(p[ok].T, ddof=1))
            dof += n - 1
            offs.append(x[ok] - p[ok] - cv["c0"])
    if dof < 2:
        return [{**_NAN_ROW, "n_exposures": n} for n in ns]
    if not all(_model_explains(cv["cov"], cv["cov"] + acc / dof) for cv, g in zip(cvs, good) if g):
        return _plain_pool(cvs, good, ns)
    off = np.concatenate(offs).mean(axis=0)
    out = []
    for cv, g, n in zip(cvs, good, ns):
        if not g:
            out.append({**_NAN_ROW, "n_exposures": n})
            continue
        m = cv["c0"] + off
        out.append(dict(**covariance_stats(cv["cov"] + acc / dof, dof),
                        bias_u_px=float(m[0] - cv["centre"][0]), bias_v_px=float(m[1] - cv["centre"][1]),
                        n_exposures=n))
    return out


def _model_explains(cov_lin: np.ndarray, S: np.ndarray) -> bool:
    """Whether a frame's control-variate covariance ``S`` (``cov_lin + Δ``) keeps at least half
    of the first-order model's ``cov_lin`` in every direction (the least generalised eigenvalue
    of S against cov_lin at least ½), the model itself positive definite.  The model is the
    detector's derivative: where it holds, the detector's covariance is the model's give or take
    its nonlinear part (measured, 60 exposures of each blob against its model, pose 0 to 3: the
    least generalised eigenvalue 0.72 to 1.6 over ci-small's 52 blobs, the largest up to 2.3;
    at ¼ of its scale 0.58 and up); a detector that moves far less than its derivative says
    (at ¼ scale 0.17 and 0.24: two dim, striped blobs whose model gave σ_v 3.5 and 2.2 px for
    1.4 and 1.1 px) is outside the model's range, and there Δ's sampling error, of the size of
    cov(pred), made ``cov + Δ`` indefinite: clipped to positive, it had come out singular (ρ = ±1,
    σ_v 0.011 px).  Judged on the pooled Δ (≥ :data:`CONTROL_DOF` degrees of freedom), a blob
    within the model's range can fail it by chance: it is then measured as well, if less
    precisely, by the plain covariance."""
    try:
        L = np.linalg.cholesky(cov_lin)
    except np.linalg.LinAlgError:
        return False
    Li = np.linalg.inv(L)
    return bool(np.linalg.eigvalsh(Li @ S @ Li.T)[0] >= 0.5)


def _plain_pool(cvs: Sequence[dict], good: Sequence[bool], ns: Sequence[int]) -> list[dict]:
    """:func:`control_pool`'s rows where the model is no control: the exposures' own within-frame
    covariance pooled over the pose's frames (as :func:`pool_pose`), each frame's bias the mean
    of its centroids minus the projected centre."""
    acc, dof = np.zeros((2, 2)), 0
    for cv, g in zip(cvs, good):
        if g:
            x = cv["xy"][np.isfinite(cv["xy"]).all(axis=1) & np.isfinite(cv["pred"]).all(axis=1)]
            acc += (len(x) - 1) * np.cov(x.T, ddof=1)
            dof += len(x) - 1
    out = []
    for cv, g, n in zip(cvs, good, ns):
        if not g:
            out.append({**_NAN_ROW, "n_exposures": n})
            continue
        x = cv["xy"][np.isfinite(cv["xy"]).all(axis=1) & np.isfinite(cv["pred"]).all(axis=1)]
        m = x.mean(axis=0)
        out.append(dict(**covariance_stats(acc / dof, dof), bias_u_px=float(m[0] - cv["centre"][0]),
                        bias_v_px=float(m[1] - cv["centre"][1]), n_exposures=n))
    return out


def control_stats(cov_lin: np.ndarray, c0: np.ndarray, xy: np.ndarray, pred: np.ndarray,
                  centre: tuple[float, float]) -> dict:
    """:func:`control_pool` of one frame alone."""
    return control_pool([dict(cov=cov_lin, c0=c0, xy=xy, pred=pred, centre=centre)])[0]


def pose_rows(rows_: list[dict]) -> list[dict]:
    """A pose's rows (:func:`measure_frame`'s) as its part stores them: the control variates
    pooled per LED over the pose's frames (:func:`control_pool`); plain exposures' covariances
    pooled so (:func:`pool_pose`)."""
    by_led: dict[int, list[int]] = {}
    for k, r in enumerate(rows_):
        if "_cv" in r:
            by_led.setdefault(int(r["led_id"]), []).append(k)
    out = [{c: r[c] for c in COLUMNS} for r in rows_]
    for ks in by_led.values():
        for k, st in zip(ks, control_pool([rows_[k]["_cv"] for k in ks])):
            out[k].update(st)
    if any(r.get("_plain") for r in rows_):
        out = pool_pose(out)
    return out


def blob_stats(xy: np.ndarray, centre: tuple[float, float], pooled: bool = False) -> dict:
    """σ_u, σ_v, ρ and the bias of (K, 2) samples (NaN rows: not detected in 3 of them, or in
    fewer than :data:`MIN_DETECTED`); ``pooled``: the sample's own σ's and ρ, which
    :func:`pool_pose` pools and makes positive definite once, with the pose's degrees of
    freedom."""
    ok = np.isfinite(xy).all(axis=1)
    n = int(ok.sum())
    if n < max(3, MIN_DETECTED * len(xy)):
        return {**_NAN_ROW, "n_exposures": n}
    x = xy[ok]
    m = x.mean(axis=0)
    return dict(**covariance_stats(np.cov(x.T, ddof=1), None if pooled else n - 1),
                bias_u_px=float(m[0] - centre[0]), bias_v_px=float(m[1] - centre[1]), n_exposures=n)


def covariance_stats(S: np.ndarray, dof: int | None) -> dict:
    """``sigma_u_px, sigma_v_px, rho`` of a 2×2 covariance ``S`` (positive semi-definite) estimated
    with ``dof`` degrees of freedom, never singular as written (module docstring, "Never
    singular"): σ at least :data:`MIN_SIGMA_PX`, and |ρ| at most ``dof / (dof + 1)``, the
    correlation of perfectly correlated samples pooled with one more sample of the same σ's and
    uncorrelated axes, a change of the covariance's off-diagonal under its own sampling error.
    ``dof`` None: ``S`` as it is, for pooling (:func:`blob_stats`)."""
    su, sv = math.sqrt(max(float(S[0, 0]), 0.0)), math.sqrt(max(float(S[1, 1]), 0.0))
    if dof is None:
        return dict(sigma_u_px=su, sigma_v_px=sv, rho=float(S[0, 1]) / (su * sv) if su > 0 and sv > 0 else 0.0)
    # (an axis below the floor is rounding, whose correlation with the other means nothing)
    rho = float(S[0, 1]) / (su * sv) if min(su, sv) >= MIN_SIGMA_PX else 0.0
    cap = dof / (dof + 1)
    return dict(sigma_u_px=max(su, MIN_SIGMA_PX), sigma_v_px=max(sv, MIN_SIGMA_PX),
                rho=min(max(rho, -cap), cap))


def pool_pose(rows_: list[dict]) -> list[dict]:
    """The rows of one pose measured by plain exposures (a photo pipeline's, or panels') with each
    LED's covariance pooled over the pose's
    frames: ``Σ (n_f − 1) S_f / Σ (n_f − 1)`` over the frames f that detected it (each frame keeps
    its own bias).  The frames of a pose see each LED from the same place through the same lens,
    so its blob is the same up to the stripes' phase and its neighbours' glow; pooling trades that
    small difference for a σ good to 1/sqrt(2 Σ (n_f − 1)) (:func:`control_counts` makes that
    sum at least :data:`PLAIN_DOF`, 48: 10 %)."""
    acc: dict[int, list] = {}
    for r in rows_:
        if r["n_exposures"] >= 3 and np.isfinite(r["sigma_u_px"]):
            su, sv, c = r["sigma_u_px"], r["sigma_v_px"], r["rho"] * r["sigma_u_px"] * r["sigma_v_px"]
            a = acc.setdefault(int(r["led_id"]), [np.zeros((2, 2)), 0])
            a[0] += (r["n_exposures"] - 1) * np.array([[su * su, c], [c, sv * sv]])
            a[1] += r["n_exposures"] - 1
    out = []
    for r in rows_:
        a = acc.get(int(r["led_id"]))
        if a is None or not np.isfinite(r["sigma_u_px"]):
            out.append(r)
            continue
        out.append({**r, **covariance_stats(a[0] / a[1], a[1])})
    return out


def part_bytes(rows_: list[dict]) -> bytes:
    from benchmark.data.files import csv_bytes
    return csv_bytes(pd.DataFrame(rows_, columns=COLUMNS))


def pose_part(pose_id: int, rows_: list[dict]) -> dict[str, bytes]:
    """The work file of one pose's rows (:func:`measure_frame`'s), as a render task returns it
    ({name: bytes}): the one place that names and encodes a pose's part, its rows pooled over the
    pose first (:func:`pose_rows`)."""
    return {part_name(pose_id): part_bytes(pose_rows(rows_))}


# ------------------------------------------------------------------------ the dataset's table
#: the code whose output the table is (its own producer: a dataset's images stay valid when only
#: this changes, and an older dataset is completed, not rendered afresh)
NOISE_MODULES = ("detect", "sensor")


def producer() -> dict:
    """What makes ``truth/centroid_noise.csv``: its code and the exposures per frame (recorded in
    the manifest's ``meta.centroid_noise``)."""
    from benchmark.data.manifest import code_sha256
    return {"code_sha256": code_sha256(NOISE_MODULES), "exposures": exposure_count()}


def part_name(pose_id: int) -> str:
    """A pose's work file, named with its producer (a part of other code is never taken)."""
    return PART.format(producer()["code_sha256"][:8], pose_id)


class NoiseTable:
    """``truth/centroid_noise.csv`` across a (resumable) render: a part per pose while the poses
    render, merged into the one table at the end, the parts then dropped.

    A pose is done when its part is intact or the finished table of an earlier run of the same
    producer (:func:`producer`) has its frames (every frame has rows there).  A dataset rendered
    before the table existed, or by another producer of it, has all its poses to do."""

    def __init__(self, writer, frames_by_pose: dict[int, list]):
        import logging
        self.writer, self.by_pose = writer, frames_by_pose
        self.done_frames: set[int] = set()
        self.old = pd.DataFrame(columns=COLUMNS)
        recorded = writer.manifest["meta"].get("centroid_noise")
        if writer.done(TABLE) and recorded == producer():
            self.old = _read_csv(writer.root / TABLE)
            self.done_frames = set(int(f) for f in self.old["frame_id"])
        elif writer.manifest["files"]:
            why = "measured by other code or exposures" if recorded else "has none"
            logging.getLogger("occbench").warning(
                "%s: %s %s; measuring each blob's centroid noise (its poses are rendered again, "
                "their images kept)", writer.root, TABLE, why)

    def pending(self, pose_id: int) -> list[str]:
        """The part that pose ``pose_id`` still has to write ([] when the table has it)."""
        if all(fr.frame_id in self.done_frames for fr in self.by_pose[pose_id]):
            return []
        return [part_name(pose_id)]

    def finish(self, pose_ids: Sequence[int]) -> None:
        """Write the table of ``pose_ids``'s frames, record its producer, drop the parts."""
        parts = []
        for pid in pose_ids:
            name = part_name(pid)
            if self.writer.done(name):
                parts.append(_read_csv(self.writer.root / name))
        fids = [fr.frame_id for pid in pose_ids for fr in self.by_pose[pid]]
        old = self.old[self.old["frame_id"].isin(fids)]
        table = pd.concat([t for t in [old, *parts] if len(t)] or [self.old], ignore_index=True)
        table = table.drop_duplicates(["frame_id", "led_id"], keep="last")
        table = table.sort_values(["frame_id", "led_id"], kind="stable").reset_index(drop=True)
        for c in TYPES:
            table[c] = table[c].astype(int)
        self.writer.write_table(TABLE, table[COLUMNS])
        self.writer.manifest["meta"]["centroid_noise"] = producer()
        prefix = PART.split("{")[0]
        self.writer.forget(prefix)
        folder, stem = str(Path(prefix).parent), Path(prefix).name
        for q in (self.writer.root / folder).iterdir():      # (a folder or a store's URL)
            if q.name.startswith(stem):
                q.unlink(missing_ok=True)


def _read_csv(loc) -> pd.DataFrame:
    """A CSV of the dataset, in a folder or in a store (:mod:`benchmark.data.store`)."""
    from benchmark.data.store import open_bin
    with open_bin(loc) as f:
        return pd.read_csv(f)


def read_table(ds) -> pd.DataFrame | None:
    """A dataset's ``truth/centroid_noise.csv``, validated strictly (:func:`check_table`), or
    None when it has none (older datasets)."""
    from benchmark.data.reader import read_table as _read
    if TABLE not in ds.manifest.get("files", {}):
        return None
    name = str(ds.root / TABLE)
    df = _read(ds.root / TABLE, {c: "int" for c in TYPES}, name)
    missing = [c for c in STATS if c not in df.columns]
    if missing:
        from benchmark.core.exceptions import DatasetError
        raise DatasetError(f"{name}: missing column(s) {', '.join(missing)}")
    for c in STATS:
        df[c] = _numbers(name, df, c)
    check_table(name, df, ds.frames["frame_id"], ds.leds.ids)
    return df


#: the statistics of a row: all measured, or all NaN (not measured: :data:`_NAN_ROW`)
STATS = COLUMNS[2:7]


def _numbers(name: str, df: pd.DataFrame, col: str) -> pd.Series:
    """A statistics column as floats: empty (how the table writes NaN) or ``nan`` is NaN; any
    other text that is not a number is refused, naming the row."""
    text = df[col].astype(str).str.strip()
    vals = pd.to_numeric(text, errors="coerce")
    bad = (vals.isna() & ~text.str.lower().isin(["", "nan"])).to_numpy()
    if bad.any():
        i = int(np.argmax(bad))
        _refuse(name, df, i, col, f"{text.iloc[i]!r} is not a number")
    return vals.astype(float)


def _refuse(name: str, df: pd.DataFrame, i: int, col: str, what: str):
    """The one-line error for data row ``i`` (0-based), named as every table of the dataset names
    a row (its line in the file, the header being row 1) and by its frame and LED."""
    from benchmark.core.exceptions import DatasetError
    raise DatasetError(f"{name}: row {i + 2} (frame_id {df['frame_id'].iloc[i]}, led_id "
                       f"{df['led_id'].iloc[i]}), column {col}: {what}")


def _row_checks(df: pd.DataFrame, frame_ids, led_ids) -> list[tuple[str, np.ndarray, str]]:
    """(column, bad rows, what is wrong) of :func:`check_table`, in the order they are told."""
    stats = df[list(STATS)].to_numpy(dtype=float)
    nan = np.isnan(stats)
    measured = ~nan.any(axis=1)
    su, sv, rho = stats[:, 0], stats[:, 1], stats[:, 2]
    with np.errstate(over="ignore", invalid="ignore", under="ignore"):
        det = (su * su) * (sv * sv) * (1.0 - rho * rho)        # (σ² may under- or overflow)
    n = df["n_exposures"].to_numpy()
    out = [("frame_id", ~df["frame_id"].isin(list(frame_ids)).to_numpy(), "{v} is not a frame of frames.csv"),
           ("led_id", ~df["led_id"].isin(list(led_ids)).to_numpy(), "{v} is not an LED of leds.csv"),
           ("n_exposures", n < 0, "{v} is negative")]
    out += [(c, nan[:, k] & ~nan.all(axis=1),
             "NaN where the row's other statistics are measured (a row is measured in full, or all "
             "NaN: not measured)") for k, c in enumerate(STATS)]
    out += [(c, measured & ~(np.isfinite(x) & (x > 0)), "{v} must be a finite number > 0 (px)")
            for c, x in (("sigma_u_px", su), ("sigma_v_px", sv))]
    out += [("rho", measured & ~(np.abs(rho) < 1), "{v} must be finite and strictly between -1 and 1"),
            ("sigma_u_px, sigma_v_px, rho", measured & ~(np.isfinite(det) & (det > 0)),
             "the 2x2 covariance is not positive definite in floating point")]
    out += [(c, measured & ~np.isfinite(stats[:, k]), "{v} must be finite (px)")
            for k, c in ((3, "bias_u_px"), (4, "bias_v_px"))]
    out.append(("n_exposures", measured & (n < 2), "{v}: a measured row needs at least 2 exposures"))
    return out


def check_table(name: str, df: pd.DataFrame, frame_ids, led_ids) -> None:
    """Refuse a noise table (``df``, its statistics as floats) that the bound could not trust,
    naming the row and column: each row of a frame of frames.csv and an LED of leds.csv, once;
    measured in full or not at all (all NaN, :data:`_NAN_ROW`: the bound then leaves its frame
    out); a measured row with σ finite and > 0, |ρ| < 1, a positive definite covariance, a
    finite bias and at least 2 exposures."""
    for col, bad, what in _row_checks(df, frame_ids, led_ids):
        if bad.any():
            i = int(np.argmax(bad))
            v = df[col].iloc[i] if col in df.columns else None
            _refuse(name, df, i, col, what.format(v=v.item() if hasattr(v, "item") else v))
    dup = df.duplicated(["frame_id", "led_id"]).to_numpy()
    if dup.any():
        i = int(np.argmax(dup))
        same = (df["frame_id"] == df["frame_id"].iloc[i]) & (df["led_id"] == df["led_id"].iloc[i])
        _refuse(name, df, i, "frame_id, led_id", f"a second row for this frame and LED (the first "
                f"is row {int(np.argmax(same.to_numpy())) + 2})")
