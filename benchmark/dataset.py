"""The on-disk dataset (format ``occbench/dataset-v1``): atomic writes, resume, verified reads.

Layout (DESIGN.md): ``manifest.json``, ``camera.json``, ``leds.csv``, ``frames.csv``, ``imu.csv``,
``images/``, optional ``layers/``, and ``truth/`` (for the scorer only).  Every file is written to a
temporary name in its folder and renamed into place, so a crash never leaves a partial file under a
dataset name; the manifest (also renamed into place) lists each finished file with its sha256, so a
rerun knows what is done and what to redo.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pandas as pd

from .camera import Camera
from .geometry import LedMap
from .scene import Scene, SceneError, scene_from_dict

FORMAT = "occbench/dataset-v1"
MANIFEST = "manifest.json"


class DatasetError(ValueError):
    """A dataset that is missing, incomplete, altered or malformed; ``str()`` is one line."""


def package_version() -> str:
    try:
        from importlib.metadata import version
        return version("occbench")
    except Exception:  # noqa: BLE001 - running from a source tree that is not installed
        return "0+unknown"


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def atomic_write(path: str | Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def csv_bytes(df: pd.DataFrame) -> bytes:
    buf = io.StringIO()
    df.to_csv(buf, index=False, lineterminator="\n", float_format="%.9g")
    return buf.getvalue().encode()


def safe_relpath(root: Path, rel: str, what: str) -> Path:
    """``root / rel``, refusing anything that leaves the dataset (``..``, absolute, links out)."""
    if not isinstance(rel, str) or not rel or rel.startswith(("/", "\\")) or ":" in rel:
        raise DatasetError(f"{what}: path {rel!r} is not a relative path inside the dataset")
    parts = Path(rel).parts
    if any(p in ("..", "") for p in parts):
        raise DatasetError(f"{what}: path {rel!r} points outside the dataset")
    p = root / rel
    real_root = root.resolve()
    try:
        p.resolve().relative_to(real_root)
    except ValueError:
        raise DatasetError(f"{what}: path {rel!r} resolves outside the dataset (a symlink?)") from None
    return p


# ------------------------------------------------------------------------------------------ write
class DatasetWriter:
    """Writes a dataset file by file, recording hashes; resumes a dataset of the same scene."""

    def __init__(self, root: str | Path, scene: Scene, *, resume: bool = True):
        self.root = Path(root)
        self.scene = scene
        self.scene_dict = scene.to_dict()
        self.manifest: dict[str, Any] = {
            "format": FORMAT, "package_version": package_version(), "scene": self.scene_dict,
            "scene_sha256": sha256_bytes(json.dumps(self.scene_dict, sort_keys=True).encode()),
            "status": "partial", "files": {}, "meta": {},
        }
        mpath = self.root / MANIFEST
        if mpath.exists():
            try:
                old = json.loads(mpath.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise DatasetError(f"{mpath}: unreadable manifest ({exc}); remove the folder to start "
                                   "afresh") from None
            if old.get("format") != FORMAT:
                raise DatasetError(f"{mpath}: not an {FORMAT} dataset; choose another --out folder")
            if old.get("scene_sha256") != self.manifest["scene_sha256"]:
                raise DatasetError(f"{self.root}: holds a dataset of a different scene "
                                   f"({old.get('scene', {}).get('name')!r}); choose another --out "
                                   "folder or delete it")
            if resume:
                self.manifest["files"] = dict(old.get("files", {}))
                self.manifest["meta"] = dict(old.get("meta", {}))
        elif self.root.exists() and any(self.root.iterdir()):
            raise DatasetError(f"{self.root}: folder exists, is not empty and has no {MANIFEST}; "
                               "choose another --out folder")

    def done(self, rel: str) -> bool:
        """Whether ``rel`` was written by an earlier run and is still intact on disk."""
        entry = self.manifest["files"].get(rel)
        p = self.root / rel
        if entry is None or not p.is_file() or p.stat().st_size != entry["bytes"]:
            return False
        return sha256_file(p) == entry["sha256"]

    def write(self, rel: str, data: bytes | str) -> str:
        raw = data.encode() if isinstance(data, str) else data
        path = safe_relpath(self.root, rel, "dataset")
        atomic_write(path, raw)
        digest = sha256_bytes(raw)
        self.manifest["files"][rel] = {"sha256": digest, "bytes": len(raw)}
        return digest

    def write_table(self, rel: str, df: pd.DataFrame) -> str:
        return self.write(rel, csv_bytes(df))

    def forget(self, prefix: str) -> None:
        for k in [k for k in self.manifest["files"] if k.startswith(prefix)]:
            del self.manifest["files"][k]

    def commit(self, status: str = "partial", **meta: Any) -> None:
        self.manifest["status"] = status
        self.manifest["meta"].update(meta)
        self.manifest["files"] = dict(sorted(self.manifest["files"].items()))
        atomic_write(self.root / MANIFEST, json.dumps(self.manifest, indent=1, sort_keys=True) + "\n")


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


def read_table(path: Path, columns: dict[str, str], name: str | None = None) -> pd.DataFrame:
    """Read a CSV and check its columns and types, naming the file, column and row on error."""
    name = name or str(path)
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False)
    except FileNotFoundError:
        raise DatasetError(f"{name}: missing") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{name}: not a readable CSV ({str(exc).splitlines()[0]})") from None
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
            bad |= (vals % 1 != 0)
        if bad.any():
            i = int(np.nonzero(bad.to_numpy())[0][0])
            raise DatasetError(f"{name}: row {i + 2}, column {col}: {s.iloc[i]!r} is not a finite "
                               f"{'integer' if kind == 'int' else 'number'}")
        out[col] = vals.astype(int if kind == "int" else float)
    extra = {c: df[c] for c in df.columns if c not in columns}
    return pd.DataFrame({**out, **extra})


@dataclass(frozen=True, eq=False)
class Dataset:
    root: Path
    manifest: dict
    scene: Scene
    camera: Camera
    camera_json: dict
    leds: LedMap
    frames: pd.DataFrame
    imu: pd.DataFrame

    def image_path(self, image: str) -> Path:
        return safe_relpath(self.root, image, f"{self.root / 'frames.csv'}")

    def truth(self) -> tuple[pd.DataFrame, pd.DataFrame]:
        """Ground truth and projected LED centres: for the scorer (and oracle association) only."""
        gt = read_table(self.root / "truth/ground_truth.csv", TABLES["truth/ground_truth.csv"])
        lp = read_table(self.root / "truth/led_pixels.csv", TABLES["truth/led_pixels.csv"])
        return gt, lp

    @property
    def sha256(self) -> str:
        """One hash for the whole dataset: the manifest's file list."""
        return sha256_bytes(json.dumps(self.manifest["files"], sort_keys=True).encode())


