"""Hostile and broken input: scene files, datasets, solver plug-ins.

Each bad scene file or dataset gets one line (naming the file and the key, column or row), exit
code 2, and nothing written; a misbehaving solver plug-in is recorded as a failure with its reason
and the run goes on.  The datasets here are tiny renders (ci-small at 1/4 scale, one pose).
"""
import json
import os
import shutil
import textwrap

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml

from benchmark.run.cli import main
from scene_edits import base, edit
from tampering import rehash

TINY = ["--scale", "0.25", "--spp", "4", "--poses", "1"]


def one_line_error(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0] and "internal error" not in err[0], err[0]
    return err[0]


# ------------------------------------------------------------------------------- scene files
LIST3 = {"type": "list", "positions_m": [[0.5, 0.5], [1.0, 1.0], [1.5, 1.5]]}


def _leds(**over):
    d = base()
    d["leds"].update(over)
    return d


SCENES = [
    # (label, data (dict → YAML dump, str → written as is), key, reason)
    ("unknown top key", {**base(), "colour": "blue"}, "colour", "unknown key"),
    ("unknown nested key", edit("camera.sensor.iso", 100), "camera.sensor.iso", "unknown key"),
    ("misspelt key", edit("leds.hieght_m", 2.0), "leds.hieght_m", "unknown key"),
    ("string for a number", edit("leds.luminous_flux_lm", "450"), "leds.luminous_flux_lm", "valid number"),
    ("bool for a number", edit("leds.luminous_flux_lm", True), "leds.luminous_flux_lm", "valid number"),
    ("float for an int", edit("leds.layout.rows", 2.5), "leds.layout.rows", "integer"),
    ("list for a scalar", edit("seed", [1, 2]), "seed", "integer"),
    ("mapping for a list", edit("room.size_m", {"x": 1}), "room.size_m", ""),
    ("date for an int", "DATE", "seed", "integer"),
    ("NaN", edit("leds.shape.radius_m", float("nan")), "leds.shape.radius_m", "finite"),
    ("inf", edit("room.size_m", [2.0, float("inf"), 2.2]), "room.size_m", "finite"),
    ("-inf in distortion", edit("camera.distortion.k1", float("-inf")), "camera.distortion.k1", "finite"),
    ("zero room side", edit("room.size_m", [0.0, 2.0, 2.2]), "room.size_m", "greater than or equal"),
    ("negative room side", edit("room.size_m", [2.0, -1.0, 2.2]), "room.size_m", "greater than or equal"),
    ("zero LED radius", edit("leds.shape.radius_m", 0), "leds.shape.radius_m", "greater than or equal"),
    ("negative pitch", edit("leds.layout.pitch_m", [-0.5, 0.5]), "leds.layout.pitch_m", "greater than 0"),
    ("zero exposure", edit("camera.sensor.exposure_s", 0.0), "camera.sensor.exposure_s", "greater than 0"),
    ("zero focal length", edit("camera.focal_length_mm", 0), "camera.focal_length_mm", "greater than 0"),
    ("LED outside the room", edit("leds.layout.center_m", [5.0, 1.0]), "leds.layout", "outside the room"),
    ("LED above the ceiling", edit("leds.height_m", 3.0), "leds.height_m", "above the ceiling"),
    ("empty LED list", edit("leds.layout", {"type": "list", "positions_m": []}), "leds.layout.positions_m",
     "at least 1 item"),
    ("duplicate LED positions", _leds(layout={"type": "list", "positions_m": [[1, 1], [1, 1], [0.5, 0.5]]},
                                     activation_order=None, counts=None, modulation={"type": "none"}),
     "layout", "overlap"),
    ("duplicate LED ids", edit("leds.activation_order", [0, 0, 1, 2, 3, 4, 5, 6, 7]), "activation_order",
     "appears twice"),
    ("LED id out of range", edit("leds.activation_order", [0, 1, 2, 3, 4, 5, 6, 7, 9]), "activation_order",
     "permutation"),
    ("empty LED counts", edit("leds.counts", []), "leds.counts", "at least 1 item"),
    ("more LEDs counted than exist", edit("leds.counts", [4, 10]), "counts", "more than"),
    ("two LEDs one frequency", edit("leds.modulation.frequencies_hz", [2000] * 9), "frequencies_hz",
     "share a frequency"),
    ("10^9 pixels", edit("camera.resolution_px", [40000, 25000]), "resolution_px", "MP"),
    ("10^6 LEDs", _leds(layout={"type": "grid", "rows": 1000, "cols": 1000, "pitch_m": [0.001, 0.001],
                                "center_m": [1.0, 1.0]}), "leds", "more than the 4096"),
    ("10^30 pixels", edit("camera.resolution_px", [10 ** 30, 10]), "resolution_px", "MP"),
    ("10^9 m room", edit("room.size_m", [1e9, 2.0, 2.2]), "room.size_m", "less than or equal"),
    ("absurd flux", edit("leds.luminous_flux_lm", 1e300), "leds.luminous_flux_lm", "less than or equal"),
    ("10^7 poses", edit("poses", {"type": "random", "count": 10 ** 7, "x_m": [0.5, 1.5], "y_m": [0.5, 1.5]}),
     "poses.count", "less than or equal"),
    ("10^10 grid poses", edit("poses", {"type": "grid", "x_m": {"start": 0.5, "stop": 1.5, "num": 100000},
                                         "y_m": {"start": 0.5, "stop": 1.5, "num": 100000}}),
     "poses", "more than 1000000 poses"),
    ("absurd spp", edit("render.spp", 10 ** 9), "render.spp", "less than or equal"),
    ("camera outside", edit("poses.x_m", {"start": -1.0, "stop": 1.0, "num": 2}), "poses.x_m", "outside"),
    ("camera at the LEDs", edit("poses.z_m", 2.2), "poses.z_m", "below the LEDs"),
    ("random range reversed", edit("poses", {"type": "random", "count": 3, "x_m": [1.5, 0.5], "y_m": [0.5, 1.5]}),
     "poses", "not a range"),
    ("fixture on an LED", edit("room.ambient", {"type": "fixture", "center_m": [1.0, 1.0]}), "room.ambient",
     "overlaps LED"),
    ("window outside its wall", edit("room.ambient", {"type": "window", "wall": "x1", "center_m": [1.9, 1.0],
                                                       "size_m": [0.5, 0.5]}), "room.ambient.center_m",
     "not inside wall x1"),
    ("unknown layout type", edit("leds.layout", {"type": "spiral"}), "leds.layout", "does not match"),
    ("unknown variant", edit("render.variant", "optix"), "render.variant", "unknown variant"),
    ("unsafe name", edit("name", "../../etc"), "name", "pattern"),
    ("camera file path", edit("camera", "../../etc/passwd"), "camera", "not a camera name"),
    ("unknown camera", edit("camera", "nokia-3310"), "camera", "no camera file"),
    ("wrong schema", edit("schema", "occbench/scene-v0"), "schema", "occbench/scene-v1"),
    ("not a mapping", "- 1\n- 2\n", "", "must be a YAML mapping"),
    ("empty file", "", "", "must be a YAML mapping"),
    ("malformed YAML", "schema: [unclosed\n", "", "malformed YAML at line"),
    ("tab indentation", "schema:\t[\n", "", "malformed YAML"),
    ("key given twice", "DUPKEY", "", "'seed' is given twice"),
    ("python object tag", "!!python/object/apply:os.system ['touch {marker}']\n", "", "malformed YAML"),
    ("python name tag", "schema: !!python/name:os.system\n", "", "malformed YAML"),
    ("python module tag", "schema: !!python/module:os\n", "", "malformed YAML"),
    ("alias bomb", "BOMB", "", "more than 100000 values"),
    ("nested too deeply", "schema: " + "[" * 50000 + "]" * 50000 + "\n", "", "nested too deeply"),
    ("not UTF-8", b"\xff\xfe\x00schema", "", "cannot read"),
]


