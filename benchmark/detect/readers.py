"""The files ``occbench detect`` reads: an image, a ``camera.json`` and a ``leds.csv``.

Each reader returns what it read and a list of notes (things the user may want to know, none of
them an error; the CLI prints them), and raises a one-line :class:`~benchmark.core.exceptions.DetectError`
naming the file and the key, row or problem for input it cannot use:

* ``camera.json``: ``K`` (3 × 3, positive focal lengths), ``resolution_px`` ([width, height]) and
  ``distortion`` (exactly 5 coefficients k1 k2 p1 p2 k3, OpenCV's order; zeros for none) are
  required; ``row_time_s`` too, for decoded ids (:func:`read_inputs`).
* ``leds.csv``: ``led_id,x_m,y_m,z_m`` required, ``frequency_hz`` for decoded ids; each led_id
  once; a bad value is named by row and column.
* the image: a PNG or JPEG whose header declares more than :data:`MAX_IMAGE_PIXELS` is refused
  before it is decoded (an image bomb: a few bytes that would take gigabytes), and so is a file
  no decoder can read.

What decoded ids need and what is only noted is decided in :func:`benchmark.detect.ids.check_decode_inputs`.
"""
from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from benchmark.core.camera import Camera, scaled_intrinsics
from benchmark.core.exceptions import DetectError
from benchmark.core.frames import LedMap
from benchmark.data.images import ImageFile, ShardMember
from benchmark.data.store import is_url, open_bin
from benchmark.detect.ids import check_decode_inputs

MAX_IMAGE_PIXELS = 250_000_000     # above any phone sensor's (200 MP) and any rendered frame's
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_LENS = "give 5: [k1, k2, p1, p2, k3] (OpenCV's order; [0, 0, 0, 0, 0] for a lens without distortion)"


@dataclass(frozen=True)
class DetectInputs:
    """An image with the camera that took it (fitted to the image's size) and the LED map."""
    image: np.ndarray
    camera: Camera
    leds: LedMap
    notes: list[str] = field(default_factory=list)


def read_inputs(image_path, camera_json_path, leds_csv_path) -> DetectInputs:
    """The three files of ``occbench detect``, checked for decoded ids (a row time, distinct
    frequencies), the camera fitted to the image."""
    cam, notes = read_camera_json(camera_json_path)
    leds, more = read_leds_csv(leds_csv_path)
    notes = notes + more + check_decode_inputs(cam.row_time_s, leds, camera=str(camera_json_path),
                                               led_map=str(leds_csv_path))
    img = read_image(image_path)
    h, w = img.shape[:2]
    cam, fitted = fit_camera(cam, w, h, f"{image_path}: image is {w}x{h} but {camera_json_path} says "
                                        f"{cam.width}x{cam.height}")
    return DetectInputs(img, cam, leds, notes + fitted)


# ------------------------------------------------------------------------------------ the image
def read_image(path) -> np.ndarray:
    """An image file's pixels (:func:`benchmark.sensor.decode`), its declared size checked first."""
    from benchmark.sensor import decode

    if isinstance(path, ImageFile):
        path = path.path
    if isinstance(path, ShardMember) or is_url(path):   # a shard's member, an object store's file
        p, data = str(path), path.read() if isinstance(path, ShardMember) else _read_url(path)
        size = declared_size(io.BytesIO(data), p)
    else:
        p = data = Path(path)
        size = image_size(p)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        w, h = size
        raise DetectError(f"{p}: declares {w} x {h} px ({w * h / 1e6:,.0f} MP), more than the "
                          f"{MAX_IMAGE_PIXELS / 1e6:.0f} MP occbench decodes: not a photo it can use")
    try:
        return decode(data, str(p))
    except ValueError as exc:        # decode names the file
        raise DetectError(str(exc).splitlines()[0]) from None
    except cv2.error as exc:
        raise DetectError(f"{p}: not a readable image (OpenCV: {str(exc).strip().splitlines()[-1]})") from None


def _read_url(url: str) -> bytes:
    try:
        with open_bin(url) as f:
            return f.read()
    except OSError as exc:
        raise DetectError(f"{url}: cannot read image: {exc}") from None


