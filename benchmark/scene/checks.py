"""The scene's cross-field checks: what no single key can know (the LEDs in the room, the camera
below them, the furniture and the distractors in their place).

Each check takes a validated :class:`benchmark.scene.schema.Scene` and raises ``ValueError`` with a
message that starts with the key it is about; pydantic turns it into the scene's validation error.
The models are told apart by their ``type``, so this module needs none of them.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import numpy as np

from benchmark.core.camera import Camera
from benchmark.scene.layouts import min_distance
from benchmark.scene.limits import MAX_POSES, MIN_CLEARANCE_M
from benchmark.scene.solids import footprint


def _led_xy(scene) -> np.ndarray:
    W, D, _ = scene.room.size_m
    return scene.leds.positions_xy((W, D), scene.seed)


def check_image_size(scene) -> None:
    w, h = (round(v * scene.render.scale) for v in scene.camera.resolution_px)
    if min(w, h) < 8:
        raise ValueError(f"render.scale: {scene.render.scale:g} makes the image {w}x{h} px "
                         "(at least 8x8 needed)")


def check_led_height(scene) -> None:
    H, L = scene.room.size_m[2], scene.leds
    if L.height_m > H:
        raise ValueError(f"leds.height_m: {L.height_m} m is above the ceiling ({H} m)")


def check_leds_placed(scene) -> None:
    """A random layout may not fit its count at its spacing."""
    L, n = scene.leds, len(_led_xy(scene))
    if n < L.n:
        raise ValueError(f"leds.layout: could place only {n} of {L.n} LEDs "
                         f"{L.layout.min_spacing_m:g} m apart; lower count or min_spacing_m")


def check_leds_in_room(scene) -> None:
    W, D, _ = scene.room.size_m
    r = scene.leds.shape.radius_m
    for i, (x, y) in enumerate(_led_xy(scene)):
        if not (r <= x <= W - r and r <= y <= D - r):
            raise ValueError(f"leds.layout: LED {i} at ({x:.3f}, {y:.3f}) m is outside the room "
                             f"({W} x {D} m)")


def check_leds_apart(scene) -> None:
    L = scene.leds
    if L.n > 1:
        d, i, j = min_distance(_led_xy(scene))
        if d < 2 * L.shape.radius_m:
            raise ValueError(f"leds.layout: LEDs {min(i, j)} and {max(i, j)} overlap ({d:.3g} m "
                             "apart, closer than one diameter)")


def check_frequencies(scene) -> None:
    """Ids read from the light need every LED's stripes sampled: a frequency at or above half the
    line rate of the camera as rendered (its ``row_time_s`` over ``render.scale``) aliases onto a
    lower one, often another LED's, and is read as that LED (office-handheld's 6.4 to 8 kHz at
    80 µs a line: none of its 30 blobs read right, 20 read as another LED)."""
    mod, ev = scene.leds.modulation, scene.evaluation
    if mod.type != "frequency" or ev is None or ev.mode != "decoded":
        return
    line_s = Camera.from_spec(scene.camera, scene.render.scale).row_time_s
    if line_s <= 0:
        return
    nyquist = 0.5 / line_s
    top = max(mod.frequencies_hz)
    if top >= nyquist:
        raise ValueError(f"leds.modulation: {top:g} Hz is at or above {nyquist:.0f} Hz, half the line rate of "
                         f"{scene.camera.name} at render.scale {scene.render.scale:g} ({line_s * 1e6:.3g} us a "
                         "line): its stripes alias onto a lower frequency, another LED's, in decoded mode; "
                         "lower start_hz/step_hz or raise render.scale")


def _pose_boxes(scene) -> list[tuple[str, float, float, float]]:
    """(key, low, high, top) of the camera centre along x, y and z; top: the room's side (x, y) or
    the LEDs' height (z)."""
    W, D, _ = scene.room.size_m
    P, top_z = scene.poses, scene.leds.height_m
    if P.type == "grid":
        xs, ys = P.x_m.values(), P.y_m.values()
        zs = np.array([P.z_m]) if isinstance(P.z_m, (int, float)) else P.z_m.values()
        if len(xs) * len(ys) * len(zs) > MAX_POSES:
            raise ValueError(f"poses: more than {MAX_POSES} poses")
        return [("x_m", xs.min(), xs.max(), W), ("y_m", ys.min(), ys.max(), D),
                ("z_m", zs.min(), zs.max(), top_z)]
    bx, by, bz = P.box((W, D))
    if bx[0] > bx[1] or by[0] > by[1]:
        raise ValueError(f"poses.margin_m: {P.margin_m:g} m from each wall leaves no room")
    return [("x_m", *bx, W), ("y_m", *by, D), ("z_m", *bz, top_z)]