def _scene_text(data, marker):
    if data == "DATE":
        return open("scenes/ci-small.yaml").read().replace("seed: 7", "seed: 2026-12-12")
    if data == "DUPKEY":
        return open("scenes/ci-small.yaml").read() + "\nseed: 8\n"
    if data == "BOMB":
        lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
        for i in range(1, 9):
            lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
        return "\n".join(lines) + "\nschema: occbench/scene-v1\nname: *a8\n"
    if isinstance(data, (str, bytes)):
        return data.replace("{marker}", str(marker)) if isinstance(data, str) else data
    return yaml.safe_dump(data)


@pytest.mark.parametrize("label,data,key,reason", SCENES, ids=[s[0] for s in SCENES])
def test_bad_scene_file(tmp_path, capsys, label, data, key, reason):
    marker = tmp_path / "pwned"
    path = tmp_path / "bad.yaml"
    text = _scene_text(data, marker)
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    out = tmp_path / "out"
    assert main(["--quiet", "render", str(path), "--out", str(out)]) == 2
    line = one_line_error(capsys)
    assert str(path) in line and key in line and reason in line, line
    assert len(line) < 400, line
    assert not out.exists(), "something was written"
    assert not marker.exists(), "a YAML tag executed code"


def test_scene_file_size_is_bounded(tmp_path, capsys):
    assert main(["--quiet", "render", "/dev/zero", "--out", str(tmp_path / "o")]) == 2
    assert "too large" in one_line_error(capsys)
    assert main(["--quiet", "render", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "cannot read" in one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_yaml_1_2_floats_are_numbers(tmp_path):
    """`1e-4` is a float (YAML 1.1 would make it a string, which the strict schema refuses)."""
    from benchmark.scene import load_scene

    text = open("scenes/ci-small.yaml").read().replace("exposure_s: 2.0e-5", "exposure_s: 2e-5")
    assert "exposure_s: 2e-5" in text
    p = tmp_path / "s.yaml"
    p.write_text(text)
    assert load_scene(p).camera.sensor.exposure_s == 2e-5


@pytest.mark.parametrize("args,reason", [
    (["--scale", "0"], "render.scale"), (["--scale", "-1"], "render.scale"), (["--scale", "nan"], "render.scale"),
    (["--scale", "0.001"], "at least 8x8"), (["--spp", "0"], "render.spp"),
])
def test_bad_render_overrides(tmp_path, capsys, args, reason):
    out = tmp_path / "o"
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(out), *args]) == 2
    assert reason in one_line_error(capsys)
    assert not out.exists()


