"""Reading a dataset (format ``occbench/dataset-v1``): verified, naming any file that is missing,
truncated or altered.

Layout (docs/design.md, "Dataset format"): ``manifest.json``, ``camera.json``, ``leds.csv``, ``frames.csv``, ``imu.csv``,
``images/``, optional ``layers/``, and ``truth/`` (for the scorer only).  Every file is written to a
temporary name in its folder and renamed into place, so a crash never leaves a partial file under a
dataset name; the manifest (also renamed into place) lists each finished file with its sha256, so a
rerun knows what is done and what to redo."""
from __future__ import annotations

import io
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd

from benchmark.core.camera import Camera
from benchmark.core.exceptions import DatasetError, SceneError
from benchmark.core.frames import LedMap
from benchmark.data import shards
from benchmark.data.files import safe_relpath, sha256_bytes, sha256_file
from benchmark.data.images import ImageFile, ShardMember
from benchmark.data.manifest import FORMAT, MANIFEST
from benchmark.data.store import StorePath, location, open_bin
from benchmark.scene import Scene, scene_from_dict
from benchmark.world.geometry import intensity_profile

log = logging.getLogger("occbench")


# ------------------------------------------------------------------------------------------- read
TABLES: dict[str, dict[str, str]] = {
    "leds.csv": {"led_id": "int", "x_m": "float", "y_m": "float", "z_m": "float", "radius_m": "float",
                 "frequency_hz": "float"},
    "frames.csv": {"frame_id": "int", "pose_id": "int", "led_count": "int", "active_leds": "str",
                   "image": "str"},
    "imu.csv": {"frame_id": "int", "gravity_x": "float", "gravity_y": "float", "gravity_z": "float",
                "yaw_rad": "float"},
    "truth/ground_truth.csv": {"frame_id": "int", "x_m": "float", "y_m": "float", "z_m": "float",
                               "qw": "float", "qx": "float", "qy": "float", "qz": "float",
                               "captured_leds": "int"},
    "truth/led_pixels.csv": {"frame_id": "int", "led_id": "int", "u_px": "float", "v_px": "float",
                             "visible": "int"},
}

# The truth of the real world's errors (benchmark.data.realism): checked when the manifest lists them
# (datasets made before they existed have none).  truth/leds.csv adds nx,ny,nz for tilted fixtures,
# truth/ground_truth.csv the motion columns for a moving phone (extra columns are kept).
OPTIONAL_TABLES: dict[str, dict[str, str]] = {
    "truth/leds.csv": TABLES["leds.csv"],
    "truth/placement.csv": {"frame_id": "int", "x_m": "float", "y_m": "float", "z_m": "float"},
    # the LEDs' mirror images in view in a room with a glossy plane (benchmark.world.mirrors)
    "truth/mirror_images.csv": {"frame_id": "int", "led_id": "int", "surface": "str", "u_px": "float",
                                "v_px": "float", "whole": "int"},
}
MOTION_TYPES = {c: "float" for c in ("vx_m_s", "vy_m_s", "vz_m_s", "wx_rad_s", "wy_rad_s", "wz_rad_s")}


MAX_INT = 2 ** 53          # integers in the CSVs: exact in a float, far beyond any real id


def read_csv_text(path: "Path | StorePath", name: str, missing: str = "missing") -> pd.DataFrame:
    """A CSV as strings (nothing guessed, nothing turned into NaN), or a one-line DatasetError."""
    try:
        src = io.BytesIO(path.read_bytes()) if isinstance(path, StorePath) else path
        return pd.read_csv(src, dtype=str, keep_default_na=False)
    except FileNotFoundError:
        raise DatasetError(f"{name}: {missing}") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{name}: not a readable CSV ({str(exc).splitlines()[0]})") from None


