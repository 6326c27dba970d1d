"""A Mitsuba sensor that images through the OpenCV pinhole + Brown–Conrady model exactly.

Every film sample *is* a distorted pixel: the sensor maps it to the undistorted normalised
coordinates by Newton's method on the distortion (written in Dr.Jit ops, unrolled into the
kernel), then to a ray through the pinhole.  Nothing is resampled afterwards.

Conventions (docs/design.md, "Conventions"):

- pixels: OpenCV's, the centre of the top-left pixel is (0, 0).  Mitsuba's film puts pixel
  centres at +0.5; :func:`_film_to_opencv` is the one place that converts;
- the ``position_sample`` Mitsuba passes is relative to the film's *crop window*
  (``(pixel - crop_offset) / crop_size``, see ``SamplingIntegrator::render_sample``); we map it
  back to full-film pixels with the crop window, so a crop renders exactly the same pixels as
  the full frame (tests/test_render.py checks it);
- camera frame: OpenCV's (x right, y down, z forward); pose ``R_wc`` (camera → world) and the
  centre ``C`` are exposed to :func:`mitsuba.traverse` as ``R`` and ``C`` (opaque, so that a pose
  update reuses the compiled kernel).

Two extras serve the split render (:mod:`.integrators`), both without recompiling per pose:

- ``pixel_scale`` s: film position p maps to full-resolution film position ``s * p`` (a coarse
  film over the whole frame, for the smooth bounce light);
- windows: with ``n_windows`` = n > 0 the film is n windows of ``window_w x window_h`` pixels
  stacked vertically; window k shows the full-frame pixels from integer offset ``window_k``
  (x, y) on (opaque, exposed to :func:`mitsuba.traverse`).  All the LEDs of a render get their
  windows in one ``mi.render`` call.

A moving phone (:mod:`benchmark.world.motion`): a sensor made with a ``readout`` (the rolling
shutter's clock) draws each film sample's time and traces its ray from the pose at that time.
The film sample on line s (its full-frame row, or column for column readout) gets
``t = (s - (n - 1)/2) * line_time + (xi - 1/2) * exposure`` from mid-readout, with xi Mitsuba's
time sample: the sensor opens its shutter over [0, 1) (``shutter_open`` 0, ``shutter_close``
1), so the integrator draws xi uniformly, stratified, from one more sampler dimension.  The ray
starts at ``C + v t`` along ``Exp([w]x t) R d_cam``; ``v`` and ``w`` are opaque parameters
(``set_pose`` writes them).  A still pose renders through a sensor made without ``readout``,
whose rays and sample sequence are exactly those of a sensor that knows no motion at all.

Pixels whose distorted coordinates have no preimage (outside the zone where the radial model is
monotone) or where Newton does not converge get no ray (weight 0, so they render black).
"""
from __future__ import annotations

import numpy as np

PLUGIN_NAME = "occbench_camera"
NEWTON_STEPS = 8
_registered: set[str] = set()


def to_world_matrix(R_wc: np.ndarray, C: np.ndarray) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = np.asarray(R_wc, dtype=float)
    M[:3, 3] = np.asarray(C, dtype=float)
    return M


def sensor_dict(camera, pose, film: dict, sampler: dict, near_clip: float = 1e-4,
                far_clip: float = 1e4, pixel_scale: int = 1,
                windows: tuple[int, int, int] | None = None, readout=None) -> dict:
    """The Mitsuba dict of a distorted camera at ``pose`` (a :class:`benchmark.core.frames.Pose`).

    ``windows`` = (n, w, h): the film must then be w x (n h) pixels (see the module doc).
    ``readout`` (a :class:`benchmark.world.motion.Readout`): a moving sensor (see the module doc); its
    motion is the pose's, written by :func:`set_pose`."""
    import mitsuba as mi
    k1, k2, p1, p2, k3 = (float(v) for v in camera.dist)
    valid_r2 = camera._valid_radius2
    d = {
        "type": PLUGIN_NAME,
        "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
        "skew": float(camera.K[0, 1]),
        "k1": k1, "k2": k2, "p1": p1, "p2": p2, "k3": k3,
        "valid_r2": float(min(valid_r2, 1e6)),
        "near_clip": float(near_clip), "far_clip": float(far_clip),
        "to_world": mi.ScalarTransform4f(to_world_matrix(pose.R_wc, pose.C).tolist()),
        "film": film, "sampler": sampler,
        "pixel_scale": int(pixel_scale),
        "n_windows": int(windows[0]) if windows else 0,
        "window_w": int(windows[1]) if windows else 0,
        "window_h": int(windows[2]) if windows else 0,
    }
    if readout is not None:
        d.update(shutter_open=0.0, shutter_close=1.0, moving=True,
                 line_time=float(readout.line_time_s), exposure=float(readout.exposure_s),
                 mid_line=float(readout.mid_line), readout_axis=int(readout.axis),
                 velocity=mi.ScalarVector3f(*(float(x) for x in pose.velocity)),
                 angular_velocity=mi.ScalarVector3f(*(float(x) for x in pose.angular_velocity)))
    return d