REPAIR = "rerun `occbench render SCENE --out {root} --resume` to repair it"


def open_dataset(root: str | Path, *, verify: bool = True) -> Dataset:
    """Read and validate a dataset; refuses one whose files are missing, truncated or altered."""
    root = Path(root)
    mpath = root / MANIFEST
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    try:
        manifest = json.loads(mpath.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{mpath}: missing (is {root} a dataset? make one with `occbench render`)") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{mpath}: unreadable ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise DatasetError(f"{mpath}: format must be {FORMAT!r}")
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
    cpath = root / "camera.json"
    try:
        camera_json = json.loads(cpath.read_text())
        camera = Camera.from_json(camera_json)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{cpath}: invalid camera ({exc})") from None
    leds_df = read_table(root / "leds.csv", TABLES["leds.csv"])
    frames = read_table(root / "frames.csv", TABLES["frames.csv"])
    imu = read_table(root / "imu.csv", TABLES["imu.csv"])
    if leds_df["led_id"].duplicated().any():
        raise DatasetError(f"{root / 'leds.csv'}: duplicate led_id {leds_df['led_id'][leds_df['led_id'].duplicated()].iloc[0]}")
    if frames["frame_id"].duplicated().any():
        raise DatasetError(f"{root / 'frames.csv'}: duplicate frame_id")
    for i, rel in enumerate(frames["image"]):
        if rel not in files:
            raise DatasetError(f"{root / 'frames.csv'}: row {i + 2}: image {rel!r} is not in the manifest")
    leds = leds_from_table(leds_df, scene)
    return Dataset(root, manifest, scene, camera, camera_json, leds, frames, imu)


def leds_to_table(leds: LedMap) -> pd.DataFrame:
    return pd.DataFrame({"led_id": leds.ids, "x_m": leds.positions[:, 0], "y_m": leds.positions[:, 1],
                         "z_m": leds.positions[:, 2], "radius_m": leds.radius_m,
                         "frequency_hz": leds.frequency_hz})


def leds_from_table(df: pd.DataFrame, scene: Scene | None = None) -> LedMap:
    flux = np.full(len(df), scene.leds.luminous_flux_lm) if scene is not None else None
    return LedMap(ids=df["led_id"].to_numpy(int), positions=df[["x_m", "y_m", "z_m"]].to_numpy(float),
                  radius_m=df["radius_m"].to_numpy(float), frequency_hz=df["frequency_hz"].to_numpy(float),
                  luminous_flux_lm=flux)


def parse_ids(s: str) -> list[int]:
    return [int(x) for x in str(s).split()]


def iter_frames(ds: Dataset) -> Iterable[dict]:
    for row in ds.frames.itertuples(index=False):
        yield row._asdict()