def read_table(path: Path, columns: dict[str, str], name: str | None = None) -> pd.DataFrame:
    """Read a CSV and check its columns and types, naming the file, column and row on error."""
    name = name or str(path)
    df = read_csv_text(path, name)
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise DatasetError(f"{name}: missing column(s) {', '.join(missing)}")
    out = {}
    for col, kind in columns.items():
        s = df[col]
        if kind == "str":
            out[col] = s
            continue
        vals = pd.to_numeric(s, errors="coerce")
        bad = vals.isna() | ~np.isfinite(vals.to_numpy(dtype=float, na_value=np.nan))
        if kind == "int":
            bad |= (vals % 1 != 0) | (vals.abs() > MAX_INT)
        if bad.any():
            i = int(np.nonzero(bad.to_numpy())[0][0])
            raise DatasetError(f"{name}: row {i + 2}, column {col}: {s.iloc[i]!r} is not a finite "
                               f"{'integer' if kind == 'int' else 'number'}")
        out[col] = vals.astype(int if kind == "int" else float)
    extra = {c: df[c] for c in df.columns if c not in columns}
    return pd.DataFrame({**out, **extra})


def _unique(path: Path, df: pd.DataFrame, col: str) -> None:
    """Refuse a repeated ``col`` value, naming its row and the row it first appeared on."""
    dup = df[col].duplicated()
    if dup.any():
        i = int(np.argmax(dup.to_numpy()))
        first = int(np.argmax((df[col] == df[col].iloc[i]).to_numpy()))
        raise DatasetError(f"{path}: row {i + 2}: duplicate {col} {df[col].iloc[i]} (first at row "
                           f"{first + 2})")


def _distinct_images(path: Path, frames: pd.DataFrame) -> None:
    """Refuse two frames that name one image (compared as paths: ``images/./a.png`` is
    ``images/a.png``): each would be scored against its own truth on the other's pixels."""
    import posixpath
    first: dict[str, int] = {}
    for i, (fid, image) in enumerate(zip(frames["frame_id"], frames["image"])):
        key = posixpath.normpath(str(image))
        if key in first:
            j = first[key]
            raise DatasetError(f"{path}: row {i + 2}: frame_id {fid} names image {image!r}, as frame_id "
                               f"{frames['frame_id'].iloc[j]} does (row {j + 2}); each frame has its own")
        first[key] = i


@dataclass(frozen=True, eq=False)
class Dataset:
    root: "Path | StorePath"
    manifest: dict
    scene: Scene
    camera: Camera
    camera_json: dict
    leds: LedMap
    frames: pd.DataFrame
    imu: pd.DataFrame
    members: Mapping[str, tuple[int, int]] = field(default_factory=dict)   # shard member: (offset, size)

    def image_path(self, image: str) -> Path:
        """A frame's image file (the plain layout; in a shard, the shard's file)."""
        sh = shards.split(image)
        return safe_relpath(self.root, sh[0] if sh else image, f"{self.root / 'frames.csv'}")

    def image(self, image: str) -> "ImageFile | ShardMember":
        """A frame's image, either layout: called, it decodes; ``.read()`` gives its bytes."""
        if image not in self.members:
            return ImageFile(str(self.image_path(image)))
        offset, size = self.members[image]
        return ShardMember(str(self.image_path(image)), shards.split(image)[1], offset, size)

    def truth(self) -> tuple[pd.DataFrame, pd.DataFrame]:
        """Ground truth and projected LED centres: for the scorer (and oracle association) only."""
        gt = read_table(self.root / "truth/ground_truth.csv", _gt_columns(self.root))
        lp = read_table(self.root / "truth/led_pixels.csv", TABLES["truth/led_pixels.csv"])
        return gt, lp

    def truth_camera(self) -> Camera:
        """The camera the images were rendered with (``camera`` where the dataset predates it)."""
        if "truth/camera.json" not in self.manifest["files"]:
            return self.camera
        return _read_camera(self.root / "truth/camera.json")[0]

    def truth_leds(self) -> LedMap:
        """The true LED positions (``leds`` where the dataset predates them)."""
        if "truth/leds.csv" not in self.manifest["files"]:
            return self.leds
        return leds_from_table(read_table(self.root / "truth/leds.csv", OPTIONAL_TABLES["truth/leds.csv"]),
                               self.scene)

    def mirror_images(self) -> pd.DataFrame | None:
        """The LEDs' mirror images in view per frame (:mod:`benchmark.world.mirrors`), or None where the
        room has no glossy plane (or the dataset was made before they were listed)."""
        if "truth/mirror_images.csv" not in self.manifest["files"]:
            return None
        return read_table(self.root / "truth/mirror_images.csv", OPTIONAL_TABLES["truth/mirror_images.csv"])

    def placement(self) -> pd.DataFrame | None:
        """The marked points an experiment records as ground truth (``errors.placement``), or None."""
        if "truth/placement.csv" not in self.manifest["files"]:
            return None
        return read_table(self.root / "truth/placement.csv", OPTIONAL_TABLES["truth/placement.csv"])

    @property
    def sha256(self) -> str:
        """One hash for the whole dataset: the manifest's file list."""
        return sha256_bytes(json.dumps(self.manifest["files"], sort_keys=True).encode())