@pytest.mark.parametrize("args", [["--poses", "0"], ["--poses", "-1"], ["--workers", "0"], ["--workers", "x"]])
def test_bad_counts_are_usage_errors(tmp_path, capsys, args):
    with pytest.raises(SystemExit) as e:
        main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(tmp_path / "o"), *args])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "must be at least 1" in err or "not an integer" in err
    assert not (tmp_path / "o").exists()


def test_out_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("mine")
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(f), *TINY]) == 2
    assert "not a folder" in one_line_error(capsys)
    assert f.read_text() == "mine"


# ---------------------------------------------------------------------------------- datasets
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """ci-small at 1/4 scale, one pose (two frames), low spp: a real dataset in about a second."""
    root = tmp_path_factory.mktemp("tiny") / "ds"
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(root), *TINY]) == 0
    return root


def _manifest(fn):
    def f(ds):
        m = json.loads((ds / "manifest.json").read_text())
        fn(m)
        (ds / "manifest.json").write_text(json.dumps(m))
    return f


def _csv(rel, fn, hashed=True):
    def f(ds):
        df = pd.read_csv(ds / rel, dtype=str, keep_default_na=False)
        fn(df).to_csv(ds / rel, index=False)
        if hashed:
            rehash(ds)
    return f


def _set(rel, col, row, val):
    def fn(df):
        df.loc[row, col] = val
        return df
    return _csv(rel, fn)


def _camera(fn):
    def f(ds):
        d = json.loads((ds / "camera.json").read_text())
        fn(d)
        (ds / "camera.json").write_text(json.dumps(d))
        rehash(ds)
    return f


def _image(fn, hashed=True):
    def f(ds):
        p = ds / "images" / "frame_000000.png"
        fn(p)
        if hashed:
            rehash(ds)
    return f


def _symlink_image(ds):
    p = ds / "images" / "frame_000000.png"
    p.unlink()
    os.symlink("/etc/passwd", p)


def _symlink_dir(ds):
    outside = ds.parent / (ds.name + "-outside")
    shutil.move(str(ds / "images"), outside)
    os.symlink(outside, ds / "images")


def _symlink_manifest(ds):
    outside = ds.parent / (ds.name + "-manifest.json")
    shutil.copy(ds / "manifest.json", outside)
    (ds / "manifest.json").unlink()
    os.symlink(outside, ds / "manifest.json")


