"""LED layouts, pose grids, visibility and ground truth."""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .camera import Camera, world_to_camera
from .scene import GridPoses, Range, Scene
from .seeds import rng


@dataclass(frozen=True, eq=False)
class Pose:
    """A camera pose; for a moving phone the pose at mid-readout plus its constant world-frame
    velocity (m/s) and angular velocity (rad/s) over the frame (:mod:`benchmark.motion`).
    The motion defaults to zero as class-level tuples, so poses pickled before it existed load
    as still poses."""
    pose_id: int
    C: np.ndarray          # (3,) camera centre, world
    R_wc: np.ndarray       # (3, 3) camera → world
    velocity: np.ndarray | tuple = (0.0, 0.0, 0.0)           # (3,) dC/dt, world, m/s
    angular_velocity: np.ndarray | tuple = (0.0, 0.0, 0.0)   # (3,) ω, world: dR_wc/dt = [ω]× R_wc

    @property
    def quaternion(self) -> np.ndarray:
        return quat_from_matrix(self.R_wc)

    @property
    def moving(self) -> bool:
        return bool(np.any(np.asarray(self.velocity, dtype=float))
                    or np.any(np.asarray(self.angular_velocity, dtype=float)))


@dataclass(frozen=True, eq=False)
class LedMap:
    """What the lights broadcast: id → world position (and size, and the id signal)."""

    ids: np.ndarray            # (N,) int
    positions: np.ndarray      # (N, 3)
    radius_m: np.ndarray       # (N,)
    frequency_hz: np.ndarray   # (N,) 0 where not frequency-modulated
    luminous_flux_lm: np.ndarray | None = None   # (N,) for photometric solvers
    normals: np.ndarray | None = None   # (N, 3) emitting directions of tilted fixtures; None: straight down
    # the fixtures' angular profile, (angles_deg, relative_intensity) of ``leds.diffuser``'s table,
    # for photometric solvers (benchmark.photometry.radiant_intensity); None: Lambertian
    intensity_profile: tuple[tuple[float, ...], tuple[float, ...]] | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def position(self, led_id: int) -> np.ndarray:
        return self.positions[int(np.nonzero(self.ids == led_id)[0][0])]

    @cached_property
    def row_of_id(self) -> np.ndarray:
        """Row of each id (−1 where none): solvers look ids up once a frame, so this is built once."""
        ids = np.asarray(self.ids, dtype=np.int64)
        if ids.max(initial=0) > 10_000_000:
            raise ValueError(f"LED ids up to {ids.max()}: ids are expected to be small non-negative integers")
        table = np.full(int(ids.max(initial=-1)) + 2, -1, dtype=np.int64)   # last entry: any other id
        table[ids[ids >= 0]] = np.nonzero(ids >= 0)[0]
        return table

    def lookup(self, led_ids: np.ndarray) -> np.ndarray:
        """World positions of ``led_ids`` (N, 3); NaN for ids not on the map."""
        table = self.row_of_id
        led_ids = np.asarray(led_ids, dtype=np.int64).ravel()
        if len(self.positions) == 0:
            return np.full((len(led_ids), 3), np.nan)
        rows = table[np.where((led_ids >= 0) & (led_ids < len(table)), led_ids, -1)]
        out = self.positions[rows]
        out[rows < 0] = np.nan
        return out


# ------------------------------------------------------------------------------------ rotations
def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w)
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def phone_rotation(yaw: float, tilt: float = 0.0, tilt_azimuth: float = 0.0) -> np.ndarray:
    """R_wc of a phone looking up: yaw about world z, then tilted by ``tilt`` towards ``tilt_azimuth``.

    Yaw 0, tilt 0 is R_wc = I (camera z = world up, image x = world x).
    """
    axis = np.array([np.cos(tilt_azimuth + np.pi / 2), np.sin(tilt_azimuth + np.pi / 2), 0.0])
    return rotvec_to_matrix(axis * tilt) @ rot_z(yaw)


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0."""
    R = np.asarray(R, dtype=float)
    t = np.trace(R)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# ------------------------------------------------------------------------------------ the scene
def led_map(scene: Scene) -> LedMap:
    pos = scene.led_positions()
    n = len(pos)
    mod = scene.leds.modulation
    freq = np.asarray(mod.frequencies_hz, dtype=float) if mod.type == "frequency" else np.zeros(n)
    normals = None
    if scene.errors is not None and scene.errors.led_tilt is not None:
        from .errors_model import led_normals
        normals = led_normals(scene, range(n))
    # (radius_m: a disk's radius; another shape's circumradius, the disk that holds it)
    return LedMap(ids=np.arange(n), positions=pos, radius_m=np.full(n, scene.leds.shape.radius_m),
                  frequency_hz=freq, luminous_flux_lm=np.full(n, scene.leds.luminous_flux_lm),
                  normals=normals, intensity_profile=intensity_profile(scene))


def intensity_profile(scene: Scene):
    """``LedMap.intensity_profile`` of a scene: its diffuser's table, or None (Lambertian)."""
    d = scene.leds.diffuser
    if d is None or d.type != "table":
        return None
    return tuple(d.angles_deg), tuple(d.relative_intensity)


