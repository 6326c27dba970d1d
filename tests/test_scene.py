"""Scene files: presets load, bad input gets one line naming the key, exit 2, nothing written."""
import copy
import subprocess
import sys

import numpy as np
import pytest
import yaml

from benchmark.cli import main
from scene_edits import base, edit
from benchmark.scene import SceneError, load_scene, rng, scene_from_dict

PRESETS = ["paper-sim", "paper-exp", "ci-small"]


@pytest.mark.parametrize("name", PRESETS)
def test_presets_validate(name):
    s = load_scene(f"scenes/{name}.yaml")
    assert s.name == name
    assert s.leds.n == 9 and len(s.led_positions()) == 9


def test_paper_sim_is_table_ii():
    s = load_scene("scenes/paper-sim.yaml")
    assert s.room.size_m == (2.0, 2.0, 2.0)
    assert s.camera.resolution_px == (3096, 4128)
    assert s.camera.pixel_size_mm == (0.006, 0.003)
    assert s.camera.focal_length_mm == 3.0
    assert s.camera.principal_point_px == (1548, 2064)
    assert s.leds.led_counts == [3, 4, 5, 6, 7, 8, 9]
    assert s.poses.x_m.num * s.poses.y_m.num == 16


BAD = [
    ("unknown key", edit("room.colour", "blue"), "room.colour", "unknown key"),
    ("missing key", edit("leds.shape", None, delete=True), "leds.shape", "missing"),
    ("wrong type", edit("leds.luminous_flux_lm", "bright"), "leds.luminous_flux_lm", "number"),
    ("negative size", edit("room.size_m", [2.0, -1.0, 2.2]), "room.size_m", "greater than"),
    ("LED outside", edit("leds.layout.center_m", [5.0, 1.0]), "leds.layout", "outside the room"),
    ("camera outside", edit("poses.x_m", {"start": -1.0, "stop": 1.0, "num": 2}), "poses.x_m", "outside the room"),
    ("camera above LEDs", edit("poses.z_m", 2.5), "poses.z_m", "below the LEDs"),
    ("NaN", edit("leds.shape.radius_m", float("nan")), "leds.shape.radius_m", "finite"),
    ("bad order", edit("leds.activation_order", [0, 1, 2]), "leds", "permutation"),
    ("bad schema", edit("schema", "occbench/scene-v0"), "schema", "occbench/scene-v1"),
]


@pytest.mark.parametrize("label,data,key,reason", BAD, ids=[b[0] for b in BAD])
def test_bad_scene_one_line_exit_2_nothing_written(tmp_path, capsys, label, data, key, reason):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    code = main(["--quiet", "render", str(path), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    assert key in err[0] and reason in err[0] and str(path) in err[0], err[0]
    assert not out.exists()


def test_malformed_yaml_and_object_tags(tmp_path, capsys):
    p = tmp_path / "x.yaml"
    p.write_text("schema: [unclosed\n")
    assert main(["render", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "malformed YAML" in capsys.readouterr().err
    marker = tmp_path / "pwned"
    p.write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    assert main(["render", str(p), "--out", str(tmp_path / "o")]) == 2
    assert not marker.exists()


def test_no_traceback_from_the_console_script(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(edit("room.size_m", [0, 2, 2])))
    r = subprocess.run([sys.executable, "-m", "benchmark.cli", "render", str(p), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1


def test_camera_presets_resolve_and_override():
    d = base()
    d["camera"] = {"preset": "sm-j730gm-table", "sensor": {"exposure_s": 2e-5}}
    s = scene_from_dict(d)
    assert s.camera.resolution_px == (3096, 4128) and s.camera.sensor.exposure_s == 2e-5
    d["camera"] = "no-such-phone"
    with pytest.raises(SceneError, match="no camera file"):
        scene_from_dict(d)


def test_rng_streams_are_independent_and_reproducible():
    a = rng(1, "noise", 3).random(4)
    np.testing.assert_array_equal(a, rng(1, "noise", 3).random(4))
    assert not np.allclose(a, rng(1, "noise", 4).random(4))
    assert not np.allclose(a, rng(2, "noise", 3).random(4))
