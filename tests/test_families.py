"""Scene families: random poses, hex and random LED layouts, rooms / cameras drawn from a seed,
scenes/random-offices.yaml and `occbench render ... --frames N`."""
import json
import math

import numpy as np
import pytest
import yaml

from benchmark.world import geometry
from benchmark.core import frames
from benchmark.run.cli import main
from benchmark.data.reader import open_dataset
from benchmark.scene import CAMERAS_DIR, load_scene, scene_from_dict
from benchmark.core.exceptions import SceneError


def base():
    with open("scenes/ci-small.yaml") as f:
        return yaml.safe_load(f)


def with_leds(layout, **leds):
    d = base()
    d["leds"].update(layout=layout, activation_order=None, counts=None, modulation={"type": "none"})
    d["leds"].update(leds)
    return d


# ---------------------------------------------------------------------------------- layouts
def test_hex_layout_is_a_centred_triangular_lattice():
    s = scene_from_dict(with_leds({"type": "hex", "rows": 3, "cols": 4, "pitch_m": 0.4}))
    xy = s.led_positions()[:, :2]
    assert s.leds.n == 12 and xy.shape == (12, 2)
    d = np.sqrt(((xy[:, None] - xy[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(d.min(1), 0.4)                 # nearest neighbours at the pitch
    inner = np.argmin(np.abs(xy - xy.mean(0)).sum(1))
    assert np.sum(np.isclose(d[inner], 0.4)) == 6             # an inner LED has six of them
    lo, hi = xy.min(0), xy.max(0)
    np.testing.assert_allclose((lo + hi) / 2, [1.0, 1.0])     # centred on the room
    np.testing.assert_allclose(hi[1] - lo[1], 2 * 0.4 * math.sqrt(3) / 2)


def test_random_layout_count_spacing_area_and_seed():
    lay = {"type": "random", "count": 12, "min_spacing_m": 0.35, "margin_m": 0.3}
    a = scene_from_dict(with_leds(lay))
    xy = a.led_positions()[:, :2]
    assert len(xy) == 12
    d = np.sqrt(((xy[:, None] - xy[None]) ** 2).sum(-1)) + np.eye(12) * 9
    assert d.min() >= 0.35
    assert (xy >= 0.3).all() and (xy <= 2.0 - 0.3).all()
    np.testing.assert_array_equal(xy, scene_from_dict(with_leds(lay)).led_positions()[:, :2])
    other = scene_from_dict({**with_leds(lay), "seed": 8}).led_positions()[:, :2]
    assert not np.allclose(xy, other)
    boxed = scene_from_dict(with_leds({**lay, "count": 4, "area_m": [[0.5, 0.5], [1.5, 1.0]]}))
    bx = boxed.led_positions()[:, :2]
    assert (bx[:, 0] >= 0.5).all() and (bx[:, 0] <= 1.5).all() and (bx[:, 1] <= 1.0).all()


@pytest.mark.parametrize("layout,msg", [
    ({"type": "random", "count": 40, "min_spacing_m": 0.6}, "could place only"),
    ({"type": "random", "count": 3, "min_spacing_m": 0.01}, "less than one LED diameter"),
    ({"type": "random", "count": 3, "min_spacing_m": 0.2, "area_m": [[1.5, 0.5], [0.5, 1.5]]}, "area_m"),
    ({"type": "hex", "rows": 3, "cols": 9, "pitch_m": 0.5}, "outside the room"),
    ({"type": "hex", "rows": 2, "cols": 2, "pitch_m": 0.05}, "overlap"),
])
def test_impossible_layouts_are_named(layout, msg):
    with pytest.raises(SceneError, match=msg) as e:
        scene_from_dict(with_leds(layout), "s.yaml")
    assert "layout" in str(e.value) and "\n" not in str(e.value)


def test_frequencies_from_start_and_step_and_leds_default_to_the_ceiling():
    d = with_leds({"type": "hex", "rows": 2, "cols": 3, "pitch_m": 0.5},
                  modulation={"type": "frequency", "start_hz": 1000, "step_hz": 250})
    del d["leds"]["height_m"]
    s = scene_from_dict(d)
    assert s.leds.modulation.frequencies_hz == [1000, 1250, 1500, 1750, 2000, 2250]
    assert s.leds.height_m == s.room.size_m[2]
    d["leds"]["modulation"]["frequencies_hz"] = [1] * 6
    with pytest.raises(SceneError, match="not both"):
        scene_from_dict(d)


# ------------------------------------------------------------------------------------ poses
def random_poses(**p):
    d = base()
    d["poses"] = {"type": "random", "count": 3000, **p}
    return scene_from_dict(d)


def tilts(scene):
    R = np.array([q.R_wc for q in geometry.poses(scene)])
    return np.degrees(np.arccos(np.clip(R[:, 2, 2], -1, 1))), R


def test_random_poses_count_ranges_and_yaw():
    s = random_poses(x_m=[0.5, 1.5], y_m=[0.6, 0.9], z_m=[0.0, 1.2], yaw_deg=[-30, 30])
    P = geometry.poses(s)
    C = np.array([p.C for p in P])
    assert len(P) == 3000 and len(geometry.frames_of(s)) == 3000 * len(s.leds.led_counts)
    for k, (lo, hi) in enumerate([(0.5, 1.5), (0.6, 0.9), (0.0, 1.2)]):
        assert lo <= C[:, k].min() < lo + 0.01 and hi - 0.01 < C[:, k].max() <= hi
    yaw = np.degrees([frames.imu_from_rotation(p.R_wc)[1] for p in P])
    assert -30 <= yaw.min() < -29 and 29 < yaw.max() <= 30          # flat phones: yaw is the heading
    d = random_poses(margin_m=0.5)                                      # default x, y: the room less a margin
    C = np.array([p.C for p in geometry.poses(d)])
    assert C[:, :2].min() >= 0.5 and C[:, :2].max() <= 1.5 and (C[:, 2] == 0).all()


def test_random_poses_do_not_depend_on_the_count():
    a = geometry.poses(random_poses(count=50, z_m=[0, 1], tilt_deg=[0, 20]))
    b = geometry.poses(random_poses(count=7, z_m=[0, 1], tilt_deg=[0, 20]))
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p.C, q.C)
        np.testing.assert_array_equal(p.R_wc, q.R_wc)


def test_tilt_distributions():
    t, R = tilts(random_poses(tilt_deg=[10, 20]))
    assert 10 <= t.min() < 10.2 and 19.8 < t.max() <= 20 and abs(np.median(t) - 15) < 0.5
    t, _ = tilts(random_poses(tilt_deg={"distribution": "cap", "range_deg": [0, 40]}))
    # uniform over the cap: cos(tilt) uniform in [cos 40°, 1], so the median is at acos((1 + cos 40°)/2)
    assert abs(np.median(t) - np.degrees(np.arccos((1 + np.cos(np.radians(40))) / 2))) < 1.0
    t, _ = tilts(random_poses(tilt_deg={"distribution": "normal", "sigma_deg": 8, "max_deg": 40}))
    assert t.max() <= 40 and abs(np.sqrt((t ** 2).mean()) - 8) < 0.4      # half-normal: RMS = sigma
    t, _ = tilts(random_poses(tilt_deg={"distribution": "normal", "sigma_deg": 30, "max_deg": 10}))
    assert t.max() <= 10 and t.mean() > 4                                  # truncated at max_deg
    # the tilt direction is uniform: the optical axes' mean horizontal component vanishes
    _, R = tilts(random_poses(tilt_deg=[20, 20]))
    assert np.abs(R[:, :2, 2].mean(0)).max() < 0.02


@pytest.mark.parametrize("poses,msg", [
    ({"tilt_deg": [0, 95]}, "less than 90"),
    ({"tilt_deg": {"distribution": "normal"}}, "sigma_deg"),
    ({"tilt_deg": {"distribution": "cap", "range_deg": [30, 10]}}, "not a range"),
    ({"yaw_deg": [-200, 200]}, "more than 360"),
    ({"margin_m": 1.5}, "leaves no room"),
    ({"z_m": [0, 3]}, "below the LEDs"),
])
def test_bad_random_poses_are_named(poses, msg):
    d = base()
    d["poses"] = {"type": "random", "count": 3, **poses}
    with pytest.raises(SceneError, match=msg) as e:
        scene_from_dict(d, "s.yaml")
    assert "poses" in str(e.value)


# --------------------------------------------------------------------------------- families
def test_a_family_resolves_from_its_seed():
    a, b = load_scene("scenes/random-offices.yaml"), load_scene("scenes/random-offices.yaml")
    assert a.to_dict() == b.to_dict()
    rooms, cams, layouts = set(), set(), set()
    phones = {yaml.safe_load(p.read_text())["name"] for p in CAMERAS_DIR.glob("*.yaml")}
    for seed in range(1, 16):
        s = load_scene("scenes/random-offices.yaml", seed=seed)
        W, D, H = s.room.size_m
        assert 3.0 <= W <= 6.0 and 3.0 <= D <= 5.0 and 2.6 <= H <= 3.2 and s.leds.height_m == H
        rooms.add(s.room.size_m)
        cams.add(s.camera.name)
        layouts.add(s.leds.layout.type)
        text = json.dumps(s.to_dict())
        assert all(f'"{k}"' not in text for k in ("uniform", "randint", "choice"))   # fully resolved
    assert len(rooms) == 15 and cams <= phones and len(cams) == 3 and layouts == {"grid", "hex", "random"}


@pytest.mark.parametrize("node,msg", [
    ({"uniform": [3.0, 2.0]}, "room.size_m.0: uniform"),
    ({"uniform": "big"}, "room.size_m.0: uniform"),
    ({"randint": [1.5, 3]}, "randint"),
    ({"choice": []}, "choice"),
])
def test_bad_random_values_are_named(tmp_path, capsys, node, msg):
    d = base()
    d["room"]["size_m"] = [node, 2.0, 2.2]
    p = tmp_path / "f.yaml"
    p.write_text(yaml.safe_dump(d))
    assert main(["--quiet", "render", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0] and str(p) in err[0], err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow   # 15 s: a render and a run
def test_random_offices_renders_its_first_frames_and_scores(tmp_path):
    out = tmp_path / "ds"
    assert main(["--quiet", "render", "scenes/random-offices.yaml", "--frames", "3", "--seed", "4",
                 "--out", str(out), "--scale", "0.04", "--spp", "4"]) == 0
    ds = open_dataset(out)
    assert len(ds.frames) == 3 and sorted(ds.frames.pose_id) == [0, 1, 2]
    resolved = load_scene("scenes/random-offices.yaml", seed=4)
    assert ds.scene.room.size_m == resolved.room.size_m and ds.scene.seed == 4
    assert ds.scene.camera.name == resolved.camera.name
    rep = tmp_path / "r"
    assert main(["--quiet", "evaluate", str(out), "--out", str(rep), "--solver", "pnp_sqpnp"]) == 0
    assert (rep / "metrics.csv").exists()


def test_frames_counts_whole_poses(tmp_path):
    out = tmp_path / "ds"      # ci-small: 2 frames per pose; 3 frames -> the first 2 poses
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--frames", "3", "--out", str(out),
                 "--scale", "0.25", "--spp", "4"]) == 0
    assert sorted(set(open_dataset(out).frames.pose_id)) == [0, 1]