def poses(scene: Scene, limit: int | None = None) -> list[Pose]:
    """The scene's camera poses, in a fixed order; random draws are seeded per pose.
    ``limit``: only the first ``limit`` random poses (the same as the first of all of them)."""
    P = scene.poses
    out: list[Pose] = []
    if isinstance(P, GridPoses):
        zs = P.z_m.values() if isinstance(P.z_m, Range) else np.array([P.z_m])
        o = P.orientation
        for z in zs:
            for y in P.y_m.values():
                for x in P.x_m.values():
                    i = len(out)
                    R = phone_rotation(np.radians(o.yaw_deg), np.radians(o.tilt_deg),
                                       np.radians(o.tilt_azimuth_deg))
                    if o.jitter_deg > 0:
                        g = rng(scene.seed, "pose-jitter", i)
                        R = rotvec_to_matrix(g.normal(0, np.radians(o.jitter_deg), 3)) @ R
                    out.append(Pose(i, np.array([x, y, z], dtype=float), R))
    else:
        bx, by, bz = P.box(scene.room.size_m[:2])
        tilt = P.tilt
        az = np.radians(P.tilt_azimuth_deg)
        for i in range(P.count if limit is None else min(limit, P.count)):
            g = rng(scene.seed, "pose", i)       # one stream per pose: pose i does not depend on count
            C = np.array([g.uniform(*bx), g.uniform(*by), g.uniform(*bz)])
            yaw = np.radians(g.uniform(*P.yaw_deg))
            t = tilt.sample(float(g.uniform(0.0, 1.0)))
            R = phone_rotation(yaw, t, g.uniform(*az))
            out.append(Pose(i, C, R))
    return _moving(scene, out)


def _moving(scene: Scene, poses_: list[Pose]) -> list[Pose]:
    """``poses_`` with the motion ``errors.motion`` draws for each (unchanged without it).

    A phone that moves down from near the floor would be under it for part of the frame (and see
    the floor's underside), so such a scene is refused: every pose must stand at least
    ``speed_m_s`` times the half-span of the frame's exposure (first line's start to mid-readout)
    above the floor."""
    mo = scene.errors.motion if scene.errors is not None else None
    if mo is None or (mo.speed_m_s == 0 and mo.angular_rate_deg_s == 0):
        return poses_
    from .errors import SceneError
    from .motion import Readout, draw_motion, with_motion

    half = -Readout.of(scene, Camera.from_spec(scene.camera, scene.render.scale)).span[0]
    need = mo.speed_m_s * half
    low = [p for p in poses_ if p.C[2] < need]
    if low:
        raise SceneError(f"errors.motion: speed_m_s {mo.speed_m_s:g} moves a phone {need * 1e3:.1f} mm "
                         f"over half a frame, but pose {low[0].pose_id} stands at poses.z_m "
                         f"{low[0].C[2]:g} m: put the poses at least {need:.4f} m above the floor")
    return [with_motion(p, *draw_motion(scene.seed, p.pose_id, mo.speed_m_s, mo.angular_rate_deg_s))
            for p in poses_]


def visible(camera: Camera, pose: Pose, leds: LedMap, margin_px: float | None = None) -> np.ndarray:
    """Which LEDs the camera images whole: in front, facing it, inside the frame.

    An LED emits along its normal (``leds.normals``; straight down where None); a camera behind
    its plane sees only its back.  ``margin_px`` defaults to the LED's projected radius (a disk's,
    or the circumradius of another shape) so that a fixture cut by the frame edge does not count
    as captured (its centroid would be biased).
    """
    Xc = world_to_camera(leds.positions, pose.R_wc, pose.C)
    if leds.normals is None:
        below = pose.C[2] < leds.positions[:, 2]
    else:
        below = ((pose.C - leds.positions) * leds.normals).sum(axis=1) > 0
    if margin_px is None:
        dist = np.maximum(np.linalg.norm(Xc, axis=1), 1e-9)
        margin = leds.radius_m / dist * max(camera.fx, camera.fy) + 1.0
        return below & np.array([camera.sees(Xc[i], m) for i, m in enumerate(margin)])
    return below & camera.sees(Xc, margin_px)


def frames_of(scene: Scene) -> list[tuple[int, int, int]]:
    """(frame_id, pose_index, led_count) for every frame the scene defines."""
    counts = scene.leds.led_counts
    n_poses = len(poses(scene)) if scene.poses.type == "grid" else scene.poses.count
    return [(p * len(counts) + j, p, k) for p in range(n_poses) for j, k in enumerate(counts)]


