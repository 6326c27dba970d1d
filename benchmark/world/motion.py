"""A handheld phone's motion over one frame, and the rolling shutter's clock.

The model: over one frame the phone moves with a constant world-frame velocity ``v`` (m/s) and
angular velocity ``ω`` (rad/s), so that at time ``t``

    C(t) = C + v t,        R_wc(t) = Exp([ω]× t) R_wc,

with ``(C, R_wc)`` the pose at ``t = 0`` (a :class:`benchmark.core.frames.Pose` carries ``v`` and
``ω`` as ``velocity`` and ``angular_velocity``).

The clock (:class:`Readout`): line s (a row, or a column with ``readout: columns``) of a frame
that starts at ``t0`` integrates light over ``[t0 + s·line_time, t0 + s·line_time + exposure]``
(:func:`benchmark.sensor.compose`, with the same ``line_time`` at the render's resolution).
**t = 0 is mid-readout**: the centre of the exposure window of the frame's middle line,
``t0 + (n − 1)/2 · line_time + exposure/2``; line s then sees the phone over
``[(s − (n−1)/2) · line_time − exposure/2, … + exposure]``.  Why this origin: it is the time
centroid of the whole frame's exposure, so the pose at t = 0 (the truth a moving dataset reports)
is the one the frame's light is centred on, and it does not depend on ``t0``.  ``t0`` only sets
the LEDs' modulation phase, drawn per frame by ``compose``; the geometry of every frame of a pose
is the same (the phone passes through the same mid-readout pose at the same velocity in each),
so one set of rendered layers serves all of them.

The renderer (:mod:`benchmark.render.sensor_plugin`) draws each film sample's time uniformly in
its line's window and traces its ray from the pose at that time: a layer holds, per line, that
line's view averaged over its own exposure (motion blur and rolling-shutter skew, exactly).

The one approximation — modulation weight per line: the sensor multiplies LED i's layer by
``w_i(s)``, its waveform's mean over line s's window.  The exact image is the time average of
(waveform × radiance); the two differ only where the radiance changes *within* one line's
window, i.e. on the rim pixels the image crosses during one exposure: a band
``|u̇| · exposure`` pixels wide (the "blur"), with ``|u̇| ≈ f · |v⊥| / d + f · |ω⊥|`` the image
speed (f focal length in px, d the LED's distance).  On one line the chord the disk lights
translates by ``u̇ t``, so the exact line centroid is the approximate one plus ``u̇ · τ``, with
τ the time centroid of the waveform within the window (relative to the window's centre):
``|τ| ≤ exposure / 2``, zero on lines where the LED is steadily on, and of opposite signs on
rising and falling edges, so it averages out over a blob's stripes.  Worst case per line,
blur / 2, at 1 m/s and 30 °/s (:func:`exposure_blur_px` gives it for a pose):

- ci-small (f = 400 px, exposure 20 µs): |u̇| ≈ 390 px/s at d = 2.2 m, blur 0.008 px;
- sm-j730gm-table, paper-sim (f = 500 / 1000 px, 10 µs): ≈ 1000 px/s at 2 m, blur 0.010 px
  (0.015 px at 1 m);
- sm-j730gm-front (f = 2679 px, 50 µs): ≈ 2700 px/s at 2 m, blur 0.14 px (≤ 0.07 px per
  line); ≈ 4100 px/s at 1 m, blur 0.20 px (≤ 0.10 px per line).

The skew between lines (readout 24, 41 and 31 ms: up to tens of pixels) is rendered
exactly; only the modulation's time structure within one line's exposure is approximated.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from benchmark.core.frames import Pose, rotvec_to_matrix
from benchmark.core.seeds import rng

__all__ = ["Readout", "pose_at", "rotation_at", "draw_motion", "with_motion", "truth_row",
           "mid_readout_pixels", "project_at", "exposure_blur_px", "MOTION_COLUMNS"]

MOTION_COLUMNS = ("vx_m_s", "vy_m_s", "vz_m_s", "wx_rad_s", "wy_rad_s", "wz_rad_s")


@dataclass(frozen=True)
class Readout:
    """The rolling shutter's clock at a render's resolution (times relative to mid-readout)."""
    n_lines: int
    line_time_s: float
    exposure_s: float
    axis: int                # 0: lines are rows (``readout: rows``), 1: columns

    @classmethod
    def of(cls, scene, camera) -> "Readout":
        """The clock of ``scene``'s sensor for ``camera`` (the scene's camera at the render's
        scale): ``row_time_s`` rescaled to the rendered lines exactly as ``compose`` does."""
        s = scene.camera.sensor
        w0, h0 = scene.camera.resolution_px
        if s.readout == "rows":
            return cls(int(camera.height), s.row_time_s * h0 / camera.height, s.exposure_s, 0)
        return cls(int(camera.width), s.row_time_s * w0 / camera.width, s.exposure_s, 1)

    @property
    def mid_line(self) -> float:
        return 0.5 * (self.n_lines - 1)

    @property
    def origin_s(self) -> float:
        """Mid-readout, from the frame's start ``t0``."""
        return self.mid_line * self.line_time_s + 0.5 * self.exposure_s

    def line_start(self, line) -> np.ndarray:
        """Start of line ``line``'s exposure window (s, relative to mid-readout)."""
        return (np.asarray(line, dtype=float) - self.mid_line) * self.line_time_s - 0.5 * self.exposure_s

    def sample_time(self, line, xi) -> np.ndarray:
        """The time of a sample of line ``line`` with uniform ``xi`` in [0, 1) (the plugin's rule)."""
        return self.line_start(line) + np.asarray(xi, dtype=float) * self.exposure_s

    @property
    def span(self) -> tuple[float, float]:
        """The frame's exposure, first line's start to last line's end."""
        return float(self.line_start(0)), float(self.line_start(self.n_lines - 1) + self.exposure_s)