def image_size(p: Path) -> tuple[int, int] | None:
    """(width, height) as a PNG's or JPEG's header declares it, or None (another format, or a
    header this does not follow: the decoder judges).  Unlike the dataset's own check, a JPEG's
    frame header may sit anywhere (phones put large metadata before it) and data may follow its
    end (phones append motion photos)."""
    try:
        with open(p, "rb") as f:
            return declared_size(f, p)
    except FileNotFoundError:
        raise DetectError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise DetectError(f"{p}: a folder, not an image") from None
    except OSError as exc:
        raise DetectError(f"{p}: cannot read image: {exc.strerror or exc}") from None


def declared_size(f, name) -> tuple[int, int] | None:
    """:func:`image_size` of an open image file ``f`` (named ``name`` in an error)."""
    head = f.read(24)
    if head.startswith(_PNG_SIG):
        if len(head) < 24 or head[12:16] != b"IHDR":
            raise DetectError(f"{name}: a PNG without its header (truncated?)")
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head.startswith(b"\xff\xd8"):
        f.seek(2)
        return _jpeg_frame_size(f)
    return None


def _jpeg_frame_size(f) -> tuple[int, int] | None:
    """(width, height) from the first frame header (SOFn) of a JPEG read from after its SOI."""
    while True:
        b = f.read(2)
        if len(b) < 2 or b[0] != 0xFF:
            return None
        marker = b[1]
        while marker == 0xFF:                      # fill bytes
            nb = f.read(1)
            if not nb:
                return None
            marker = nb[0]
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:   # markers without a length
            continue
        if marker in (0xD9, 0xDA):                 # the end, or scan data, before a frame header
            return None
        ln = f.read(2)
        if len(ln) < 2 or int.from_bytes(ln, "big") < 2:
            return None
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            d = f.read(5)
            return (int.from_bytes(d[3:5], "big"), int.from_bytes(d[1:3], "big")) if len(d) == 5 else None
        f.seek(int.from_bytes(ln, "big") - 2, 1)


# ------------------------------------------------------------------------------------ the camera
def read_camera_json(path: str | Path) -> tuple[Camera, list[str]]:
    """A camera.json (``K``, ``distortion``, ``resolution_px``, ``row_time_s``) → the camera."""
    p = Path(path)
    d = _json_object(p)
    for key in ("K", "resolution_px"):
        if key not in d:
            raise DetectError(f"{p}: missing key {key!r} (needs K, distortion, resolution_px, row_time_s)")
    if "distortion" not in d:
        raise DetectError(f"{p}: missing key 'distortion': {_LENS}")
    _check_distortion(p, d["distortion"])
    try:
        res = [int(x) for x in d["resolution_px"]]
        if len(res) != 2 or min(res) <= 0:
            raise ValueError("resolution_px must be [width, height] in pixels")
        cam = Camera.from_json(d)
        rt = float(d.get("row_time_s", 0.0))
        if not math.isfinite(rt) or rt < 0:
            raise ValueError("row_time_s must be a non-negative number of seconds")
    except (TypeError, ValueError, KeyError) as exc:
        raise DetectError(f"{p}: {exc}") from None
    return cam, []


MAX_CAMERA_BYTES = 1 << 20          # a camera.json is a few hundred bytes; a huge one is no camera file


