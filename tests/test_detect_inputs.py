"""Detector inputs a user can get wrong: each is refused with one line (a DetectError) naming the
file and the key or row, or noted, and `occbench detect` exits 2 with that line on stderr.

Decoded ids need a row time and an LED map with one frequency per LED; a lens is five
coefficients; an image bomb is refused from its header, before any decoding."""
from __future__ import annotations

import json
import struct
import zlib

import cv2
import numpy as np
import pytest

from benchmark import detect as D
from benchmark.core.camera import Camera
from benchmark.core.exceptions import DetectError, OccbenchError
from benchmark.core.frames import LedMap

CAMERA = {"K": [[300.0, 0, 199.5], [0, 300.0, 149.5], [0, 0, 1]], "distortion": [0.0] * 5,
          "resolution_px": [400, 300], "row_time_s": 2e-5}
LEDS = "led_id,x_m,y_m,z_m,radius_m,frequency_hz\n0,0,0,2.5,0.05,2000\n1,1,0,2.5,0.05,2500\n2,0,1,2.5,0.05,3000\n"


def _chunk(t: bytes, d: bytes) -> bytes:
    return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)


def png_declaring(w: int, h: int) -> bytes:
    """A valid PNG header for a w x h grey image, with a few bytes of data."""
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + _chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _chunk(b"IEND", b""))


def app_segments(n: int) -> bytes:
    """n APP1 segments of 64 KiB each (a phone's metadata before the frame header)."""
    return b"".join(b"\xff\xe1" + struct.pack(">H", 65535) + b"\0" * 65533 for _ in range(n))


def jpeg_declaring(w: int, h: int, apps: int = 0) -> bytes:
    return (b"\xff\xd8" + app_segments(apps) + b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, h, w, 1)
            + b"\x01\x11\x00\xff\xd9")


@pytest.fixture
def files(tmp_path):
    """Good inputs (camera.json, leds.csv, a dark 400 x 300 PNG) and a writer for bad ones."""
    (tmp_path / "camera.json").write_text(json.dumps(CAMERA))
    (tmp_path / "leds.csv").write_text(LEDS)
    (tmp_path / "img.png").write_bytes(cv2.imencode(".png", np.zeros((300, 400), np.uint16))[1].tobytes())

    def write(name, content):
        p = tmp_path / name
        if isinstance(content, dict):
            p.write_text(json.dumps(content))
        elif isinstance(content, str):
            p.write_text(content)
        else:
            p.write_bytes(content)
        return p
    return tmp_path, write


def refused(*paths) -> str:
    with pytest.raises(DetectError) as ei:
        D.read_inputs(*paths)
    msg = str(ei.value)
    assert isinstance(ei.value, OccbenchError) and "\n" not in msg
    return msg


def camera_without(key):
    return {k: v for k, v in CAMERA.items() if k != key}


# ------------------------------------------------------------------------------ decode inputs
@pytest.mark.parametrize("cam", [camera_without("row_time_s"), dict(CAMERA, row_time_s=0)])
def test_no_row_time_is_an_error_naming_the_file_and_key(files, cam):
    d, write = files
    msg = refused(d / "img.png", write("rt.json", cam), d / "leds.csv")
    assert "rt.json" in msg and "row_time_s" in msg and "seconds" in msg


@pytest.mark.parametrize("csv", ["led_id,x_m,y_m,z_m\n0,0,0,2.5\n1,1,0,2.5\n",
                                 "led_id,x_m,y_m,z_m,frequency_hz\n0,0,0,2.5,\n1,1,0,2.5,0\n"])
def test_no_frequencies_is_an_error_naming_the_file_and_key(files, csv):
    d, write = files
    msg = refused(d / "img.png", d / "camera.json", write("nof.csv", csv))
    assert "nof.csv" in msg and "frequency_hz" in msg


def test_two_leds_on_one_frequency_is_an_error_naming_both(files):
    d, write = files
    csv = LEDS + "7,1,1,2.5,0.05,2500\n"
    msg = refused(d / "img.png", d / "camera.json", write("same.csv", csv))
    assert "same.csv" in msg and "frequency_hz 2500" in msg and "led_id 1 and 7" in msg


def test_an_led_without_a_frequency_is_noted_not_refused(files):
    d, write = files
    inputs = D.read_inputs(d / "img.png", d / "camera.json", write("some.csv", LEDS + "9,1,1,2.5,0.05,\n"))
    assert len(inputs.notes) == 1 and "some.csv" in inputs.notes[0] and "led_id 9" in inputs.notes[0]
    assert inputs.leds.frequency_hz.tolist() == [2000, 2500, 3000, 0]


def test_detect_itself_refuses_what_decoding_cannot_use():
    """The same rules for a direct call in decoded mode (the default without expected centres);
    oracle mode needs none of it, and OOK ids need no frequencies."""
    from benchmark.scene import ModOok

    cam = Camera.from_json(CAMERA)
    img = np.zeros((300, 400))
    leds = LedMap(ids=np.arange(3), positions=np.zeros((3, 3)), radius_m=np.ones(3),
                  frequency_hz=np.array([2000.0, 2500.0, 2500.0]))
    with pytest.raises(DetectError, match=r"leds: led_id 1 and 2 share frequency_hz 2500"):
        D.detect(img, cam, leds)
    ok = LedMap(ids=np.arange(3), positions=np.zeros((3, 3)), radius_m=np.ones(3),
                frequency_hz=np.array([2000.0, 2500.0, 3000.0]))
    with pytest.raises(DetectError, match=r"camera: no row_time_s"):
        D.detect(img, cam, ok, row_time_s=0.0)
    dark = LedMap(ids=np.arange(3), positions=np.zeros((3, 3)), radius_m=np.ones(3),
                  frequency_hz=np.zeros(3))
    with pytest.raises(DetectError, match=r"leds: no LED has a frequency_hz"):
        D.detect(img, cam, dark, mode="decoded")
    assert len(D.detect(img, cam, leds, expected={})) == 0
    assert len(D.detect(img, cam, dark, modulation=ModOok(type="ook", symbol_rate_hz=16000.0, id_bits=6))) == 0


