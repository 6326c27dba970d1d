"""The preset scenes/office-panels.yaml (issue 18): an office of 60 x 60 cm panels in a 1.2 m grid,
in the leaderboard's suite in decoded mode.  Geometry only (no render): the figures its header
states are recomputed here from the scene, so an edit that moves them fails."""
from __future__ import annotations

import math
import os

import numpy as np

from benchmark.world import geometry as G
from benchmark.core import frames
from benchmark.run import leaderboard as lb
from benchmark.core.camera import Camera
from benchmark.run.plan import plan
from benchmark.scene import load_scene, scene_from_dict

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, "scenes", "office-panels.yaml")
POSES = 20


def test_the_preset_is_the_issues_office():
    s = load_scene(SCENE)                       # validated: every cross-field check passed
    assert s.leds.shape.type == "rectangle" and tuple(s.leds.shape.size_m) == (0.6, 0.6)
    xy = s.led_positions()[:, :2]
    assert len(xy) == 12 and np.allclose(np.diff(np.unique(xy[:, 0])), 1.2)
    assert np.allclose(np.diff(np.unique(xy[:, 1])), 1.2)
    assert np.all(s.led_positions()[:, 2] == s.room.size_m[2])          # in the ceiling
    table = s.room.furniture[0]
    assert table.type == "table" and table.glossy
    assert isinstance(s.room.materials.walls.reflectance, tuple)        # coloured walls
    kinds = {amb.type: amb for _, amb in s.room.ambients}
    lamp = kinds["fixture"]
    assert set(kinds) == {"window", "fixture"} and lamp.flickers and lamp.height_m < 1.0
    assert s.evaluation.mode == "decoded" and s.poses.type == "random"


def test_its_plan_has_one_frame_per_pose():
    s = load_scene(SCENE)
    frames = plan(s)
    assert s.poses.count == POSES and len(frames) == POSES == len(G.frames_of(s))
    assert [f.frame_id for f in frames] == list(range(POSES))
    assert all(f.active == tuple(range(12)) for f in frames)             # every panel on


def test_it_is_in_the_suite_in_decoded_mode():
    e = next((e for e in lb.SUITE.entries if e.scene == "office-panels"), None)
    assert e is not None and e.mode == "decoded" and e.seed == load_scene(SCENE).seed


def test_the_wide_front_camera_has_its_published_field_of_view():
    """97 degrees across the diagonal (the camera file's source): 2 atan(d / 2f)."""
    spec = load_scene(SCENE).camera
    assert spec.name == "Pixel 3 front wide"
    w, h = spec.resolution_px
    f_px = spec.focal_length_mm / spec.pixel_size_mm[0]
    assert abs(math.degrees(2 * math.atan(math.hypot(w, h) / 2 / f_px)) - 97.0) < 0.1


def test_the_panels_in_view_are_as_the_header_says():
    """Whole panels in view (benchmark.core.frames.visible) over the preset's poses: 2.85 on
    average, 60 % of the frames with 3 or more (as the file's header states)."""
    s = load_scene(SCENE)
    cam, leds = Camera.from_spec(s.camera, 1.0), G.led_map(s)
    n = np.array([frames.visible(cam, p, leds).sum() for p in G.poses(s)])
    assert n.sum() == 57 and np.mean(n >= 3) == 0.6


def test_the_whiteboards_mirror_images_are_as_the_header_says():
    """Frames with a panel's mirror image in view (benchmark.world.mirrors, the ground truth's mirror
    geometry): 2 of the preset's 20 poses, 32 of 200 (16 %), all in the whiteboard, none whole
    (the board's edge or the frame's cuts each); the glossy table and floor show none."""
    from benchmark.world.mirrors import images_in_view
    s = load_scene(SCENE)
    board = next(i for i, f in enumerate(s.room.furniture) if f.type == "board")
    assert s.room.furniture[board].glossy
    d = s.to_dict()
    d["poses"]["count"] = 200
    s200 = scene_from_dict(d)
    cam, leds = Camera.from_spec(s.camera, s.render.scale), G.led_map(s)
    rows = [images_in_view(s200, cam, p, leds) for p in G.poses(s200)]
    assert {r["surface"] for rr in rows for r in rr} == {f"furniture.{board}"}
    assert not any(r["whole"] for rr in rows for r in rr)
    with_image = np.array([len(rr) > 0 for rr in rows])
    assert with_image[:POSES].sum() == 2 and with_image.sum() == 32