DATASETS = [
    # (label, mutation, what the one line must contain)
    ("manifest ../ path", _manifest(lambda m: m["files"].update({"../../etc/passwd": {"sha256": "0", "bytes": 1}})),
     "points outside the dataset"),
    ("manifest absolute path", _manifest(lambda m: m["files"].update({"/etc/passwd": {"sha256": "0", "bytes": 1}})),
     "not a relative path"),
    ("manifest files not a mapping", _manifest(lambda m: m.update(files=[])), "files: must be a mapping"),
    ("manifest not JSON", lambda ds: (ds / "manifest.json").write_bytes(b"\xff{garbage"), "manifest.json: unreadable"),
    ("manifest of another format", lambda ds: (ds / "manifest.json").write_text("[1, 2]"), "format must be"),
    ("manifest scene invalid", _manifest(lambda m: m["scene"]["leds"].update(height_m=-1)), "leds.height_m"),
    ("manifest incomplete", _manifest(lambda m: m.update(status="partial")), "incomplete"),
    ("manifest is a symlink", _symlink_manifest, "symbolic link"),
    ("frames.csv image ../", _set("frames.csv", "image", 0, "../../etc/passwd"), "not in the manifest"),
    ("frames.csv image absolute", _set("frames.csv", "image", 0, "/etc/passwd"), "not in the manifest"),
    ("image symlinked out", _symlink_image, "resolves outside the dataset"),
    ("images folder symlinked out", _symlink_dir, "resolves outside the dataset"),
    ("image altered", _image(lambda p: p.write_bytes(p.read_bytes()[:-3] + b"abc"), hashed=False), "altered"),
    ("image truncated", _image(lambda p: p.write_bytes(p.read_bytes()[:200]), hashed=False), "truncated"),
    ("image truncated, manifest matches", _image(lambda p: p.write_bytes(p.read_bytes()[:200])), "truncated PNG"),
    ("image not an image", _image(lambda p: p.write_bytes(b"hello" * 50)), "not a PNG or JPEG"),
    ("image of another size", _image(lambda p: cv2.imwrite(str(p), np.zeros((10, 10), np.uint16))), "10x10 px"),
    ("image a decompression bomb", _image(lambda p: cv2.imwrite(str(p), np.zeros((8000, 8000), np.uint8))),
     "8000x8000 px"),
    ("image missing", lambda ds: (ds / "images" / "frame_000001.png").unlink(), "frame_000001.png: missing"),
    ("frames.csv missing column", _csv("frames.csv", lambda d: d.drop(columns=["image"])), "missing column(s) image"),
    ("leds.csv missing column", _csv("leds.csv", lambda d: d.drop(columns=["x_m"])), "missing column(s) x_m"),
    ("imu.csv missing column", _csv("imu.csv", lambda d: d.drop(columns=["yaw_rad"])), "missing column(s) yaw_rad"),
    ("ground truth missing column", _csv("truth/ground_truth.csv", lambda d: d.drop(columns=["qw"])),
     "missing column(s) qw"),
    ("led pixels missing column", _csv("truth/led_pixels.csv", lambda d: d.drop(columns=["visible"])),
     "missing column(s) visible"),
    ("leds.csv NaN", _set("leds.csv", "x_m", 0, "nan"), "row 2, column x_m"),
    ("leds.csv text", _set("leds.csv", "y_m", 1, "abc"), "row 3, column y_m"),
    ("leds.csv duplicate id", _set("leds.csv", "led_id", 1, "0"),
     "leds.csv: row 3: duplicate led_id 0 (first at row 2)"),
    ("leds.csv negative radius", _set("leds.csv", "radius_m", 0, "-0.01"), "radius_m"),
    ("frames.csv bad LED list", _set("frames.csv", "active_leds", 0, "0 2 x"), "active_leds"),
    ("frames.csv unknown LED", _set("frames.csv", "active_leds", 0, "0 2 6 99"), "active_leds"),
    ("frames.csv fractional id", _set("frames.csv", "frame_id", 0, "0.5"), "row 2, column frame_id"),
    ("frames.csv huge id", _set("frames.csv", "frame_id", 0, "9" * 30), "row 2, column frame_id"),
    ("frames.csv duplicate id", _set("frames.csv", "frame_id", 1, "0"),
     "frames.csv: row 3: duplicate frame_id 0 (first at row 2)"),
    ("frames.csv no rows", _csv("frames.csv", lambda d: d.iloc[:0]), "no frames"),
    ("frames.csv empty file", lambda ds: ((ds / "frames.csv").write_text(""), rehash(ds)), "not a readable CSV"),
    ("ground truth missing a frame", _csv("truth/ground_truth.csv", lambda d: d.iloc[1:]), "ground_truth.csv"),
    ("ground truth inf", _set("truth/ground_truth.csv", "x_m", 0, "inf"), "row 2, column x_m"),
    ("imu missing a frame", _csv("imu.csv", lambda d: d.iloc[1:]), "imu.csv"),
    ("camera.json not a mapping", lambda ds: ((ds / "camera.json").write_text("[]"), rehash(ds)), "invalid camera"),
    ("camera.json no K", _camera(lambda d: d.pop("K")), "missing key 'K'"),
    ("camera.json K not 3x3", _camera(lambda d: d.update(K=[[1, 2], [3, 4]])), "3x3"),
    ("camera.json huge resolution", _camera(lambda d: d.update(resolution_px=[100000, 100000])), "resolution_px"),
    ("camera.json NaN distortion", _camera(lambda d: d.update(distortion=[float("nan")] * 5)), "distortion"),
    ("camera.json text row time", _camera(lambda d: d.update(row_time_s="fast")), "invalid camera"),
]