# -------------------------------------------------------------------------------- the camera
@pytest.mark.parametrize("dist, words", [
    (None, ["missing key 'distortion'"]),
    ([-0.1], ["distortion has 1 coefficient"]),
    ([0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], ["distortion has 8 coefficient"]),
    ({"k1": 0.1}, ["distortion is dict"]),
    ([0.1, "x", 0, 0, 0], ["distortion: 'x' is not a finite number"]),
])
def test_distortion_must_be_five_coefficients(files, dist, words):
    d, write = files
    cam = camera_without("distortion") if dist is None else dict(CAMERA, distortion=dist)
    msg = refused(d / "img.png", write("lens.json", cam), d / "leds.csv")
    assert "lens.json" in msg and "k1, k2, p1, p2, k3" in msg
    for w in words:
        assert w in msg, msg


# --------------------------------------------------------------------------------- the image
@pytest.mark.parametrize("name, data, words", [
    ("bomb.png", png_declaring(100_000, 100_000), ["100000 x 100000"]),
    ("bomb.jpg", jpeg_declaring(65535, 65535), ["65535 x 65535"]),
    # the frame header past 128 KiB of metadata: still read from the header
    ("late.jpg", jpeg_declaring(60000, 50000, apps=2), ["60000 x 50000"]),
])
def test_an_image_bomb_is_refused_from_its_header(files, monkeypatch, name, data, words):
    import benchmark.sensor

    def no_decoding(*a, **k):
        raise AssertionError("decoded an image bomb")
    monkeypatch.setattr(benchmark.sensor, "decode", no_decoding)
    d, write = files
    msg = refused(write(name, data), d / "camera.json", d / "leds.csv")
    assert name in msg and "MP" in msg
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize("name, data", [("empty.png", b""), ("junk.jpg", b"\xff\xd8\xff\xe0garbage"),
                                        ("short.png", b"\x89PNG\r\n\x1a\n\0\0"), ("text.png", "hello")])
def test_an_unreadable_image_is_refused(files, name, data):
    d, write = files
    assert name in refused(write(name, data), d / "camera.json", d / "leds.csv")


def test_a_folder_is_not_an_image(files):
    d, _ = files
    (d / "dir.png").mkdir()
    assert "dir.png" in refused(d / "dir.png", d / "camera.json", d / "leds.csv")


def test_a_phone_jpeg_with_big_metadata_and_a_trailer_is_read(tmp_path):
    """Phones put up to hundreds of KiB of metadata before the frame header and append data
    (motion photos) after the end marker: neither is a reason to refuse the photo."""
    g = np.random.default_rng(1)
    jpg = cv2.imencode(".jpg", g.integers(0, 255, (30, 40, 3), dtype=np.uint8))[1].tobytes()
    p = tmp_path / "phone.jpg"
    p.write_bytes(jpg[:2] + app_segments(3) + jpg[2:] + b"MotionPhoto_Data" + b"\0" * 1000)
    assert D.readers.image_size(p) == (40, 30)
    assert D.read_image(p).shape == (30, 40, 3)


# ---------------------------------------------------------------------------------- the LEDs
@pytest.mark.parametrize("csv, words", [
    (LEDS + "1,2,2,2.5,0.05,3500\n", ["row 5: led_id 1 appears twice (first at row 3)"]),
    (LEDS + "3,x,2,2.5,0.05,3500\n", ["row 5, column x_m: 'x' is not a finite number"]),
    (LEDS + "3.5,1,2,2.5,0.05,3500\n", ["row 5, column led_id: '3.5' is not an integer"]),
    (LEDS + "4,1,,2.5,0.05,3500\n", ["row 5, column y_m: empty is not a finite number"]),
    (LEDS + "4,1,1,2.5,0.05,inf\n", ["row 5, column frequency_hz: 'inf' is not a finite number"]),
])
def test_bad_led_rows_are_named(files, csv, words):
    d, write = files
    msg = refused(d / "img.png", d / "camera.json", write("rows.csv", csv))
    assert "rows.csv" in msg
    for w in words:
        assert w in msg, msg


# ----------------------------------------------------------------------------------- the CLI
@pytest.mark.parametrize("case", ["row_time", "shared", "lens", "bomb", "unreadable", "duplicate"])
def test_occbench_detect_exits_2_with_one_line(files, capsys, case):
    from benchmark.run.cli import main

    d, write = files
    img, cam, leds = d / "img.png", d / "camera.json", d / "leds.csv"
    if case == "row_time":
        cam = write("c.json", camera_without("row_time_s"))
    elif case == "shared":
        leds = write("l.csv", LEDS + "5,1,1,2.5,0.05,3000\n")
    elif case == "lens":
        cam = write("c.json", dict(CAMERA, distortion=[0.1]))
    elif case == "bomb":
        img = write("b.png", png_declaring(100_000, 100_000))
    elif case == "unreadable":
        img = write("u.png", b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    else:
        leds = write("l.csv", LEDS + "0,2,2,2.5,0.05,3500\n")
    capsys.readouterr()
    assert main(["detect", str(img), "--camera", str(cam), "--leds", str(leds)]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("occbench: error: "), out.err
    assert any(str(p.name) in lines[0] for p in (img, cam, leds)), lines[0]
