"""The LEDs' mirror images in the room's glossy planes (issue 18; benchmark.world.mirrors): the ground
truth's list of them, a whiteboard in the schema, and what the evaluator reports about the frames
that show one.

Known answers: the images' positions against cv2.projectPoints of the LED centres reflected by
hand; which images a board's edge or a shelf cuts off, from the heights at which each ray meets
the board (computed by hand below); the metrics of a small table worked out by hand.  That the
renderer puts the images there is tests/test_rooms.py's (it renders these scenes).
"""
from __future__ import annotations

import copy
import os
import sys

import numpy as np
import pandas as pd
import pytest

from benchmark.score import metrics as scoring
from benchmark.world.geometry import led_map
from benchmark.world.mirrors import images_in_view, mirrors
from benchmark.run.plan import plan, truth_tables
from benchmark.core.exceptions import SceneError
from benchmark.scene import load_scene, scene_from_dict

sys.path.insert(0, os.path.dirname(__file__))
from mirror_scenes import BOARD_T, ROOT, ci_dict, cv2_project, mirror_scene, mirrored  # noqa: E402


@pytest.mark.parametrize("surface,plane_x,name", [("walls", 0.0, "walls.x0"),
                                                  ("board", BOARD_T, "furniture.0")])
def test_the_ground_truth_lists_each_mirror_image_where_cv2_projects_it(surface, plane_x, name):
    """The nine images, whole, in that surface only (no other wall shows one), at the LED centres
    reflected across its plane and projected by cv2.projectPoints, to 1e-6 px."""
    scene, cam, pose = mirror_scene(0.04, surface)
    rows = sorted(images_in_view(scene, cam, pose, led_map(scene)), key=lambda r: r["led"])
    assert [(r["led"], r["surface"], r["whole"]) for r in rows] == [(i, name, 1) for i in range(9)]
    uv = cv2_project(cam, pose, mirrored(scene, plane_x))
    assert np.abs(np.array([[r["u_px"], r["v_px"]] for r in rows]) - uv).max() < 1e-6


def board_scene(top_m: float, shelf: bool = False):
    """mirror_scene's whiteboard, from 0.2 m up to ``top_m``; with ``shelf``, a 0.95 m tall shelf
    at x 0.1..0.3 m across the room in front of it."""
    scene, cam, pose = mirror_scene(0.04, "board")
    d = scene.to_dict()
    d["room"]["furniture"][0].update(center_m=[1.0, (0.2 + top_m) / 2], size_m=[2.0, top_m - 0.2])
    if shelf:
        d["room"]["furniture"].append({"type": "shelf", "center_m": [0.2, 1.0], "size_m": [0.2, 2.0],
                                       "height_m": 0.95})
    return scene_from_dict(d), cam, pose


# By hand: the camera (at x = 1, z = 0) sees the image of a point at (x, z = 2.2) where its ray
# meets the board's face (x = 0.02) at z = 2.2 (1 - 0.02) / (1 - 0.02 + x - 0.02).  The LEDs at
# x = 0.5: z = 1.477 m for the centre, 1.437 to 1.518 m for the rim (x = 0.46 to 0.54); at x = 1.0:
# 1.078 to 1.122 m; at x = 1.5: 0.862 to 0.890 m.
@pytest.mark.parametrize("top_m,want", [
    (2.0, {0.5: 1, 1.0: 1, 1.5: 1}),          # every image whole
    (1.45, {0.5: 0, 1.0: 1, 1.5: 1}),         # the edge cuts x = 0.5's: its centre above it, a rim point below
    (1.40, {1.0: 1, 1.5: 1}),                 # x = 0.5's image is above the board: not listed
])
def test_a_boards_edge_cuts_the_images_where_the_rays_meet_it(top_m, want):
    scene, cam, pose = board_scene(top_m)
    leds = led_map(scene)
    got = {float(leds.positions[r["led"], 0]): set() for r in images_in_view(scene, cam, pose, leds)}
    for r in images_in_view(scene, cam, pose, leds):
        got[float(leds.positions[r["led"], 0])].add(r["whole"])
    assert got == {x: {w} for x, w in want.items()}, got


def test_a_shelf_in_front_of_the_board_hides_the_low_images():
    """The ray to a board point at height z crosses the shelf's face (x = 0.3) at
    z (1 - 0.3) / (1 - 0.02) = 0.714 z: below its 0.95 m top for z < 1.33 m, i.e. the images of
    the LEDs at x = 1.0 and 1.5; those at x = 0.5 (z >= 1.437) pass above it."""
    scene, cam, pose = board_scene(2.0, shelf=True)
    leds = led_map(scene)
    rows = images_in_view(scene, cam, pose, leds)
    assert sorted(r["led"] for r in rows) == sorted(np.nonzero(leds.positions[:, 0] == 0.5)[0])
    assert {r["whole"] for r in rows} == {1}


def test_a_matt_room_has_no_mirrors_and_its_dataset_no_mirror_table():
    s = load_scene(os.path.join(ROOT, "scenes", "ci-small.yaml"))
    assert mirrors(s) == [] and "truth/mirror_images.csv" not in truth_tables(s, plan(s))


