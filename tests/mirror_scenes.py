"""Scenes with a mirror-like surface for the mirror-image tests (tests/test_rooms.py renders
them, tests/test_mirrors.py checks the ground truth's mirror geometry on them): no Mitsuba here."""
from __future__ import annotations

import os

import numpy as np

from benchmark.core.camera import Camera
from benchmark.core.frames import Pose
from benchmark.world.geometry import led_map
from benchmark.scene import load_scene, scene_from_dict

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROUGH_MIRROR = 0.0            # a perfectly smooth coat (Mitsuba's plastic): a mirror-like gloss


def ci_dict() -> dict:
    return load_scene(os.path.join(ROOT, "scenes", "ci-small.yaml")).to_dict()


BOARD_T = 0.02               # the whiteboard's thickness: its face at x = 0.02 m


def mirror_scene(radius_m: float, surface: str = "walls", **sensor) -> tuple:
    """ci-small with mirror-like walls (grey, a smooth coat), or (``surface="board"``) matt walls
    and a mirror-like whiteboard covering wall x0 from 0.2 to 2.0 m, a narrow camera (fx = 600 px,
    320 x 240, ci-small's distortion; paths of two bounces) on the floor at the room's centre looking up at 48 degrees
    towards wall x0: the frame holds the nine LEDs' mirror images and none of the LEDs."""
    d = ci_dict()
    d["leds"]["shape"]["radius_m"] = radius_m
    if surface == "board":
        d["room"]["furniture"] = [{"type": "board", "wall": "x0", "center_m": [1.0, 1.1],
                                   "size_m": [2.0, 1.8], "thickness_m": BOARD_T, "reflectance": 0.5,
                                   "roughness": ROUGH_MIRROR}]
    else:
        d["room"]["materials"]["walls"] = {"reflectance": 0.5, "roughness": ROUGH_MIRROR}
    d["camera"].update(resolution_px=[320, 240], focal_length_mm=1.5, principal_point_px=None)
    d["camera"]["sensor"].update(sensor)
    d["render"]["max_depth"] = 2            # camera -> wall -> LED: the reflection, and cheap
    scene = scene_from_dict(d)
    cam = Camera.from_spec(scene.camera, 1.0)
    z = np.array([-2.0, 0.0, 2.2])
    z /= np.linalg.norm(z)
    x = np.array([0.0, 1.0, 0.0])
    pose = Pose(0, np.array([1.0, 1.0, 0.0]), np.column_stack([x, np.cross(z, x), z]))
    return scene, cam, pose


def mirrored(scene, plane_x: float = 0.0) -> np.ndarray:
    """The LED centres reflected across the plane x = ``plane_x`` (wall x0's, or a board's face)."""
    P = led_map(scene).positions.copy()
    P[:, 0] = 2 * plane_x - P[:, 0]
    return P


def cv2_project(cam, pose, P) -> np.ndarray:
    import cv2
    rvec = cv2.Rodrigues(pose.R_wc.T)[0]
    return cv2.projectPoints(P, rvec, -pose.R_wc.T @ pose.C, cam.K, cam.dist)[0][:, 0]