@pytest.mark.parametrize("label,mutate,expect", DATASETS, ids=[d[0] for d in DATASETS])
def test_bad_dataset(tiny, tmp_path, capsys, label, mutate, expect):
    ds = tmp_path / "ds"
    shutil.copytree(tiny, ds, symlinks=True)
    mutate(ds)
    out = tmp_path / "report"
    assert main(["--quiet", "evaluate", str(ds), "--out", str(out), "--solver", "pnp_sqpnp"]) == 2
    line = one_line_error(capsys)
    assert expect in line, line
    assert str(ds) in line, line                 # names the file
    assert not out.exists(), "something was written"


def test_errors_name_the_repair_command(tiny, tmp_path, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(tiny, ds)
    victim = ds / "images" / "frame_000001.png"
    original = victim.read_bytes()
    victim.write_bytes(original[:100])
    assert main(["--quiet", "evaluate", str(ds), "--out", str(tmp_path / "r")]) == 2
    line = one_line_error(capsys)
    assert str(victim) in line and f"occbench render {ds} --out {ds} --resume" in line, line
    # ... and that command repairs it, from the scene the manifest holds
    assert main(["--quiet", "render", str(ds), "--out", str(ds), "--resume"]) == 0
    assert victim.read_bytes() == original
    assert json.loads((ds / "manifest.json").read_text())["files"] == \
        json.loads((tiny / "manifest.json").read_text())["files"]


def test_bad_estimates_csv_values(tiny, tmp_path, capsys):
    gt = pd.read_csv(tiny / "truth" / "ground_truth.csv")
    for text, expect in [("frame_id,x_m\n0,1\n", "header must be"),
                         ("", "not a readable CSV"),
                         ("frame_id,x_m,y_m,z_m,qw,qx,qy,qz,time_ms\n0,1,1,0,1,0,0,0,1\n0,1,1,0,1,0,0,0,1\n",
                          "appears twice"),
                         ("frame_id,x_m,y_m,z_m,qw,qx,qy,qz,time_ms\n0,1,inf,0,1,0,0,0,1\n1,1,1,0,1,0,0,0,1\n",
                          "not finite"),
                         ("frame_id,x_m,y_m,z_m,qw,qx,qy,qz,time_ms\n0,1,1,0,2,0,0,0,1\n1,1,1,0,1,0,0,0,1\n",
                          "not a unit quaternion"),
                         ("frame_id,x_m,y_m,z_m,qw,qx,qy,qz,time_ms\n0,1,1,0,1,0,0,0,1\n1,1,1,0,1,0,0,0,-0.5\n",
                          "row 3, column time_ms: -0.5 is negative"),
                         ("frame_id,x_m,y_m,z_m,qw,qx,qy,qz,time_ms\n0,1e308,1,0,1,0,0,0,1\n1,1,1,0,1,0,0,0,1\n",
                          "row 2, column x_m: 1e+308 m is not a position"),
                         ("frame_id,x_m,y_m,z_m,qw,qx,qy,qz,time_ms\n0,1,1,0,1,0,0,0,1\n1,1,-2e6,0,1,0,0,0,1\n",
                          "row 3, column y_m: -2e+06 m is not a position")]:
        p = tmp_path / "est.csv"
        p.write_text(text)
        out = tmp_path / "r"
        assert main(["--quiet", "score", str(tiny), str(p), "--out", str(out)]) == 2
        assert expect in one_line_error(capsys)
        assert not out.exists()
    assert len(gt) == 2


# ----------------------------------------------------------------------------- solver plug-ins
PLUGINS = textwrap.dedent('''
    """Misbehaving solvers: each misbehaves on frame 0 and answers on frame 1."""
    import ctypes, os, time
    import numpy as np
    from benchmark.core.records import Estimate

    class _Base:
        inputs = "bearings"
        def solve(self, obs):
            if obs.frame_id == "0":
                return self.bad(obs)
            return Estimate(np.array([0.7, 0.7, 0.0]), None, True, {})

    class Raises(_Base):
        def bad(self, obs): raise RuntimeError("boom")

    class ReturnsNan(_Base):
        def bad(self, obs): return Estimate(np.array([np.nan, 1.0, 0.0]), None, True, {})

    class WrongShape(_Base):
        def bad(self, obs): return Estimate(np.zeros(2), None, True, {})

    class BadRotation(_Base):
        def bad(self, obs): return Estimate(np.zeros(3), np.ones((3, 3)), True, {})

    class NotAnEstimate(_Base):
        def bad(self, obs): return "here"

    class SysExit(_Base):
        def bad(self, obs): raise SystemExit(0)

    class Hangs(_Base):
        def bad(self, obs):
            while True:
                time.sleep(0.05)

    class Exits(_Base):
        def bad(self, obs): os._exit(3)

    class Segfaults(_Base):
        def bad(self, obs): ctypes.string_at(0)

    class BadInit:
        def __init__(self): raise ValueError("cannot build me")

    class ExitsInInit:
        def __init__(self): os._exit(7)
''')

EXPECT = {   # class -> (reason on frame 0 (or both frames), frame 1 answered)
    "Raises": ("raised RuntimeError: boom", True),
    "ReturnsNan": ("not finite", True),
    "WrongShape": ("shape (2,)", True),
    "BadRotation": ("not a rotation matrix", True),
    "NotAnEstimate": ("not an Estimate", True),
    "SysExit": ("raised SystemExit", True),
    "Hangs": ("time limit", True),
    "Exits": ("exited with code 3", True),
    "Segfaults": ("SIGSEGV", True),
    "BadInit": ("could not be built: ValueError: cannot build me", False),
    "ExitsInInit": ("exited with code 7", False),
}


def test_misbehaving_plugins_are_failures_and_the_run_goes_on(tiny, tmp_path):
    plugin = tmp_path / "bad_solvers.py"
    plugin.write_text(PLUGINS)
    # a module that crashes its process when imported: never imported by `occbench evaluate` itself
    (tmp_path / "exits_on_import.py").write_text("import os\nos._exit(9)\nclass S: pass\n")
    out = tmp_path / "report"
    args = ["--quiet", "evaluate", str(tiny), "--out", str(out), "--timeout", "1", "--solver", "pnp_sqpnp",
            "--solver", f"{tmp_path / 'exits_on_import.py'}:S"]
    for cls in EXPECT:
        args += ["--solver", f"{plugin}:{cls}"]
    assert main(args) == 0
    pf = pd.read_csv(out / "per_frame.csv", keep_default_na=False)
    for cls, (reason, answers) in EXPECT.items():
        rows = pf[pf.solver == cls].set_index("frame_id")
        assert len(rows) == 2, cls
        assert rows.loc[0, "ok"] in (False, "False") and reason in rows.loc[0, "reason"], (cls, rows.loc[0, "reason"])
        if answers:
            assert rows.loc[1, "ok"] in (True, "True"), (cls, rows.loc[1, "reason"])
            assert abs(float(rows.loc[1, "x_m"]) - 0.7) < 1e-9
        else:
            assert reason in rows.loc[1, "reason"]
    s = pf[pf.solver == "S"]
    assert len(s) == 2 and (s.ok.astype(str) == "False").all() and s.reason.str.contains("exited with code 9").all()
    assert (pf[pf.solver == "pnp_sqpnp"].ok.astype(str) == "True").all()   # the others still ran


def test_missing_plugin_file_is_a_user_error(tiny, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["--quiet", "evaluate", str(tiny), "--out", str(out), "--solver", "no/such/file.py:X"]) == 2
    assert "no such file" in one_line_error(capsys)
    assert main(["--quiet", "evaluate", str(tiny), "--out", str(out), "--solver", "no_such_builtin"]) == 2
    assert "unknown solver" in one_line_error(capsys)


def test_unreachable_scheduler_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "ds"
    code = main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(out), "--executor", "dask",
                 "--scheduler", "tcp://127.0.0.1:1"])
    assert code == 2
    err = one_line_error(capsys)
    assert "--scheduler" in err and "cannot reach" in err
    assert not out.exists()