# ------------------------------------------------------------------------------ simulated IMU
@dataclass(frozen=True)
class ImuPrior:
    """What a phone's accelerometer and magnetometer report, in the camera frame.

    ``gravity_c``: unit vector of gravity (pointing down, towards the floor) in camera
    coordinates, ``R_wcᵀ (0, 0, −1)``; ``yaw_rad``: heading of the camera's x axis about world z
    (from the compass), ``atan2(x_w[1], x_w[0])`` with ``x_w = R_wc (1, 0, 0)``.  A phone flat on
    the floor looking up with yaw ψ has ``gravity_c = (0, 0, −1)``, ``yaw_rad = ψ``.
    :func:`rotation_from_imu` inverts it; ``simulate_imu`` draws the noise
    (``*_sigma_rad``: the per-axis standard deviations it used).
    """

    gravity_c: np.ndarray
    yaw_rad: float
    tilt_sigma_rad: float = 0.0
    yaw_sigma_rad: float = 0.0


# Convention (also in ImuPrior): ``gravity_c`` is the unit vector of gravity
# (world −z, towards the floor) in camera coordinates, ``R_wcᵀ (0, 0, −1)``, as an accelerometer at
# rest reports it (sign flipped: it measures the reaction, "up"); ``yaw_rad`` is the compass heading
# of the camera's x axis: ``atan2(x_w[1], x_w[0])`` with ``x_w = R_wc (1, 0, 0)`` (the axis projected
# onto the floor, angle from world x towards world y).  For a phone lying flat (R_wc = Rz(yaw)) it
# is exactly phone_rotation's yaw.  The two determine R_wc unless the camera's x axis is vertical.
def imu_from_rotation(R_wc: np.ndarray) -> tuple[np.ndarray, float]:
    """The noise-free IMU reading (gravity_c, yaw_rad) of a camera with rotation R_wc."""
    R = np.asarray(R_wc, dtype=float)
    return -R[2, :].copy(), float(np.arctan2(R[1, 0], R[0, 0]))


def rotation_from_imu(gravity_c: np.ndarray, yaw_rad: float) -> np.ndarray:
    """R_wc from an IMU reading (the convention above); ValueError when it does not determine one."""
    g = np.asarray(gravity_c, dtype=float).reshape(3)
    n = np.linalg.norm(g)
    if not (np.all(np.isfinite(g)) and n > 1e-12 and np.isfinite(yaw_rad)):
        raise ValueError("gravity must be a finite non-zero vector and yaw a finite angle")
    u = -g / n                                   # world up, in camera coordinates
    if abs(u[0]) > 1 - 1e-9:
        raise ValueError("the camera's x axis is vertical: yaw is undefined")
    # R0: the minimal rotation taking u to e_z; then a turn about world z fixes the heading
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(u, z)
    s, c = np.linalg.norm(axis), float(u @ z)
    R0 = np.eye(3) if s < 1e-15 else rotvec_to_matrix(axis / s * np.arctan2(s, c))
    if s < 1e-15 and c < 0:
        R0 = rot_x(np.pi)
    x0 = R0[:, 0]
    return rot_z(float(yaw_rad) - np.arctan2(x0[1], x0[0])) @ R0


def simulate_imu(scene: Scene, pose: Pose, frame_id) -> ImuPrior:
    """A phone's noisy gravity and compass reading for one frame, seeded by (scene seed, pose, frame).

    Gravity is tilted by a rotation about a random horizontal (in the camera: perpendicular to
    gravity) axis, each of its two components N(0, ``imu.tilt_sigma_deg``); the yaw gets
    N(0, ``imu.yaw_sigma_deg``) and is wrapped to (−π, π].  ``frame_id`` is hashed as text, so 7 and
    "7" give the same draw.
    """
    g_true, yaw = imu_from_rotation(pose.R_wc)
    st, sy = np.radians(scene.imu.tilt_sigma_deg), np.radians(scene.imu.yaw_sigma_deg)
    r = rng(scene.seed, "imu", int(pose.pose_id), str(frame_id))
    a = np.array([1.0, 0.0, 0.0]) if abs(g_true[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(g_true, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(g_true, e1)
    d = r.normal(0.0, st, 2) if st > 0 else np.zeros(2)
    g = rotvec_to_matrix(d[0] * e1 + d[1] * e2) @ g_true
    y = yaw + (r.normal(0.0, sy) if sy > 0 else 0.0)
    g, y = _imu_errors(scene, pose, g, y)
    y = float(np.angle(np.exp(1j * y)))
    return ImuPrior(g / np.linalg.norm(g), y, float(st), float(sy))


def _imu_errors(scene: Scene, pose: Pose, g: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
    """The phone's constant biases and the building's compass disturbance on a noisy reading
    (``imu.gravity_bias_sigma_deg``, ``yaw_bias_sigma_deg``, ``magnetic_disturbance``); a scene
    naming none gets its reading back untouched (the same bytes as before they existed)."""
    im = scene.imu
    if im.gravity_bias_sigma_deg is None and im.yaw_bias_sigma_deg is None and im.magnetic_disturbance is None:
        return g, yaw
    from .errors_model import imu_bias, magnetic_yaw_error

    b = imu_bias(scene)
    g = g / np.linalg.norm(g) + b.gravity_c
    return g, yaw + b.yaw_rad + float(magnetic_yaw_error(scene, np.asarray(pose.C[:2]))[0])