def check_poses(scene) -> None:
    for key, lo, hi, top in _pose_boxes(scene):
        if key == "z_m" and lo >= 0 and hi > top - MIN_CLEARANCE_M:
            raise ValueError(f"poses.z_m: a camera at {hi:g} m is not at least "
                             f"{MIN_CLEARANCE_M:g} m below the LEDs (at {top:g} m)")
        if lo < 0 or hi > top:
            raise ValueError(f"poses.{key}: camera at {lo:g}..{hi:g} m is outside the room "
                             f"(0..{top:g} m{' and below the LEDs' if key == 'z_m' else ''})")


def check_furniture(scene) -> None:
    W, D, _ = scene.room.size_m
    top = scene.leds.height_m
    for i, f in enumerate(scene.room.furniture):
        xy = footprint(f, scene.room.size_m)
        eps = 1e-9                                  # a board's back lies on its wall
        if (xy[:, 0].min() < -eps or xy[:, 1].min() < -eps or xy[:, 0].max() > W + eps
                or xy[:, 1].max() > D + eps):
            raise ValueError(f"room.furniture.{i}: the {f.type} is not inside the room")
        if f.type == "board" and f.center_m[1] - f.size_m[1] / 2 < 0:
            raise ValueError(f"room.furniture.{i}.center_m: the board ({f.size_m[1]:g} m tall at "
                             f"{f.center_m[1]:g} m) reaches below the floor")
        if f.height_m >= top - MIN_CLEARANCE_M:
            raise ValueError(f"room.furniture.{i}: the {f.type} ({f.height_m:g} m) reaches the LEDs "
                             f"({top:g} m)")


def check_fixture(scene) -> None:
    W, D, H = scene.room.size_m
    L = scene.leds
    for key, amb in scene.room.ambients:
        if amb.type != "fixture":
            continue
        x, y = amb.center_m
        if not (0 <= x <= W and 0 <= y <= D):
            raise ValueError(f"{key}.center_m: the fixture is outside the room")
        if amb.height_m is not None:
            _check_lamp_below(scene, key, amb.height_m)
        elif abs(L.height_m - H) < 1e-3:     # on the ceiling with the LEDs: must not overlap one
            d = np.hypot(*(_led_xy(scene) - np.array([x, y])).T)
            if d.min() < L.shape.radius_m + amb.radius_m:
                raise ValueError(f"{key}: the fixture overlaps LED {int(d.argmin())} on "
                                 "the ceiling")


def _check_lamp_below(scene, key: str, h: float) -> None:
    """A lamp below the ceiling sits below the LEDs and below every camera centre: then it never
    stands between a camera and an LED, which the ground truth (furniture only) could not know."""
    low = next(lo for k, lo, _, _ in _pose_boxes(scene) if k == "z_m")
    if h >= scene.leds.height_m:
        raise ValueError(f"{key}.height_m: {h:g} m is not below the LEDs ({scene.leds.height_m:g} m); "
                         "leave it out for a lamp on the ceiling")
    if h >= low:
        raise ValueError(f"{key}.height_m: a lamp at {h:g} m is not below every camera (the lowest "
                         f"at {low:g} m): it could hide an LED, which the ground truth does not model")


