"""Scene files: presets load, bad input gets one line naming the key, exit 2, nothing written."""
import subprocess
import sys

import numpy as np
import pytest
import yaml

from benchmark.run.cli import main
from scene_edits import base, edit
from benchmark.core.exceptions import SceneError
from benchmark.scene import load_scene, scene_from_dict
from benchmark.core.seeds import rng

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
    r = subprocess.run([sys.executable, "-m", "benchmark.run.cli", "render", str(p), "--out", str(tmp_path / "o")],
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


# ------------------------------------------------------------------------ a lens must be invertible
# ci-small's image: pixel edges -0.5 .. 639.5 x -0.5 .. 479.5, principal point (322.5, 237), f = 400 px,
# so its farthest corner lies at the distorted normalised radius hypot(323, 242.5) / 400.
CI_CORNER_R = float(np.hypot(323.0, 242.5) / 400.0)


def with_lens(**dist) -> dict:
    d = base()
    d["camera"]["distortion"] = dist
    return d


def test_every_preset_and_phone_camera_has_an_invertible_lens():
    from benchmark.scene import CAMERAS_DIR
    for name in sorted(p.stem for p in CAMERAS_DIR.glob("*.yaml")):
        d = base()
        d["camera"] = name
        assert scene_from_dict(d, name).camera.name
    for seed in range(4):
        load_scene("scenes/random-offices.yaml", seed=seed)


def test_a_barrel_lens_that_folds_back_inside_the_image_is_refused():
    # k1 alone: r_d = r (1 + k1 r²) peaks where 1 + 3 k1 r² = 0, at r_d = (2/3) sqrt(-1 / (3 k1));
    # it reaches the corner radius R exactly at k1* = -4 / (27 R²)
    k_star = -4 / (27 * CI_CORNER_R ** 2)
    assert scene_from_dict(with_lens(k1=0.98 * k_star)).camera.distortion.k1 == 0.98 * k_star
    with pytest.raises(SceneError, match=r"camera\.distortion\.k1: the lens folds back inside the image"):
        scene_from_dict(with_lens(k1=1.02 * k_star))
    r_fold = np.sqrt(-1 / (3 * -0.5))               # k1 = -0.5: the fold's place and height
    with pytest.raises(SceneError) as e:
        scene_from_dict(with_lens(k1=-0.5), "lens.yaml")
    msg = str(e.value)
    assert msg.startswith("lens.yaml: camera.distortion.k1:") and "\n" not in msg
    assert f"r_u = {r_fold:.3g}" in msg and f"r_d = {r_fold * 2 / 3:.3g}" in msg
    assert f"r_d = {CI_CORNER_R:.3g}" in msg
    with pytest.raises(SceneError, match=r"camera\.distortion\.k2: the lens folds"):
        scene_from_dict(with_lens(k1=0.01, k2=-1.0))      # the k2 term is what bends it back


def test_a_lens_a_million_times_too_strong_is_refused():
    # k1 = 1e6 never folds (pincushion), but the corners' undistorted radius r solves
    # r + 1e6 r³ = R: the lens puts them R / r times as far out as a pinhole would
    roots = np.roots([1e6, 0.0, 1.0, -CI_CORNER_R])
    r = float(roots[np.abs(roots.imag) < 1e-12].real.max())
    with pytest.raises(SceneError, match=rf"camera\.distortion\.k1: .* {CI_CORNER_R / r:.3g} times as far"):
        scene_from_dict(with_lens(k1=1.0e6))
    # the limit is a factor 2: 1 + k1 (R/2)² = 2 at k1 = 4 / R²
    scene_from_dict(with_lens(k1=0.98 * 4 / CI_CORNER_R ** 2))
    with pytest.raises(SceneError, match=r"camera\.distortion\.k1: .* times as far"):
        scene_from_dict(with_lens(k1=1.02 * 4 / CI_CORNER_R ** 2))


def test_tangential_terms_that_leave_the_image_without_a_preimage_are_refused():
    # p1 alone, on the vertical through the centre (x = 0): y_d = y + 3 p1 y², which peaks (downwards)
    # at y_d = -1 / (12 p1); the image's top edge, y_d = -237.5 / 400, is out of its reach for
    # p1 > 400 / (12 * 237.5) = 0.1404.  Mild decentring (ci-small's own, or p1 = 0.05) is a lens.
    scene_from_dict(with_lens(k1=-0.12, k2=0.03, p1=0.001, p2=-0.0008))
    scene_from_dict(with_lens(p1=0.05))
    with pytest.raises(SceneError, match=r"camera\.distortion\.p1: .* no undistorted preimage"):
        scene_from_dict(with_lens(p1=0.15))
    with pytest.raises(SceneError, match=r"camera\.distortion\.p2: .* no undistorted preimage"):
        scene_from_dict(with_lens(p2=-0.2))


def test_tangential_terms_that_fold_the_lens_are_refused_at_a_real_fold():
    dist = dict(k1=1.6597, k2=-0.5956, p1=0.0308, p2=-0.0983, k3=-0.3495)
    with pytest.raises(SceneError, match=r"camera\.distortion\.p2: .* folds at the undistorted point") as e:
        scene_from_dict(with_lens(**dist))
    # the reported point: the map's Jacobian there, by central differences, is not positive
    from benchmark.core.camera import Camera
    x, y = (float(s) for s in str(e.value).split("point (")[1].split(")")[0].split(", "))
    cam = Camera(K=np.eye(3), dist=np.array([dist[k] for k in ("k1", "k2", "p1", "p2", "k3")]),
                 width=640, height=480)
    h = 1e-6
    J = np.column_stack([(cam.distort(np.array([x + h, y])) - cam.distort(np.array([x - h, y]))) / (2 * h),
                         (cam.distort(np.array([x, y + h])) - cam.distort(np.array([x, y - h]))) / (2 * h)])
    assert np.linalg.det(J) < -1.0      # well inside the fold (about -7.5 there)


def test_bad_lens_from_the_cli_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "lens.yaml"
    path.write_text(yaml.safe_dump(with_lens(k1=1.0e6)))
    assert main(["--quiet", "render", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "camera.distortion.k1" in err[0] and str(path) in err[0]
    assert not (tmp_path / "out").exists()


def test_frequencies_the_lines_cannot_sample_are_refused_in_decoded_mode():
    """ci-small's lines at render scale 1 are 50 us apart: 10 kHz is half their rate.  A decoded
    scene up to 10.8 kHz is refused, naming the limit; the same LEDs in oracle mode (ids from the
    ground truth), or up to 9.6 kHz, load."""
    mod = {"type": "frequency", "start_hz": 2000, "step_hz": 1100, "duty": 0.5}   # 9 LEDs: 2.0..10.8 kHz
    d = edit("leds.modulation", mod)
    d["evaluation"] = {"mode": "decoded"}
    with pytest.raises(SceneError, match=r"leds\.modulation: 10800 Hz is at or above 10000 Hz, half the line rate"):
        scene_from_dict(d)
    d["evaluation"] = {"mode": "oracle"}
    scene_from_dict(d)
    d["evaluation"] = {"mode": "decoded"}
    d["leds"]["modulation"]["step_hz"] = 950
    assert max(scene_from_dict(d).leds.modulation.frequencies_hz) < 10000
