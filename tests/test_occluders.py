"""Furniture that hides LEDs (ray-cast ground truth, rendered consistently) and procedural textures."""
import numpy as np
import pandas as pd
import pytest
import yaml

from benchmark.scene import solids as occluders
from benchmark.run.cli import main
from benchmark.data.reader import open_dataset
from benchmark.core.exceptions import SceneError
from benchmark.scene import Texture, load_scene, scene_from_dict
from benchmark.sensor import decode
from benchmark.render.textures import reflectance_map


def base():
    with open("scenes/ci-small.yaml") as f:
        return yaml.safe_load(f)


# ----------------------------------------------------------------------------------- ray casts
def test_box_cylinder_sphere_segment_tests():
    box = occluders.Box(np.array([0.0, 0.0, 1.0]), np.array([0.5, 0.2, 0.1]), np.radians(90), 0.5)
    o = np.zeros(3)
    hit = lambda prims, t: occluders.blocked(o, np.array(t, float), prims)  # noqa: E731
    assert hit([box], [[0, 0, 2]]).all()                       # straight up through it
    assert not hit([box], [[0, 0, 0.5]]).any()                 # the segment ends below it
    assert hit([box], [[0.0, 0.9, 2.0]]).all()                 # yawed 90°: long along y now
    assert not hit([box], [[0.9, 0.0, 2.0]]).any()             # ... and short along x
    cyl = occluders.Cylinder(np.array([1.0, 0.0]), 0.0, 1.5, 0.2, 0.3)
    assert hit([cyl], [[2.0, 0.0, 0.5]]).all() and not hit([cyl], [[2.0, 0.0, 4.0]]).any()
    assert not hit([cyl], [[0.0, 1.0, 3.0]]).any()
    sph = occluders.Sphere(np.array([0.0, 0.0, 2.0]), 0.1, 0.3)
    assert hit([sph], [[0, 0, 3]]).all() and not hit([sph], [[0.5, 0, 3]]).any()
    assert not hit([sph], [[0, 0, 1.8]]).any()


def test_furniture_validation():
    d = base()
    d["room"]["furniture"] = [{"type": "shelf", "center_m": [1.9, 1.0]}]
    with pytest.raises(SceneError, match=r"room.furniture.0: the shelf is not inside the room"):
        scene_from_dict(d, "s.yaml")
    d["room"]["furniture"] = [{"type": "shelf", "center_m": [1.0, 1.0], "height_m": 2.5}]
    with pytest.raises(SceneError, match="reaches the LEDs"):
        scene_from_dict(d, "s.yaml")
    d["room"]["furniture"] = [{"type": "sofa", "center_m": [1.0, 1.0]}]
    with pytest.raises(SceneError, match="room.furniture.0"):
        scene_from_dict(d, "s.yaml")


def test_fixture_on_an_led_is_refused_in_a_furnished_room():
    # the overlap check once compared the fixture with the last table's footprint, not the LEDs
    d = base()
    d["room"]["ambient"] = {"type": "fixture", "center_m": [0.5, 0.5], "radius_m": 0.1}   # on LED 0
    d["room"]["furniture"] = [{"type": "table", "center_m": [1.5, 1.5], "size_m": [0.4, 0.4]}]
    with pytest.raises(SceneError, match="room.ambient: the fixture overlaps LED 0"):
        scene_from_dict(d, "s.yaml")
    d["room"]["ambient"]["center_m"] = [0.75, 0.75]      # between LEDs 0, 1, 3, 4: 0.35 m from each
    assert scene_from_dict(d, "s.yaml").room.ambient.type == "fixture"


# --------------------------------------------------------------------------------- rendering
@pytest.fixture(scope="module")
def furnished(tmp_path_factory):
    d = base()
    d["poses"]["x_m"] = {"start": 0.7, "stop": 0.7, "num": 1}
    d["poses"]["y_m"] = {"start": 0.7, "stop": 0.7, "num": 1}
    d["room"]["furniture"] = [
        {"type": "table", "center_m": [1.1, 1.0], "size_m": [0.5, 0.3], "height_m": 1.2, "yaw_deg": 5},
        {"type": "person", "center_m": [0.6, 1.3], "height_m": 1.8},
    ]
    d["room"]["materials"]["ceiling"]["texture"] = {"type": "tiles"}
    d["room"]["materials"]["floor"]["texture"] = {"type": "wood"}
    d["room"]["materials"]["walls"]["texture"] = {"type": "paint"}
    d["render"].update(scale=0.5, spp=4)
    root = tmp_path_factory.mktemp("furn")
    p = root / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    assert main(["--quiet", "render", str(p), "--out", str(root / "ds")]) == 0
    return open_dataset(root / "ds")