# ---------------------------------------------------------------------------------- the model
def rotation_at(pose: Pose, t: float) -> np.ndarray:
    """R_wc(t) = Exp([ω]× t) R_wc."""
    return rotvec_to_matrix(np.asarray(pose.angular_velocity, dtype=float) * float(t)) @ pose.R_wc


def pose_at(pose: Pose, t: float) -> Pose:
    """The pose at time ``t`` (s from mid-readout), carrying the same motion."""
    C = np.asarray(pose.C, dtype=float) + np.asarray(pose.velocity, dtype=float) * float(t)
    return replace(pose, C=C, R_wc=rotation_at(pose, t))


def with_motion(pose: Pose, velocity, angular_velocity) -> Pose:
    """``pose`` (its mid-readout pose) moving with ``velocity`` (m/s) and ``angular_velocity``
    (rad/s), both (3,) world frame."""
    v = np.asarray(velocity, dtype=float).reshape(3)
    w = np.asarray(angular_velocity, dtype=float).reshape(3)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
        raise ValueError("velocity and angular velocity must be finite")
    return replace(pose, velocity=v, angular_velocity=w)


def draw_motion(scene_seed: int, pose_id: int, speed_m_s: float,
                angular_rate_deg_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A pose's motion for ``errors.motion``: ``(v, ω)``, world frame, m/s and rad/s.

    Distribution: ``v = speed_m_s · u₁`` and ``ω = radians(angular_rate_deg_s) · u₂`` with
    ``u₁, u₂`` independent unit vectors uniform on the sphere (normalised standard normals):
    the magnitudes are exactly the given ones, the directions isotropic (vertical components
    included).  Seeded by (scene seed, 'motion', pose id); both directions are always drawn, so
    each one does not depend on whether the other magnitude is zero.  (A phone lying on the
    floor that moves down is under the floor for part of the frame and sees its underside: a
    moving phone belongs at least ``speed · readout / 2`` above it.)"""
    g = rng(scene_seed, "motion", int(pose_id))
    u = g.standard_normal((2, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = float(speed_m_s) * u[0] + 0.0                     # (+ 0.0: no -0.0 in the truth files)
    w = float(np.radians(angular_rate_deg_s)) * u[1] + 0.0
    return v, w


# ------------------------------------------------------------------------------- ground truth
def truth_row(pose: Pose) -> dict:
    """A ``truth/ground_truth.csv`` row's pose columns: the pose at mid-readout
    (``x_m, y_m, z_m, qw, qx, qy, qz``) and its motion (:data:`MOTION_COLUMNS`, world frame,
    constant over the frame)."""
    q = pose.quaternion
    v = np.asarray(pose.velocity, dtype=float)
    w = np.asarray(pose.angular_velocity, dtype=float)
    row = {"x_m": float(pose.C[0]), "y_m": float(pose.C[1]), "z_m": float(pose.C[2]),
           "qw": float(q[0]), "qx": float(q[1]), "qy": float(q[2]), "qz": float(q[3])}
    row.update(zip(MOTION_COLUMNS, (float(x) for x in (*v, *w))))
    return row


def mid_readout_pixels(camera, pose: Pose, points: np.ndarray) -> np.ndarray:
    """(N, 2) projected centres of world ``points`` at mid-readout (``truth/led_pixels.csv``).
    A moving LED's blob is centred near its projection at its own lines' time, not here: the
    difference is the rolling-shutter skew the solvers face."""
    return camera.project(np.asarray(points, dtype=float).reshape(-1, 3), pose.R_wc, pose.C)


def project_at(camera, pose: Pose, points: np.ndarray, t) -> np.ndarray:
    """(K, N, 2): ``points`` (N, 3) projected with the pose at each time of ``t`` (K,)."""
    ts = np.atleast_1d(np.asarray(t, dtype=float))
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    out = np.empty((len(ts), len(P), 2))
    for k, tk in enumerate(ts):
        p = pose_at(pose, tk)
        out[k] = camera.project(P, p.R_wc, p.C)
    return out


def exposure_blur_px(camera, pose: Pose, points: np.ndarray, exposure_s: float) -> np.ndarray:
    """(N,) how far each point's image moves during one exposure (px): the width of the rim band
    where the per-line modulation weight is an approximation (see the module doc)."""
    uv = project_at(camera, pose, points, [-0.5 * exposure_s, 0.5 * exposure_s])
    return np.linalg.norm(uv[1] - uv[0], axis=1)
