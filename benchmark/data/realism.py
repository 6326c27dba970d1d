"""The real world's errors in a dataset: what a solver is told apart from what is true.

A scene's ``errors:`` section (and the IMU's bias keys) makes the told files differ from the truth:

* ``camera.json``: the calibrated camera (``errors.calibration``), ``truth/camera.json`` the true one
  (the images are rendered with it); the photometric block is the same in both;
* ``leds.csv``: the surveyed map (``errors.led_survey``), ``truth/leds.csv`` the true positions, with
  each disk's normal ``nx, ny, nz`` when the fixtures are tilted (``errors.led_tilt``);
* ``truth/ground_truth.csv``: the rendered pose (for a moving phone, ``errors.motion``, the pose at
  mid-readout and the motion it was rendered with, :data:`benchmark.world.motion.MOTION_COLUMNS`);
* ``truth/placement.csv`` (``errors.placement`` only): the marked point an experiment would have
  recorded as the ground truth, ``frame_id, x_m, y_m, z_m`` (the true centre plus the pose's
  placement offset).  ``truth/ground_truth.csv`` stays where the phone really was, so that a score
  against the truth and one against the marked points are reported apart.

In a clean scene the told and true files hold the same bytes, and every file a dataset had before
these existed keeps its bytes.
"""
from __future__ import annotations

import json
from typing import Sequence

import numpy as np
import pandas as pd

from benchmark.core.frames import Pose
from benchmark.world.errors import (calibrated_camera, imu_bias, led_normals, placement_offsets,
                                    survey_offsets, surveyed_leds)
from benchmark.world.geometry import led_map
from benchmark.world.motion import MOTION_COLUMNS, truth_row


def _camera_bytes(d: dict) -> str:
    return json.dumps(d, indent=1, sort_keys=True) + "\n"


def told_camera_json(scene, true_json: dict) -> dict:
    """``camera.json``: ``true_json`` (the rendered camera's file) with the calibration's K and
    distortion (``errors.calibration``; ``true_json`` itself without it)."""
    from benchmark.core.camera import Camera

    if scene.errors is None or scene.errors.calibration is None:
        return true_json
    cal = calibrated_camera(scene, Camera.from_json(true_json))
    return {**true_json, "K": cal.K.tolist(), "distortion": cal.dist.tolist()}


def led_tables(scene) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(``leds.csv``, ``truth/leds.csv``): the surveyed map and the true one (with the disks'
    normals when tilted)."""
    from benchmark.data.reader import leds_to_table

    true = led_map(scene)
    truth = leds_to_table(true)
    if scene.errors is not None and scene.errors.led_tilt is not None:
        n = led_normals(scene, true.ids)
        truth = truth.assign(nx=n[:, 0], ny=n[:, 1], nz=n[:, 2])
    surveyed = scene.errors is not None and scene.errors.led_survey is not None
    return leds_to_table(surveyed_leds(scene, true)) if surveyed else leds_to_table(true), truth


def with_motion_columns(gt: pd.DataFrame, poses: dict[int, Pose], pose_of_frame: pd.Series) -> pd.DataFrame:
    """``truth/ground_truth.csv`` with each frame's motion appended (when any pose moves)."""
    if not any(p.moving for p in poses.values()):
        return gt
    rows = [truth_row(poses[int(pose_of_frame[fid])]) for fid in gt.frame_id]
    return gt.assign(**{c: [r[c] for r in rows] for c in MOTION_COLUMNS})


def placement_table(scene, frames: pd.DataFrame, gt: pd.DataFrame) -> pd.DataFrame | None:
    """``truth/placement.csv``: the recorded (marked) centre of each frame, or None without
    ``errors.placement``."""
    if scene.errors is None or scene.errors.placement is None:
        return None
    m = frames[["frame_id", "pose_id"]].merge(gt[["frame_id", "x_m", "y_m", "z_m"]], on="frame_id")
    off = placement_offsets(scene, m.pose_id)
    return pd.DataFrame({"frame_id": m.frame_id, "x_m": m.x_m + off[:, 0], "y_m": m.y_m + off[:, 1],
                         "z_m": m.z_m + off[:, 2]})


def dataset_files(scene, poses: Sequence[Pose], true_camera_json: dict,
                  tables: dict[str, pd.DataFrame]) -> dict[str, str | pd.DataFrame]:
    """Every file of a dataset but the images: the told camera and map, and the truth.
    ``tables``: frames.csv, imu.csv and truth/*.csv as the pipeline computes them."""
    told_leds, true_leds = led_tables(scene)
    by_id = {p.pose_id: p for p in poses}
    frames = tables["frames.csv"]
    gt = with_motion_columns(tables["truth/ground_truth.csv"], by_id,
                             frames.set_index("frame_id").pose_id)
    out: dict[str, str | pd.DataFrame] = {
        "camera.json": _camera_bytes(told_camera_json(scene, true_camera_json)),
        "truth/camera.json": _camera_bytes(true_camera_json),
        "leds.csv": told_leds, "truth/leds.csv": true_leds,
        **tables, "truth/ground_truth.csv": gt}
    pl = placement_table(scene, frames, gt)
    if pl is not None:
        out["truth/placement.csv"] = pl
    return out


def errors_summary(scene, poses: Sequence[Pose], true_camera_json: dict) -> dict | None:
    """What the scene's errors drew, for the manifest's ``meta.errors`` (None for a clean scene)."""
    e, im = scene.errors, scene.imu
    imu_set = any(x is not None for x in (im.gravity_bias_sigma_deg, im.yaw_bias_sigma_deg,
                                          im.magnetic_disturbance))
    if e is None and not imu_set:
        return None
    out: dict = {}
    if e is not None and e.calibration is not None:
        told = told_camera_json(scene, true_camera_json)
        out["calibration"] = {"told": {"K": told["K"], "distortion": told["distortion"]},
                              "true": {"K": true_camera_json["K"],
                                       "distortion": true_camera_json["distortion"]}}
    leds = led_map(scene)
    if e is not None and e.led_survey is not None:
        d = survey_offsets(scene, leds.ids)
        out["led_survey"] = {"rms_m": [float(x) for x in np.sqrt((d ** 2).mean(axis=0))],
                             "max_abs_m": float(np.abs(d).max())}
    if e is not None and e.led_tilt is not None:
        n = led_normals(scene, leds.ids)
        tilt = np.degrees(np.arccos(np.clip(-n[:, 2], -1, 1)))
        out["led_tilt"] = {"rms_deg": float(np.sqrt((tilt ** 2).mean())), "max_deg": float(tilt.max())}
    if e is not None and e.placement is not None:
        d = placement_offsets(scene, [p.pose_id for p in poses])
        out["placement"] = {"rms_m": [float(x) for x in np.sqrt((d ** 2).mean(axis=0))]}
    if e is not None and e.motion is not None:
        out["motion"] = {str(p.pose_id): [float(x) for x in (*p.velocity, *p.angular_velocity)]
                         for p in poses}
    if imu_set:
        b = imu_bias(scene)
        out["imu"] = {"gravity_bias_c": [float(x) for x in b.gravity_c], "yaw_bias_rad": b.yaw_rad}
    return out