# ------------------------------------------------------------------- plug-in output and names
LOUD = textwrap.dedent('''
    """Plug-ins that print: a lot (with terminal escapes), then crash, or fail to build."""
    import os, sys
    import numpy as np
    from benchmark.core.records import Estimate

    class Loud:
        name = "loud"
        def solve(self, obs):
            for k in range(20000):
                print(f"\\x1b[31mloud {obs.frame_id} line {k}\\x1b[0m " + "x" * 80)
            sys.stderr.write(f"loud stderr {obs.frame_id}\\n")
            if obs.frame_id == "0":
                raise RuntimeError("loud failure")
            return Estimate(np.array([0.7, 0.7, 0.0]), None, True, {})

    class CrashesAfterPrinting:
        name = "crasher"
        def solve(self, obs):
            print("about to crash on frame", obs.frame_id)
            os.write(1, b"from C: " + b"y" * 500 + b"\\n")       # below Python, and long
            os._exit(5)

    class PrintsThenFailsToBuild:
        def __init__(self):
            print("loading weights")
            raise OSError("weights.bin: no such file")

    class ReadsImage:
        """An end-to-end solver: its 'position' is the image's shape and mean, to be checked."""
        name = "reads-image"
        inputs = "image"
        def solve(self, obs):
            img = obs.image
            return Estimate(np.array([img.shape[0], img.shape[1], float(img.mean())]), None, True, {})
''')