def check_window(scene) -> None:
    W, D, H = scene.room.size_m
    for key, amb in scene.room.ambients:
        if amb.type != "window":
            continue
        length = W if amb.wall in ("y0", "y1") else D
        (a, z), (w, h) = amb.center_m, amb.size_m
        if not (a - w / 2 >= 0 and a + w / 2 <= length):
            raise ValueError(f"{key}.center_m: the window ({w:g} m wide at {a:g} m) is "
                             f"not inside wall {amb.wall} (0..{length:g} m along it)")
        if not (z - h / 2 >= 0 and z + h / 2 <= H):
            raise ValueError(f"{key}.center_m: the window ({h:g} m tall at {z:g} m) is "
                             f"not inside wall {amb.wall} (0..{H:g} m high)")


# ------------------------------------------------------------------------------------------- lens
# The lens is judged with the camera model the renderer and the detector use (benchmark.core.camera).
# A real lens's distortion is a few per cent at the image's corners (tens for an ultra-wide): one
# that puts them more than twice as far out as a pinhole would, or half as far, is a typo (k1 1e6
# for 1e-6); far beyond that the renderer's inverse (8 Newton steps) fails and the image is black.
MAX_LENS_STRETCH = 2.0
FOLD_SEARCH_R = 5.0
RADIAL_KEYS = ("k1", "k2", "k3")


class _Lens:
    """A scene camera's lens, with the numbers the checks need: the distorted normalised radius of
    the image's farthest corner, and the radial part of the distortion (p1 = p2 = 0) as r_d(r_u)."""

    def __init__(self, spec) -> None:
        self.cam = Camera.from_spec(spec)
        w, h = self.cam.width, self.cam.height
        corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
        self.corner_r = float(np.linalg.norm(self.cam.to_normalized_distorted(corners), axis=1).max())
        d = self.cam.dist5
        self.k = d[[0, 1, 4]]
        self.p = d[[2, 3]]
        self.radial = replace(self.cam, dist=d * np.array([1.0, 1.0, 0.0, 0.0, 1.0]))

    def r_d(self, r_u: float) -> float:
        return float(self.radial.distort(np.array([r_u, 0.0]))[0])

    def fold(self) -> tuple[float, float]:
        """(r_u, r_d) where the radial map first stops increasing, searched over r_u <= 5 (79
        degrees off axis; the renderer's valid zone ends there too): inf, inf where it does not."""
        r = np.linspace(0.0, FOLD_SEARCH_R, 2001)
        r_d = self.radial.distort(np.stack([r, np.zeros_like(r)], axis=-1))[:, 0]
        falls = np.nonzero(np.diff(r_d) <= 0)[0]
        if not falls.size:
            return math.inf, math.inf
        lo, hi = float(r[max(falls[0] - 1, 0)]), float(r[falls[0] + 1])
        for _ in range(40):                  # the peak lies in [lo, hi]; refine it (golden section)
            a, b = hi - 0.618 * (hi - lo), lo + 0.618 * (hi - lo)
            lo, hi = (a, hi) if self.r_d(a) < self.r_d(b) else (lo, b)
        return lo, self.r_d(lo)

    def r_u(self, r_d: float, r_hi: float) -> float:
        """The r_u in [0, r_hi] with r_d(r_u) = r_d, the radial map increasing there (bisection);
        inf where the map never gets there (it folds beyond the zone :meth:`fold` searches)."""
        lo, hi = 0.0, r_hi
        if not math.isfinite(hi):
            hi = r_d
            for _ in range(64):
                if self.r_d(hi) >= r_d:
                    break
                hi *= 2
            else:
                return math.inf
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if self.r_d(mid) < r_d else (lo, mid)
        return hi

    def culprit(self, r_u: float, sign: float, slope: bool) -> str:
        """The radial key whose term k_n r_u^(2n), n = 1, 2, 3 (or with ``slope`` its share of the
        slope, (2n + 1) k_n r_u^(2n)) pushes hardest towards ``sign``."""
        terms = [sign * k * ((2 * i + 3) if slope else 1) * r_u ** (2 * i + 2) for i, k in enumerate(self.k)]
        return "camera.distortion." + RADIAL_KEYS[int(np.argmax(terms))]