def _json_object(p: Path) -> dict:
    try:
        if p.stat().st_size > MAX_CAMERA_BYTES:
            raise DetectError(f"{p}: {p.stat().st_size} bytes, too large to be a camera file "
                              f"(at most {MAX_CAMERA_BYTES})")
        d = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DetectError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DetectError(f"{p}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise DetectError(f"{p}: malformed JSON at line {exc.lineno}: {exc.msg}") from None
    except RecursionError:
        raise DetectError(f"{p}: JSON nested too deep to be a camera file") from None
    if not isinstance(d, dict):
        raise DetectError(f"{p}: a camera file must be a JSON object")
    return d


def _check_distortion(p: Path, dist) -> None:
    """Exactly five finite numbers: the camera model's lens is OpenCV's 5-coefficient one, and
    fewer or more would be read as another lens without a word."""
    if not isinstance(dist, list):
        raise DetectError(f"{p}: distortion is {type(dist).__name__}, not a list; {_LENS}")
    if len(dist) != 5:
        raise DetectError(f"{p}: distortion has {len(dist)} coefficient(s); {_LENS}")
    for x in dist:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise DetectError(f"{p}: distortion: {x!r} is not a finite number; {_LENS}")


# -------------------------------------------------------------------------------------- the LEDs
def read_leds_csv(path: str | Path) -> tuple[LedMap, list[str]]:
    """A leds.csv (``led_id,x_m,y_m,z_m``, optional ``radius_m`` and ``frequency_hz``, whose
    empty cells are LEDs without a frequency) → the LED map."""
    import pandas as pd

    p = Path(path)
    if not p.exists():
        raise DetectError(f"{p}: no such file")
    try:
        df = pd.read_csv(p)
    except Exception as exc:  # pandas raises many kinds
        raise DetectError(f"{p}: not a readable CSV: {str(exc).splitlines()[0] if str(exc) else exc}") from None
    need = ["led_id", "x_m", "y_m", "z_m"]
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise DetectError(f"{p}: missing column(s) {', '.join(missing)} "
                          "(needs led_id,x_m,y_m,z_m,radius_m,frequency_hz)")
    if len(df) == 0:
        raise DetectError(f"{p}: no LEDs listed")
    ids = _column(p, df, "led_id", integer=True).astype(int)
    pos = np.column_stack([_column(p, df, c) for c in ("x_m", "y_m", "z_m")])
    rad = _column(p, df, "radius_m", blank=np.nan) if "radius_m" in df.columns else np.zeros(len(df))
    fr = _column(p, df, "frequency_hz", blank=0.0) if "frequency_hz" in df.columns else np.zeros(len(df))
    first: dict[int, int] = {}
    for row, i in enumerate(ids.tolist()):
        if i in first:
            raise DetectError(f"{p}: row {row + 2}: led_id {i} appears twice (first at row {first[i] + 2})")
        first[i] = row
    return LedMap(ids=ids, positions=pos, radius_m=rad, frequency_hz=fr), []


def _column(p: Path, df, col: str, *, integer: bool = False, blank: float | None = None) -> np.ndarray:
    """A column as float64, every cell a finite number (an integer with ``integer``; empty cells
    ``blank`` where that is given), or an error naming the row (rows count the header as 1)."""
    import pandas as pd

    raw = df[col]
    v = np.array(pd.to_numeric(raw, errors="coerce"), dtype=float)
    empty = raw.isna().to_numpy()
    if blank is not None:
        v[empty] = blank
    ok = np.isfinite(v) | (empty & (blank is not None))
    if integer:
        ok &= np.isfinite(v) & (v == np.round(v))
    if not ok.all():
        r = int(np.argmin(ok))
        what = "an integer" if integer else "a finite number"
        cell = "empty" if empty[r] else repr(str(raw.iloc[r]))
        raise DetectError(f"{p}: row {r + 2}, column {col}: {cell} is not {what}")
    return v


def fit_camera(cam: Camera, w: int, h: int, what: str) -> tuple[Camera, list[str]]:
    """The camera as it took a ``w`` × ``h`` image: itself; transposed (a portrait photo from a
    landscape calibration: its stripes run the other way, which detection finds by itself); or
    scaled (a downsized photo: each of its lines spans several sensor lines, so their time
    grows with it), or both.  Anything else is refused with ``what``.  One note says which."""
    if (w, h) == (cam.width, cam.height):
        return cam, []
    for turn in (False, True):
        c = _turned(cam) if turn else cam
        s = w / c.width
        if abs(h / c.height - s) <= 0.01 * s:
            how = " and ".join(["turned by 90 degrees"] * turn + [f"scaled by {s:.4g}"] * (abs(s - 1) > 1e-12))
            notes = [f"{what}: taking it as the camera's image {how}"]
            if abs(s - 1) <= 1e-12:
                return c, notes
            return Camera(K=scaled_intrinsics(c.K, s, s), dist=c.dist.copy(), width=w, height=h,
                          row_time_s=c.row_time_s / s, name=c.name), notes
    raise DetectError(f"{what} (not the same camera, turned or scaled; give its own camera.json)")


def _turned(cam: Camera) -> Camera:
    """The same camera turned by 90 degrees (x and y, and so p1 and p2, swap)."""
    K = np.array([[cam.fy, 0, cam.K[1, 2]], [0, cam.fx, cam.K[0, 2]], [0, 0, 1]])
    k1, k2, p1, p2, k3 = cam.dist5
    return Camera(K=K, dist=np.array([k1, k2, p2, p1, k3]), width=cam.height, height=cam.width,
                  row_time_s=cam.row_time_s, name=cam.name)