class _Repair:
    """The command that repairs a dataset (its manifest holds the scene: no scene file needed)."""

    def format(self, root) -> str:
        import shlex
        q = shlex.quote(str(root))
        return f"rerun `occbench render {q} --out {q} --resume` to repair it"


REPAIR = _Repair()


def _load_manifest(mpath: Path, if_missing: str, if_unreadable: str) -> dict:
    """The parsed manifest, or a one-line DatasetError saying what to do about it."""
    try:
        manifest = json.loads(mpath.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{mpath}: missing ({if_missing})") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{mpath}: unreadable ({exc}); {if_unreadable}") from None
    except RecursionError:
        raise DatasetError(f"{mpath}: unreadable (JSON nested too deep); {if_unreadable}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise DatasetError(f"{mpath}: format must be {FORMAT!r}")
    return manifest


def scene_of_dataset(root: str | Path) -> tuple[Scene, dict]:
    """The scene a dataset folder was rendered from, and its manifest's ``meta`` (to resume or
    repair it with ``occbench render DATASET --out DATASET``)."""
    root = location(root)
    mpath = root / MANIFEST
    manifest = _load_manifest(mpath, f"{root} is not a dataset (give a scene file)",
                              "render it again from its scene file")
    try:
        scene = scene_from_dict(manifest.get("scene"), f"{mpath}: scene")
    except SceneError as exc:
        raise DatasetError(str(exc)) from None
    meta = manifest.get("meta")
    return scene, (meta if isinstance(meta, dict) else {})


def open_dataset(root: str | Path, *, verify: bool = True) -> Dataset:
    """Read and validate a dataset (a folder, or a store's URL); refuses one whose files are
    missing, truncated or altered."""
    root = location(root)
    mpath = root / MANIFEST
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    if mpath.is_symlink():
        raise DatasetError(f"{mpath}: is a symbolic link; a dataset's manifest must be its own file")
    manifest = _load_manifest(mpath, f"is {root} a dataset? make one with `occbench render`",
                              "render it again from its scene file")
    if manifest.get("status") != "complete":
        raise DatasetError(f"{mpath}: the dataset is incomplete; {REPAIR.format(root=root)}")
    files = manifest.get("files")
    if not isinstance(files, dict):
        raise DatasetError(f"{mpath}: files: must be a mapping of path to hash")
    for rel, entry in files.items():
        p = safe_relpath(root, rel, str(mpath))
        if not p.is_file():
            raise DatasetError(f"{p}: missing; {REPAIR.format(root=root)}")
        if not isinstance(entry, dict) or "sha256" not in entry or "bytes" not in entry:
            raise DatasetError(f"{mpath}: files.{rel}: needs sha256 and bytes")
        if p.stat().st_size != entry["bytes"]:
            raise DatasetError(f"{p}: truncated or altered (size differs from the manifest); "
                               f"{REPAIR.format(root=root)}")
        if verify and sha256_file(p) != entry["sha256"]:
            raise DatasetError(f"{p}: altered (sha256 differs from the manifest); {REPAIR.format(root=root)}")
    for rel in ("camera.json", *TABLES):
        if rel not in files:
            raise DatasetError(f"{root / rel}: not listed in the manifest; {REPAIR.format(root=root)}")
    try:
        scene = scene_from_dict(manifest.get("scene"), f"{mpath}: scene")
    except SceneError as exc:
        raise DatasetError(str(exc)) from None
    camera, camera_json = _read_camera(root / "camera.json")
    for rel, cols in OPTIONAL_TABLES.items():
        if rel in files:
            read_table(root / rel, cols)
    if "truth/camera.json" in files:
        _read_camera(root / "truth/camera.json")
    leds_df = read_table(root / "leds.csv", TABLES["leds.csv"])
    frames = read_table(root / "frames.csv", TABLES["frames.csv"])
    imu = read_table(root / "imu.csv", TABLES["imu.csv"])
    _unique(root / "leds.csv", leds_df, "led_id")
    _unique(root / "frames.csv", frames, "frame_id")
    _distinct_images(root / "frames.csv", frames)
    members = {}
    for rel in files:
        if shards.is_shard(rel):
            members.update(shards.index(root / rel, rel))
    for i, rel in enumerate(frames["image"]):
        if rel not in files and rel not in members:
            raise DatasetError(f"{root / 'frames.csv'}: row {i + 2}: image {rel!r} is not in the manifest")
    ds = Dataset(root, manifest, scene, camera, camera_json, leds_from_table(leds_df, scene), frames, imu,
                 members)
    _check_consistency(ds, leds_df)
    return ds


def _read_camera(cpath: Path) -> tuple[Camera, dict]:
    try:
        camera_json = json.loads(cpath.read_text())
        return Camera.from_json(camera_json), camera_json
    except KeyError as exc:
        raise DatasetError(f"{cpath}: invalid camera (missing key {exc})") from None
    except (json.JSONDecodeError, TypeError, ValueError, AttributeError) as exc:
        raise DatasetError(f"{cpath}: invalid camera ({exc})") from None
    except RecursionError:
        raise DatasetError(f"{cpath}: invalid camera (JSON nested too deep)") from None


def _gt_columns(root: Path) -> dict[str, str]:
    """truth/ground_truth.csv's columns: the motion columns too where its header has them."""
    cols = dict(TABLES["truth/ground_truth.csv"])
    try:
        with open_bin(root / "truth/ground_truth.csv") as f:
            head = f.readline().decode("utf-8", "replace")
    except OSError:
        return cols
    if "vx_m_s" in head.strip().split(","):
        cols.update(MOTION_TYPES)
    return cols


def _check_consistency(ds: Dataset, leds_df: pd.DataFrame) -> None:
    """What the hashes cannot tell: that the files agree with each other and with the scene, so
    that a hand-made or hostile dataset is refused here, naming the file, not deep inside a solver."""
    from benchmark.core.camera import Camera as _Camera
    from benchmark.scene import MAX_PIXELS

    root, scene, camera, frames, imu = ds.root, ds.scene, ds.camera, ds.frames, ds.imu
    cpath, fpath = root / "camera.json", root / "frames.csv"
    want = _Camera.from_spec(scene.camera, scene.render.scale)
    if (camera.width, camera.height) != (want.width, want.height) or camera.width * camera.height > MAX_PIXELS:
        raise DatasetError(f"{cpath}: resolution_px {camera.width}x{camera.height} is not the scene's "
                           f"{want.width}x{want.height}")
    if not (np.all(np.isfinite(camera.dist)) and np.isfinite(camera.row_time_s) and camera.row_time_s >= 0):
        raise DatasetError(f"{cpath}: distortion and row_time_s must be finite (row_time_s >= 0)")
    lpath = root / "leds.csv"
    if len(leds_df) != scene.leds.n:
        raise DatasetError(f"{lpath}: {len(leds_df)} LEDs, the scene has {scene.leds.n}")
    if (leds_df["radius_m"] <= 0).any() or (leds_df["frequency_hz"] < 0).any():
        raise DatasetError(f"{lpath}: radius_m must be > 0 and frequency_hz >= 0")
    if frames.empty:
        raise DatasetError(f"{fpath}: no frames")
    known = set(int(i) for i in leds_df["led_id"])
    for i, (fid, k, active) in enumerate(zip(frames["frame_id"], frames["led_count"], frames["active_leds"])):
        try:
            ids = parse_ids(active)
        except ValueError:
            raise DatasetError(f"{fpath}: row {i + 2}, column active_leds: {active!r} is not a list of "
                               "LED ids") from None
        if fid < 0 or k < 1 or len(ids) != k or len(set(ids)) != k or not set(ids) <= known:
            raise DatasetError(f"{fpath}: row {i + 2}: frame_id must be >= 0 and active_leds must be "
                               f"led_count ({k}) distinct ids of leds.csv (got {active!r})")
    fids = set(int(f) for f in frames["frame_id"])
    gt = read_table(root / "truth/ground_truth.csv", _gt_columns(root))
    lp = read_table(root / "truth/led_pixels.csv", TABLES["truth/led_pixels.csv"])
    for rel, df in (("imu.csv", imu), ("truth/ground_truth.csv", gt)):
        ids = df["frame_id"]
        if ids.duplicated().any() or set(int(f) for f in ids) != fids:
            extra = sorted(set(int(f) for f in ids) ^ fids)
            raise DatasetError(f"{root / rel}: frame_id must list each frame of frames.csv once "
                               f"({'frame ' + str(extra[0]) + ' differs' if extra else 'a frame appears twice'})")
    if not set(int(f) for f in lp["frame_id"]) <= fids or not set(int(i) for i in lp["led_id"]) <= known \
            or not lp["visible"].isin([0, 1]).all():
        raise DatasetError(f"{root / 'truth/led_pixels.csv'}: frame_id, led_id must be of frames.csv and "
                           "leds.csv, visible 0 or 1")
    for rel in frames["image"]:
        img = ds.image(rel)
        kind, w, h = image_header(img)
        if (w, h) != (camera.width, camera.height):
            raise DatasetError(f"{img.path if isinstance(img, ImageFile) else img}: {w}x{h} px, "
                               f"camera.json says {camera.width}x{camera.height}")


_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def _head_tail(img: "ImageFile | ShardMember") -> tuple[bytes, bytes]:
    """An image's first 64 KiB and last 12 bytes (a shard member's within the shard)."""
    start, size = (0, None) if isinstance(img, ImageFile) else (img.offset, img.size)
    with open_bin(img.path) as f:
        if size is None:
            size = f.seek(0, os.SEEK_END)
        f.seek(start)
        head = f.read(min(1 << 16, size))
        f.seek(start + max(0, size - 12))
        return head, f.read(min(12, size))


def image_header(img: "Path | ImageFile | ShardMember") -> tuple[str, int, int]:
    """(``'png'`` | ``'jpeg'``, width, height) from the image's header, without decoding it;
    refuses a file that is not a PNG or JPEG, or whose end marker is missing (truncated)."""
    img = img if isinstance(img, (ImageFile, ShardMember)) else ImageFile(str(img))
    path = img.path if isinstance(img, ImageFile) else str(img)
    try:
        head, tail = _head_tail(img)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read image ({exc.strerror or exc})") from None
    if head.startswith(_PNG_SIG):
        if len(head) < 24 or head[12:16] != b"IHDR":
            raise DatasetError(f"{path}: a PNG without its header (truncated?)")
        if tail != _PNG_END:
            raise DatasetError(f"{path}: truncated PNG (no end marker)")
        return "png", int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head.startswith(b"\xff\xd8"):
        if not tail.endswith(b"\xff\xd9"):
            raise DatasetError(f"{path}: truncated JPEG (no end marker)")
        i = 2
        while i + 9 <= len(head):
            if head[i] != 0xFF:
                break
            marker, seg = head[i + 1], int.from_bytes(head[i + 2:i + 4], "big")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                return "jpeg", int.from_bytes(head[i + 7:i + 9], "big"), int.from_bytes(head[i + 5:i + 7], "big")
            i += 2 + seg
        raise DatasetError(f"{path}: a JPEG without a readable frame header")
    raise DatasetError(f"{path}: not a PNG or JPEG image")


def leds_to_table(leds: LedMap) -> pd.DataFrame:
    return pd.DataFrame({"led_id": leds.ids, "x_m": leds.positions[:, 0], "y_m": leds.positions[:, 1],
                         "z_m": leds.positions[:, 2], "radius_m": leds.radius_m,
                         "frequency_hz": leds.frequency_hz})


def leds_from_table(df: pd.DataFrame, scene: Scene | None = None) -> LedMap:
    flux = np.full(len(df), scene.leds.luminous_flux_lm) if scene is not None else None
    return LedMap(ids=df["led_id"].to_numpy(int), positions=df[["x_m", "y_m", "z_m"]].to_numpy(float),
                  radius_m=df["radius_m"].to_numpy(float), frequency_hz=df["frequency_hz"].to_numpy(float),
                  luminous_flux_lm=flux, intensity_profile=intensity_profile(scene) if scene is not None else None)


def parse_ids(s: str) -> list[int]:
    """``frames.csv``'s ``active_leds`` ("0 2 6") as ids."""
    return [int(x) for x in str(s).split()]