def set_pose(params, prefix: str, pose) -> None:
    """Write ``pose`` into traversed parameters ``params`` (sensor keys start with ``prefix``,
    e.g. ``'sensor.'`` in a traversed scene, ``''`` in a traversed sensor)."""
    import mitsuba as mi
    params[f"{prefix}C"] = mi.Point3f(*(float(v) for v in pose.C))
    params[f"{prefix}R"] = mi.Matrix3f(np.asarray(pose.R_wc, dtype=float).tolist())
    if f"{prefix}v" in params:         # a moving sensor
        params[f"{prefix}v"] = mi.Vector3f(*(float(x) for x in pose.velocity))
        params[f"{prefix}w"] = mi.Vector3f(*(float(x) for x in pose.angular_velocity))


def set_windows(params, prefix: str, offsets) -> None:
    """Set the windows' top-left pixels, (n, 2) integer (x, y) in OpenCV pixel indices."""
    import mitsuba as mi
    for i, (x, y) in enumerate(np.asarray(offsets, dtype=float).reshape(-1, 2)):
        params[f"{prefix}window_{i}"] = mi.Point2f(float(x), float(y))


def register() -> None:
    """Register the plugin for the current Mitsuba variant (idempotent)."""
    import drjit as dr
    import mitsuba as mi

    variant = mi.variant()
    if variant in _registered:
        return

    class DistortedCamera(mi.Sensor):
        def __init__(self, props):
            super().__init__(props)
            g = lambda k, d=0.0: float(props.get(k, d))  # noqa: E731
            self.fx, self.fy, self.cx, self.cy = g("fx"), g("fy"), g("cx"), g("cy")
            self.skew = g("skew")
            self.k = (g("k1"), g("k2"), g("p1"), g("p2"), g("k3"))
            self.valid_r2 = g("valid_r2", 1e6)
            self.near_clip, self.far_clip = g("near_clip", 1e-4), g("far_clip", 1e4)
            M = (np.asarray(props.get("to_world").matrix, dtype=float) if "to_world" in props
                 else np.eye(4))
            M = np.asarray(M).reshape(4, 4)
            self.C = mi.Point3f(*M[:3, 3].tolist())
            self.R = mi.Matrix3f(M[:3, :3].tolist())
            self.pixel_scale = float(props.get("pixel_scale", 1))
            self.n_windows = int(props.get("n_windows", 0))
            self.window_w = int(props.get("window_w", 0))
            self.window_h = int(props.get("window_h", 0))
            self.jit = dr.is_jit_v(mi.Float)
            self.windows = [mi.Point2f(0.0, 0.0) for _ in range(self.n_windows)]
            self.moving = bool(props.get("moving", False))
            if self.moving:
                self.line_time, self.exposure = g("line_time"), g("exposure")
                self.mid_line, self.axis = g("mid_line"), int(props.get("readout_axis", 0))
                vec = lambda k: mi.Vector3f(*(float(x) for x in props.get(k)))  # noqa: E731
                self.v, self.w = vec("velocity"), vec("angular_velocity")
            self.parameters_changed()

        # -------------------------------------------------------------- scene parameters
        def traverse(self, cb):
            cb.put("C", self.C, mi.ParamFlags.NonDifferentiable)
            cb.put("R", self.R, mi.ParamFlags.NonDifferentiable)
            for i in range(self.n_windows):
                cb.put(f"window_{i}", self.windows[i], mi.ParamFlags.NonDifferentiable)
            if self.moving:
                cb.put("v", self.v, mi.ParamFlags.NonDifferentiable)
                cb.put("w", self.w, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys=None):
            if self.jit:
                dr.make_opaque(self.C, self.R, *self.windows)
                if self.moving:
                    dr.make_opaque(self.v, self.w)

        # ------------------------------------------------------------------- the motion
        def _sample_time(self, u, v, time):
            """Seconds from mid-readout of a sample at OpenCV pixel position (u, v): its line is
            the pixel row (or column) that holds it, the one whose centre is nearest."""
            line = dr.floor((v if self.axis == 0 else u) + 0.5)
            return (line - self.mid_line) * self.line_time + (time - 0.5) * self.exposure

        def _rotate(self, t, d):
            """Exp([w]x t) d by Rodrigues' formula, stable at small angles
            ((1 - cos a) / a^2 = sinc(a/2)^2 / 2; exactly d where w t = 0)."""
            a = self.w * t
            th = dr.norm(a)
            half = 0.5 * th
            sh = dr.sin(half)
            tiny = th < 1e-20
            s1 = dr.select(tiny, 1.0, dr.sin(th) / th)
            h = dr.select(tiny, 1.0, sh / half)
            return d * (1.0 - 2.0 * sh * sh) + dr.cross(a, d) * s1 + a * (dr.dot(a, d) * 0.5 * h * h)

        # -------------------------------------------------------------------- the lens
        def _distort(self, x, y):
            k1, k2, p1, p2, k3 = self.k
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            return xd, yd, r2, radial

        def undistort(self, xd, yd):
            """Normalised distorted → undistorted, and a mask of where that is valid."""
            if not any(self.k):
                return xd, yd, mi.Bool(True)
            k1, k2, p1, p2, k3 = self.k
            x, y = mi.Float(xd), mi.Float(yd)
            for _ in range(NEWTON_STEPS):
                fxv, fyv, r2, radial = self._distort(x, y)
                ex, ey = fxv - xd, fyv - yd
                drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
                a = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
                b = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
                d = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
                det = a * d - b * b
                inv = dr.select(dr.abs(det) > 1e-12, dr.rcp(det), 0.0)
                x = x - (d * ex - b * ey) * inv
                y = y - (a * ey - b * ex) * inv
            fxv, fyv, r2, _ = self._distort(x, y)
            err = dr.maximum(dr.abs(fxv - xd), dr.abs(fyv - yd))
            ok = (err < 1e-5) & (r2 < self.valid_r2) & dr.isfinite(x) & dr.isfinite(y)
            return x, y, ok

        @staticmethod
        def _film_to_opencv(p):
            """Mitsuba film position (pixel centres at +0.5) → OpenCV pixel (centres at 0)."""
            return p.x - 0.5, p.y - 0.5

        def sample_ray(self, time, wavelength_sample, position_sample, aperture_sample,
                       active=True):
            wavelengths, wav_weight = self.sample_wavelengths(
                dr.zeros(mi.SurfaceInteraction3f), wavelength_sample, active)
            film = self.film()
            # position_sample is relative to the crop window: back to full-film positions.
            p = (position_sample * mi.ScalarVector2f(film.crop_size())
                 + mi.ScalarVector2f(film.crop_offset()))
            if self.n_windows:
                k = dr.clip(mi.UInt32(dr.floor(p.y / self.window_h)), 0, self.n_windows - 1)
                o = self.windows[-1]
                for i in range(self.n_windows - 2, -1, -1):
                    o = dr.select(k == i, self.windows[i], o)
                p = mi.Point2f(p.x + o.x, p.y - mi.Float(k) * self.window_h + o.y)
            if self.pixel_scale != 1.0:
                p = p * self.pixel_scale
            u, v = self._film_to_opencv(p)
            yd = (v - self.cy) / self.fy
            xd = (u - self.cx - self.skew * yd) / self.fx
            x, y, ok = self.undistort(xd, yd)
            d_cam = dr.normalize(mi.Vector3f(x, y, 1.0))
            near_t = self.near_clip / d_cam.z
            d = self.R @ d_cam
            o = self.C
            if self.moving:
                t = self._sample_time(u, v, time)
                d = self._rotate(t, d)
                o = o + self.v * t
            ray = mi.Ray3f(o + d * near_t, d, self.far_clip - near_t, time, wavelengths)
            ok &= active
            return ray, dr.select(ok, wav_weight, 0.0)

        def sample_ray_differential(self, time, wavelength_sample, position_sample,
                                    aperture_sample, active=True):
            ray, weight = self.sample_ray(time, wavelength_sample, position_sample,
                                          aperture_sample, active)
            return mi.RayDifferential3f(ray), weight

        def bbox(self):
            c = np.array(self.C, dtype=float).ravel()[:3]
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*c))

        def to_string(self):
            return (f"DistortedCamera[fx={self.fx}, fy={self.fy}, cx={self.cx}, cy={self.cy}, "
                    f"dist={self.k}]")

    mi.register_sensor(PLUGIN_NAME, lambda props: DistortedCamera(props))
    _registered.add(variant)