def test_ground_truth_visibility_accounts_for_furniture(furnished):
    ds = furnished
    _, lp = ds.truth()
    lp = lp[lp.frame_id == 1]          # all nine LEDs on
    from benchmark.core import frames
    from benchmark.world import geometry
    pose = geometry.poses(ds.scene)[0]
    hidden = occluders.occluded(ds.scene, pose, ds.leds)
    in_view = frames.visible(ds.camera, pose, ds.leds)
    assert hidden[in_view].sum() >= 2 and (~hidden[in_view]).sum() >= 2, (hidden, in_view)
    np.testing.assert_array_equal(lp.sort_values("led_id").visible.to_numpy(bool), in_view & ~hidden)
    gt, _ = ds.truth()
    assert int(gt[gt.frame_id == 1].captured_leds.iloc[0]) == int((in_view & ~hidden).sum())
    # the render agrees: an LED the ground truth calls visible shines there, a hidden one does not
    img = decode(ds.image_path(ds.frames.set_index("frame_id").loc[1, "image"])).astype(float)
    peak = {}
    for r in lp.itertuples():
        u, v = int(round(r.u_px)), int(round(r.v_px))
        if 3 <= u < img.shape[1] - 3 and 3 <= v < img.shape[0] - 3:
            peak[r.led_id] = img[v - 2:v + 3, u - 2:u + 3].max()
    # (a disk hidden in part, its centre in view, counts as hidden: like one cut by the frame edge)
    prims = occluders.primitives(ds.scene.room.furniture)
    t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    whole = np.ones(9, bool)                    # every ray to the disk (centre, rim) blocked
    for k in range(9):
        rim = ds.leds.positions[k] + ds.leds.radius_m[k] * np.stack([np.cos(t), np.sin(t), 0 * t], 1)
        whole[k] = occluders.blocked(pose.C, np.vstack([ds.leds.positions[k], rim]), prims).all()
    assert (whole <= hidden).all() and whole.sum() >= 1
    lit = [peak[i] for i in peak if not hidden[i]]
    dark = [peak[i] for i in peak if whole[i]]
    assert lit and dark and min(lit) > 4 * max(dark), (lit, dark)


def test_textures_are_grey_seeded_and_keep_the_mean():
    for kind in ("wood", "tiles", "paint"):
        a = reflectance_map(3, "floor", 0.4, Texture(type=kind), (4.0, 3.0))
        assert a.ndim == 3 and a.shape[2] == 1                   # one channel: spectrally flat
        assert 0.0 <= a.min() and a.max() <= 1.0 and abs(a.mean() - 0.4) < 0.01
        assert a.std() > 0.02                                      # a texture, not a flat grey
        np.testing.assert_array_equal(a, reflectance_map(3, "floor", 0.4, Texture(type=kind), (4.0, 3.0)))
        assert not np.array_equal(a, reflectance_map(4, "floor", 0.4, Texture(type=kind), (4.0, 3.0)))
    hi = reflectance_map(3, "w", 0.97, Texture(type="paint", contrast=1.0), (2.0, 2.0))
    assert hi.max() <= 1.0


def test_textured_room_renders_and_scores(furnished, tmp_path):
    from benchmark.render import builder

    d = builder.room_shapes(furnished.scene)
    assert all(d[k]["bsdf"]["reflectance"]["type"] == "bitmap" for k in ("floor", "ceiling", "wall_x0"))
    assert main(["--quiet", "evaluate", str(furnished.root), "--out", str(tmp_path / "r"),
                 "--solver", "pnp_sqpnp"]) == 0
    m = pd.read_csv(tmp_path / "r" / "metrics.csv")
    assert len(m) == 2


def test_random_offices_hold_furniture_and_textures():
    scenes = [load_scene("scenes/random-offices.yaml", seed=k) for k in range(1, 13)]
    assert {len(s.room.furniture) for s in scenes} == {0, 1, 3}
    assert {s.room.furniture[0].type for s in scenes if s.room.furniture} == {"table"}
    assert all(s.room.materials.ceiling.texture.type == "tiles" for s in scenes)
    assert {s.room.materials.floor.texture.type for s in scenes} == {"wood", "paint"}