@pytest.fixture(scope="module")
def loud_run(tiny, tmp_path_factory):
    """`occbench evaluate` with the LOUD plug-ins, in a process of its own: (its stdout, stderr, report)."""
    import subprocess
    import sys

    tmp = tmp_path_factory.mktemp("loud")
    plugin = tmp / "loud.py"
    plugin.write_text(LOUD)
    out = tmp / "report"
    args = [sys.executable, "-m", "benchmark.run.cli", "--quiet", "evaluate", str(tiny), "--out", str(out),
            "--solver", "pnp_sqpnp"]
    for cls in ("Loud", "CrashesAfterPrinting", "PrintsThenFailsToBuild", "ReadsImage"):
        args += ["--solver", f"{plugin}:{cls}"]
    p = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return p.stdout, p.stderr, out


def _reasons(out, solver):
    pf = pd.read_csv(out / "per_frame.csv", keep_default_na=False)
    rows = pf[pf.solver == solver].set_index("frame_id")
    assert len(rows) == 2, sorted(set(pf.solver))
    return rows


def test_plugin_output_goes_to_its_log_not_to_stdout(loud_run):
    stdout, stderr, out = loud_run
    assert "loud 0 line" not in stdout + stderr and "\x1b" not in stdout + stderr
    assert len(stdout) < 5000 and stderr == "", (len(stdout), stderr[-500:])
    log = (out / "logs" / "loud.log").read_text()
    lines = log.splitlines()
    assert sum(t.startswith("\x1b[31mloud ") for t in lines) == 40000, len(lines)   # as printed
    assert "\x1b[31mloud 1 line 19999\x1b[0m " in log
    assert "loud stderr 1" in log and "RuntimeError: loud failure" in log     # the traceback too
    assert "about to crash on frame 1" in (out / "logs" / "crasher.log").read_text()


def test_the_last_lines_of_output_are_in_the_failure_reason(loud_run):
    _, _, out = loud_run
    loud = _reasons(out, "loud")
    reason = loud.loc[0, "reason"]
    assert reason.startswith("raised RuntimeError: loud failure; its last output: "), reason
    assert "loud 0 line 19999" in reason and reason.endswith('loud stderr 0"'), reason
    assert "\x1b" not in reason and "[31m" not in reason and len(reason) < 600, reason
    assert loud.loc[1, "ok"] in (True, "True")
    crash = _reasons(out, "crasher")
    for fid in (0, 1):
        r = crash.loc[fid, "reason"]
        assert "exited with code 5" in r and f"output: \"about to crash on frame {fid} | from C: yyy" in r, r
        assert r.endswith('y…"') and len(r) < 600, r           # the long line cut, marked
    build = _reasons(out, "PrintsThenFailsToBuild")      # no `name` attribute: the class's name
    for fid in (0, 1):
        r = build.loc[fid, "reason"]
        assert "could not be built: OSError: weights.bin: no such file" in r and "loading weights" in r, r


def test_plugins_are_named_by_their_name_attribute(loud_run):
    _, _, out = loud_run
    m = pd.read_csv(out / "metrics.csv")
    assert {"loud", "crasher", "reads-image", "PrintsThenFailsToBuild"} <= set(m.solver)
    assert not {"Loud", "CrashesAfterPrinting", "ReadsImage"} & set(m.solver)
    assert "reads-image" in (out / "summary.md").read_text()


def test_an_image_solver_gets_the_frames_image(loud_run, tiny):
    from benchmark.data.reader import open_dataset
    from benchmark.sensor import decode

    _, _, out = loud_run
    ds = open_dataset(tiny)
    rows = _reasons(out, "reads-image")
    for fr in ds.frames.itertuples():
        img = decode(ds.image_path(fr.image))
        got = rows.loc[fr.frame_id]
        assert got.ok in (True, "True"), got.reason
        assert (float(got.x_m), float(got.y_m)) == img.shape[:2]
        assert float(got.z_m) == pytest.approx(float(img.mean()), rel=1e-9)      # per_frame.csv: 10 digits


