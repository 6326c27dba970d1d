"""The scene's world resolved: its LED map, its camera poses (with the motion its errors draw)
and each frame's simulated IMU reading, every draw seeded from the scene seed and the item's ids."""
from __future__ import annotations

import numpy as np

from benchmark.core.camera import Camera
from benchmark.core.frames import ImuPrior, LedMap, Pose, imu_from_rotation, phone_rotation, rotvec_to_matrix
from benchmark.core.seeds import rng
from benchmark.scene import GridPoses, Range, Scene


# ------------------------------------------------------------------------------------ the scene
def led_map(scene: Scene) -> LedMap:
    pos = scene.led_positions()
    n = len(pos)
    mod = scene.leds.modulation
    freq = np.asarray(mod.frequencies_hz, dtype=float) if mod.type == "frequency" else np.zeros(n)
    normals = None
    if scene.errors is not None and scene.errors.led_tilt is not None:
        from benchmark.world.errors import led_normals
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
    from benchmark.core.exceptions import SceneError
    from benchmark.world.motion import Readout, draw_motion, with_motion

    half = -Readout.of(scene, Camera.from_spec(scene.camera, scene.render.scale)).span[0]
    need = mo.speed_m_s * half
    low = [p for p in poses_ if p.C[2] < need]
    if low:
        raise SceneError(f"errors.motion: speed_m_s {mo.speed_m_s:g} moves a phone {need * 1e3:.1f} mm "
                         f"over half a frame, but pose {low[0].pose_id} stands at poses.z_m "
                         f"{low[0].C[2]:g} m: put the poses at least {need:.4f} m above the floor")
    return [with_motion(p, *draw_motion(scene.seed, p.pose_id, mo.speed_m_s, mo.angular_rate_deg_s))
            for p in poses_]


def frames_of(scene: Scene) -> list[tuple[int, int, int]]:
    """(frame_id, pose_index, led_count) for every frame the scene defines."""
    counts = scene.leds.led_counts
    n_poses = len(poses(scene)) if scene.poses.type == "grid" else scene.poses.count
    return [(p * len(counts) + j, p, k) for p in range(n_poses) for j, k in enumerate(counts)]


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
    from benchmark.world.errors import imu_bias, magnetic_yaw_error

    b = imu_bias(scene)
    g = g / np.linalg.norm(g) + b.gravity_c
    return g, yaw + b.yaw_rad + float(magnetic_yaw_error(scene, np.asarray(pose.C[:2]))[0])
