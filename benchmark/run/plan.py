"""A scene's frames planned (each pose × each LED count) and the tables that describe them: frames,
IMU priors, ground truth, the told camera."""
from __future__ import annotations

import posixpath
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd

from benchmark.core.camera import Camera
from benchmark.core.frames import Pose, visible
from benchmark.data.reader import OPTIONAL_TABLES
from benchmark.data.shards import shard_name, shard_of
from benchmark.scene import Scene
from benchmark.scene.solids import occluded
from benchmark.sensor import photometric_calibration
from benchmark.world import geometry, mirrors
from benchmark.world.geometry import led_map

MIRROR_TRUTH = tuple(OPTIONAL_TABLES["truth/mirror_images.csv"])   # its columns, in order


def image_name(frame_id: int, output: str) -> str:
    """A frame's file in the dataset: ``images/frame_000123.png``, or ``.jpg`` where the sensor's
    ``output`` is ``jpeg`` (the one place the name and extension are decided)."""
    return f"images/frame_{frame_id:06d}.{'jpg' if output == 'jpeg' else 'png'}"


@dataclass(frozen=True)
class FramePlan:
    frame_id: int
    pose: Pose
    led_count: int
    active: tuple[int, ...]
    image: str


def plan(scene: Scene, shards: int | None = None) -> list[FramePlan]:
    """Every frame of the scene: each pose × each LED count, in a fixed order.  With ``shards``,
    each frame's image is a member of its pose's tar shard (:mod:`benchmark.data.shards`)."""
    order, counts = scene.leds.order, scene.leds.led_counts
    poses = geometry.poses(scene)
    out = []
    for i, p in enumerate(poses):
        for j, k in enumerate(counts):
            fid = p.pose_id * len(counts) + j
            image = image_name(fid, scene.camera.sensor.output)
            if shards:
                image = f"{shard_name(shard_of(i, len(poses), shards))}/{posixpath.basename(image)}"
            out.append(FramePlan(fid, p, k, tuple(order[:k]), image))
    if len({fr.image for fr in out}) != len(out):        # (the reader refuses such a dataset)
        raise ValueError("plan: two frames name one image")
    return out


def scene_camera(scene: Scene) -> Camera:
    return Camera.from_spec(scene.camera, scene.render.scale)


# ------------------------------------------------------------------------------ ground truth
def truth_tables(scene: Scene, frames: Sequence[FramePlan]) -> dict[str, pd.DataFrame]:
    """frames.csv, imu.csv and truth/*.csv: pure functions of the scene, no rendering needed."""
    cam, leds = scene_camera(scene), led_map(scene)
    f_rows, gt_rows, lp_rows, imu_rows = [], [], [], []
    vis_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    glossy = mirrors.mirrors(scene)
    mir_rows: list[dict] = []
    mir_cache: dict[int, list[dict]] = {}
    for fr in frames:
        p = fr.pose
        if p.pose_id not in vis_cache:
            vis_cache[p.pose_id] = (visible(cam, p, leds) & ~occluded(scene, p, leds),   # furniture
                                    cam.project(leds.positions, p.R_wc, p.C))
        vis, uv = vis_cache[p.pose_id]
        active = np.zeros(len(leds), bool)
        active[list(fr.active)] = True
        f_rows.append(frame_row(fr))
        q = p.quaternion
        gt_rows.append({"frame_id": fr.frame_id, "x_m": p.C[0], "y_m": p.C[1], "z_m": p.C[2],
                        "qw": q[0], "qx": q[1], "qy": q[2], "qz": q[3],
                        "captured_leds": int((vis & active).sum())})
        for i in fr.active:
            lp_rows.append({"frame_id": fr.frame_id, "led_id": int(leds.ids[i]), "u_px": uv[i, 0],
                            "v_px": uv[i, 1], "visible": int(vis[i])})
        if glossy:
            if p.pose_id not in mir_cache:
                mir_cache[p.pose_id] = mirrors.images_in_view(scene, cam, p, leds, glossy)
            mir_rows += [{"frame_id": fr.frame_id, "led_id": int(leds.ids[r["led"]]),
                          **{k: r[k] for k in MIRROR_TRUTH[2:]}}
                         for r in mir_cache[p.pose_id] if active[r["led"]]]
        imu_rows.append(imu_row(scene, fr))
    out = {"frames.csv": pd.DataFrame(f_rows), "imu.csv": pd.DataFrame(imu_rows),
           "truth/ground_truth.csv": pd.DataFrame(gt_rows), "truth/led_pixels.csv": pd.DataFrame(lp_rows)}
    if glossy:          # a room with no glossy plane has none (and its dataset the files it had)
        out["truth/mirror_images.csv"] = pd.DataFrame(mir_rows, columns=list(MIRROR_TRUTH))
    return out


def frame_row(fr: FramePlan) -> dict:
    """The frame's row of frames.csv."""
    return {"frame_id": fr.frame_id, "pose_id": fr.pose.pose_id, "led_count": fr.led_count,
            "active_leds": " ".join(map(str, fr.active)), "image": fr.image}


def imu_row(scene: Scene, fr: FramePlan) -> dict:
    """The frame's row of imu.csv: the phone's gravity and compass reading."""
    imu = geometry.simulate_imu(scene, fr.pose, fr.frame_id)
    return {"frame_id": fr.frame_id, "gravity_x": imu.gravity_c[0], "gravity_y": imu.gravity_c[1],
            "gravity_z": imu.gravity_c[2], "yaw_rad": imu.yaw_rad}


def frame_inputs(scene: Scene, fr: FramePlan) -> dict:
    """A shard's ``frame_000123.json``: what a solver is given with the image (its rows of
    frames.csv and imu.csv, the same numbers)."""
    imu = imu_row(scene, fr)
    return {"frame_id": fr.frame_id, "pose_id": fr.pose.pose_id, "led_count": fr.led_count,
            "active_leds": [int(i) for i in fr.active],
            "gravity_c": [float(imu[f"gravity_{a}"]) for a in "xyz"], "yaw_rad": float(imu["yaw_rad"])}


def sparse_poses(scene: Scene, frames: Sequence[FramePlan], min_leds: int = 3) -> list[tuple[int, int]]:
    """(pose_id, captured) for poses that capture fewer than ``min_leds`` of the LEDs switched on."""
    cam, leds = scene_camera(scene), led_map(scene)
    out = []
    for fr in frames:
        n = int(((visible(cam, fr.pose, leds) & ~occluded(scene, fr.pose, leds))[list(fr.active)]).sum())
        if n < min_leds:
            out.append((fr.pose.pose_id, fr.led_count, n))
    return out


# ---------------------------------------------------------------------------------- render
def camera_json(scene: Scene) -> dict:
    cam = scene_camera(scene)
    d = cam.to_json()
    d["photometric"] = photometric_calibration(scene.camera, scene.render.scale)
    # What a photometric solver must know of the lights: their mean output over a frame.
    mod = scene.leds.modulation
    d["photometric"]["modulation_mean"] = {"none": 1.0, "frequency": getattr(mod, "duty", 1.0),
                                           "ook": 0.5}[mod.type]
    d["sensor"] = scene.camera.sensor.model_dump(mode="json")
    return d