def test_a_misspelt_plugin_class_is_refused_before_any_work(tiny, tmp_path, capsys):
    plugin = tmp_path / "bad_solvers.py"
    plugin.write_text(PLUGINS)
    out = tmp_path / "r"
    assert main(["--quiet", "evaluate", str(tiny), "--out", str(out), "--solver", "pnp_sqpnp",
                 "--solver", f"{plugin}:Rasies"]) == 2
    err = one_line_error(capsys)
    assert "Rasies" in err and str(plugin) in err, err
    assert not out.exists()


# ------------------------------------------------------------------- user-caused OS errors, bombs
def _png_declaring(w, h):
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))


def test_a_dataset_frame_declaring_100000_x_100000_px_is_2_naming_it(tiny, tmp_path, monkeypatch, capsys):
    """Swapped after the dataset was opened (its header is checked there too): refused before
    OpenCV decodes it, naming the file."""
    from benchmark.data.reader import open_dataset
    from benchmark.run import observe

    ds_dir = tmp_path / "ds"
    shutil.copytree(tiny, ds_dir)
    ds = open_dataset(ds_dir)
    bomb = ds_dir / "images" / "frame_000001.png"
    bomb.write_bytes(_png_declaring(100_000, 100_000))
    monkeypatch.setattr(observe, "open_dataset", lambda *_a, **_k: ds)     # where _opened finds it
    out = tmp_path / "r"
    assert main(["--quiet", "evaluate", str(ds_dir), "--out", str(out), "--solver", "pnp_sqpnp"]) == 2
    err = one_line_error(capsys)
    assert str(bomb) in err and "100000 x 100000" in err, err
    assert not out.exists()


def test_opencvs_own_refusal_is_a_detect_error_naming_the_file(tmp_path):
    from benchmark.core.exceptions import DetectError
    from benchmark.sensor import decode

    p = tmp_path / "bomb.png"
    p.write_bytes(_png_declaring(100_000, 100_000))
    with pytest.raises(DetectError, match=f"{p}: not a readable image"):
        decode(p)


def test_a_read_only_dataset_folder_is_2_naming_the_lock(tmp_path, monkeypatch, capsys):
    import errno

    from benchmark.data import writer as dataset
    from benchmark.data import reader

    real_open = os.open

    def read_only(path, *a, **k):
        if str(path).endswith(dataset.LOCK):
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_open(path, *a, **k)
    monkeypatch.setattr(reader.os, "open", read_only)
    out = tmp_path / "ro"
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(out), *TINY]) == 2
    assert one_line_error(capsys) == f"occbench: error: {out / dataset.LOCK}: Read-only file system"


# --------------------------------------------------------- deep JSON, a full disk (issue 26)
def _deep_json(depth: int) -> str:
    return "[" * depth + "]" * depth


def test_a_deeply_nested_camera_json_is_one_line_and_json_with_json(tmp_path, capsys):
    cam = tmp_path / "camera.json"
    cam.write_text(_deep_json(100_000))
    leds = tmp_path / "leds.csv"
    leds.write_text("led_id,x_m,y_m,z_m,radius_m,frequency_hz\n0,0,0,2,0.05,2000\n")
    img = tmp_path / "p.png"
    cv2.imwrite(str(img), np.zeros((8, 8), np.uint8))
    assert main(["detect", str(img), "--camera", str(cam), "--leds", str(leds)]) == 2
    assert "nested too deep" in one_line_error(capsys)
    assert main(["locate", str(img), "--camera", str(cam), "--leds", str(leds), "--json"]) == 2
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert doc["ok"] is False and doc["status"] == "error" and "nested too deep" in doc["error"]
    cam.write_text(" " * ((1 << 20) + 1))
    assert main(["detect", str(img), "--camera", str(cam), "--leds", str(leds)]) == 2
    assert "too large to be a camera file" in one_line_error(capsys)


def test_a_deeply_nested_manifest_is_refused_naming_it(tmp_path, capsys):
    root = tmp_path / "ds"
    root.mkdir()
    (root / "manifest.json").write_text(_deep_json(100_000))
    assert main(["--quiet", "evaluate", str(root), "--out", str(tmp_path / "r")]) == 2
    line = one_line_error(capsys)
    assert "manifest.json" in line and "nested too deep" in line


def test_a_full_disk_is_a_user_error_with_one_line():
    import errno
    from benchmark.run.cli import user_error
    msg = user_error(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))      # a write names no file
    assert msg is not None and "disk (or quota) is full" in msg and "\n" not in msg
