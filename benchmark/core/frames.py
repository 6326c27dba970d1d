"""Poses, rotations and the LED map: the world frame's records and conversions (quaternions,
rotation vectors, a phone's yaw and tilt, gravity and compass), and an LED's visibility."""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from benchmark.core.camera import Camera, world_to_camera


@dataclass(frozen=True, eq=False)
class Pose:
    """A camera pose; for a moving phone the pose at mid-readout plus its constant world-frame
    velocity (m/s) and angular velocity (rad/s) over the frame (:mod:`benchmark.world.motion`).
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
    # for photometric solvers (benchmark.core.photometry.radiant_intensity); None: Lambertian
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