def _check_tangential(lens: _Lens) -> None:
    """With the tangential terms: every point of the image's edge must have an undistorted preimage
    (by Newton's method, as the detector finds it), and the map's Jacobian must stay positive on
    the way from the centre to it, so that the map is one-to-one from that star-shaped field onto
    the image.  (Conservative: a lens far outside any real one, |p| of several per cent, may be
    refused though some other preimage would do.)"""
    key = "camera.distortion." + ("p1" if abs(lens.p[0]) >= abs(lens.p[1]) else "p2")
    w, h = lens.cam.width, lens.cam.height
    u, v = np.linspace(-0.5, w - 0.5, 65), np.linspace(-0.5, h - 0.5, 65)
    edge = np.concatenate([np.stack([u, np.full_like(u, e)], -1) for e in (-0.5, h - 0.5)]
                          + [np.stack([np.full_like(v, e), v], -1) for e in (-0.5, w - 0.5)])
    xn = lens.cam.undistort_normalized(edge)
    miss = np.linalg.norm(lens.cam.distort(xn) - lens.cam.to_normalized_distorted(edge), axis=-1)
    if not np.all(miss < 1e-9):
        u0, v0 = edge[int(np.argmax(np.where(np.isfinite(miss), miss, np.inf)))]
        raise ValueError(f"{key}: with the tangential terms the image's edge at pixel ({u0:g}, {v0:g}) "
                         "has no undistorted preimage; a lens must be invertible over the image")
    t = np.linspace(0.0, 1.0, 26)[:, None, None]
    J = lens.cam._distort_jacobian(t * xn)
    det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
    if det.min() <= 0:
        i, j = np.unravel_index(np.argmin(det), det.shape)
        x, y = t[i, 0, 0] * xn[j]
        raise ValueError(f"{key}: with the tangential terms the lens folds at the undistorted point "
                         f"({x:.4g}, {y:.4g}), between the centre and the edge pixel "
                         f"({edge[j][0]:g}, {edge[j][1]:g}) (the map's Jacobian is not positive "
                         "there); a lens must be invertible over the image")


def check_distortion(scene) -> None:
    """The lens must be invertible over the image: the radial map r_d(r_u) increases until it covers
    the image's corners, within a plausible stretch, and with the tangential terms the whole map is
    one-to-one over the field the image sees."""
    if not scene.camera.distortion.as_array().any():
        return
    lens = _Lens(scene.camera)
    r_c, (r_f, top) = lens.corner_r, lens.fold()
    r_u = lens.r_u(r_c, r_f) if top > r_c else math.inf
    if not math.isfinite(r_u):
        raise ValueError(
            f"{lens.culprit(r_f, -1.0, slope=True)}: the lens folds back inside the image: "
            f"r_d(r_u) = r_u (1 + k1 r_u² + k2 r_u⁴ + k3 r_u⁶) stops increasing at r_u = {r_f:.3g} "
            f"(r_d = {top:.3g}), short of the image's corners (r_d = {r_c:.3g}); a lens must be "
            "invertible over the image")
    stretch = r_c / r_u
    if not (1 / MAX_LENS_STRETCH <= stretch <= MAX_LENS_STRETCH):
        raise ValueError(
            f"{lens.culprit(r_u, math.copysign(1.0, stretch - 1), slope=False)}: at the image's "
            f"corners the lens puts a point {stretch:.3g} times as far from the centre as a pinhole "
            f"would (r_d / r_u at r_d = {r_c:.3g}); a real lens is within a factor "
            f"{MAX_LENS_STRETCH:g}")
    if lens.p.any():
        _check_tangential(lens)


# In this order: the first that fails names the scene's error.
CHECKS: tuple[Callable[..., None], ...] = (
    check_image_size, check_distortion, check_led_height, check_leds_placed, check_leds_in_room,
    check_leds_apart, check_frequencies, check_poses, check_furniture, check_fixture, check_window)


def check_scene(scene) -> None:
    for check in CHECKS:
        check(scene)