def test_the_truth_table_lists_the_images_of_the_leds_switched_on_only():
    """ci-small's grid poses under mirror-like walls: each frame lists the images of its active
    LEDs only, and the frames of one pose list the same images of the LEDs they share."""
    d = ci_dict()
    d["room"]["materials"]["walls"] = {"reflectance": 0.5, "roughness": 0.0}
    s = scene_from_dict(d)
    frames = plan(s)
    t = truth_tables(s, frames)["truth/mirror_images.csv"]
    assert list(t.columns) == ["frame_id", "led_id", "surface", "u_px", "v_px", "whole"] and len(t)
    by_frame = {f.frame_id: f for f in frames}
    for fid, g in t.groupby("frame_id"):
        assert set(g.led_id) <= set(by_frame[fid].active)
    full = {f.pose.pose_id: f.frame_id for f in frames if len(f.active) == 9}
    for f in frames:
        if len(f.active) < 9:
            a = t[t.frame_id == f.frame_id].drop(columns="frame_id").reset_index(drop=True)
            b = t[(t.frame_id == full[f.pose.pose_id]) & t.led_id.isin(f.active)]
            assert a.equals(b.drop(columns="frame_id").reset_index(drop=True))


@pytest.mark.parametrize("board,msg", [
    ({"center_m": [1.0, 1.0], "size_m": [2.4, 1.0]}, "room.furniture.0: the board is not inside the room"),
    ({"center_m": [1.0, 0.4], "size_m": [1.0, 1.0]}, "room.furniture.0.center_m: the board"),
    ({"center_m": [1.0, 1.7], "size_m": [1.0, 1.0]}, "room.furniture.0: the board (2.2 m) reaches the LEDs"),
    ({"center_m": [1.0, 1.0], "wall": "z0"}, "room.furniture.0"),
    ({"center_m": [1.0, 1.0], "thickness_m": 0.5}, "room.furniture.0"),
])
def test_bad_boards_are_refused_naming_the_key(board, msg):
    d = ci_dict()
    d["room"]["furniture"] = [{"type": "board", "wall": "x1", **board}]
    with pytest.raises(SceneError) as e:
        scene_from_dict(d)
    assert msg in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_a_board_dumps_and_loads_back():
    scene, _, _ = mirror_scene(0.04, "board")
    d = scene.to_dict()
    assert d["room"]["furniture"][0]["wall"] == "x0" and scene_from_dict(copy.deepcopy(d)) == scene


# ----------------------------------------------------------------------------- the evaluator
def test_metrics_without_the_mirror_frames_by_hand():
    """Five frames of one solver; frames 1 and 3 show a mirror image (2 and 1 of them), frame 3 also
    a cut LED; frame 4 failed (a wrong root).  PE 0.01, 0.03, 0.02, 0.02, 0.40 m.
    Without the mirror frames (0, 2, 4): RMSE over 0 and 2 = sqrt((0.01² + 0.02²) / 2) = 0.015811 m,
    fail rate 1/3; without the cut one (0, 1, 2, 4): sqrt((0.01² + 0.03² + 0.02²) / 3) = 0.021602 m,
    1/4."""
    pe = np.array([0.01, 0.03, 0.02, 0.02, 0.40])
    per = pd.DataFrame({"frame_id": range(5), "solver": "s", "led_count": 9, "ok": True,
                        "x_m": pe, "y_m": 0.0, "z_m": 0.0, "true_x_m": 0.0, "true_y_m": 0.0, "true_z_m": 0.0,
                        "time_ms": 1.0})
    images = pd.DataFrame({"frame_id": [1, 1, 3], "led_id": [0, 4, 2]})
    per = per.merge(scoring.mirror_images(images, range(5)), on="frame_id")
    per["cut_leds"] = [0, 0, 0, 1, 0]
    assert per.mirror_images.tolist() == [0, 2, 0, 1, 0]
    m = scoring.metrics(scoring.score_frames(per)).iloc[0]
    assert m.n_mirror_frames == 2 and m.n_cut_frames == 1
    assert abs(m.rmse_3d_unmirrored_m - np.sqrt((0.01 ** 2 + 0.02 ** 2) / 2)) < 1e-12
    assert abs(m.fail_rate_unmirrored - 1 / 3) < 1e-12
    assert abs(m.rmse_3d_uncut_m - np.sqrt((0.01 ** 2 + 0.03 ** 2 + 0.02 ** 2) / 3)) < 1e-12
    assert abs(m.fail_rate_uncut - 1 / 4) < 1e-12
    assert abs(m.fail_rate - 1 / 5) < 1e-12
    cols = list(scoring.metrics(scoring.score_frames(per.drop(columns="cut_leds"))).columns)
    assert cols[-3:] == list(scoring.MIRROR_COLUMNS) and "n_cut_frames" not in cols


def test_the_leaderboard_shows_the_mirror_frames_where_the_metrics_have_them():
    """The metrics above in a scene's leaderboard (RMSE_3D over frames 0-3: sqrt(18e-4 / 4) m): its
    second table holds the frames with a mirror image and the results without them (mm, %); a
    scene without those columns has none."""
    from benchmark.report.markdown import leaderboard_md
    pe = np.array([0.01, 0.03, 0.02, 0.02, 0.40])
    per = pd.DataFrame({"frame_id": range(5), "solver": "s", "led_count": 9, "ok": True, "x_m": pe,
                        "y_m": 0.0, "z_m": 0.0, "true_x_m": 0.0, "true_y_m": 0.0, "true_z_m": 0.0,
                        "mirror_images": [0, 2, 0, 1, 0]})
    m = scoring.metrics(scoring.score_frames(per))
    md = leaderboard_md([("glossy", m, {}), ("matt", m.drop(columns=list(scoring.MIRROR_COLUMNS)), {})])
    glossy, matt = md[md.index("## glossy"):md.index("## matt")], md[md.index("## matt"):]
    head = "| solver | RMSE_3D | failed | frames with a mirror image | RMSE_3D without them | failed without them |"
    assert head in glossy and "| s | 21.2 | 20.0 % | 2 | 15.8 | 33.3 % |" in glossy, glossy
    assert "frames with a mirror image" not in matt
