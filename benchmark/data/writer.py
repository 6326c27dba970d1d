"""Writing a dataset: one locked writer per folder, atomic files, a journal, and a manifest that
lists every finished file with its sha256, so that a rerun resumes and never mixes two producers."""
from __future__ import annotations

import json
import logging
import os
import re
import time
from pathlib import Path
from typing import Any

import pandas as pd

from benchmark.core.exceptions import DatasetError
from benchmark.core.locks import try_lock
from benchmark.data.files import csv_bytes, safe_relpath, sha256_bytes, sha256_file
from benchmark.data.manifest import FORMAT, MANIFEST, package_version, producer, producer_change
from benchmark.data.store import StorePath, atomic_write, location, state_dir, take_lease
from benchmark.scene import Scene

log = logging.getLogger("occbench")
_held_locks: dict[str, int] = {}  # realpath -> fd: this process's dataset locks


# ------------------------------------------------------------------------------------------ write
# Files of the writer's own in the dataset folder: never dataset names, always dot-prefixed.
LOCK = ".occbench.lock"          # held (flock) by the one process writing the dataset
JOURNAL = ".occbench.journal"    # one JSON line per finished file since the manifest was written
TMP_RE = re.compile(r"^\..+\.[A-Za-z0-9_]+\.tmp$")   # atomic_write's temporaries: .NAME.XXXX.tmp
MANIFEST_INTERVAL_S = 10.0       # a partial manifest is rewritten at most this often (journal between)
MANIFEST_SHARE = 0.05            # ... and takes at most this share of the writer's time


def _own_file(name: str) -> bool:
    return name in (LOCK, JOURNAL) or bool(TMP_RE.match(name))


def _lock(root: Path, name: object = None) -> None:
    """One writer per dataset (``name``, where ``root`` is its local state folder): a second
    process gets a clear error instead of interleaved files.  The lock (``flock``) goes with the
    process, however it ends (SIGKILL included)."""
    key = os.path.realpath(root)
    if key in _held_locks:
        return
    root.mkdir(parents=True, exist_ok=True)
    fd = try_lock(root / LOCK)
    if fd is None:
        raise DatasetError(f"{name or root}: another process is writing this dataset (it holds {LOCK}); "
                           "wait for it to finish")
    _held_locks[key] = fd


def clean_temporaries(root: Path) -> int:
    """Remove the temporaries an interrupted writer left (``.NAME.XXXX.tmp``); returns how many.
    Call only while holding the dataset's lock."""
    n = 0
    for dirpath, _, names in os.walk(root):
        for name in names:
            if TMP_RE.match(name):
                try:
                    os.unlink(os.path.join(dirpath, name))
                    n += 1
                except FileNotFoundError:
                    pass
    return n


class DatasetWriter:
    """Writes a dataset file by file, recording hashes; resumes a dataset of the same scene.

    Crash safety (SIGKILL at any instant): every file is renamed into place whole, so a dataset
    name is either absent or complete; the temporaries of a killed run are dot-prefixed
    (``.NAME.XXXX.tmp``), never read, and removed by the next writer.  What is finished is recorded
    in a journal (one line appended per file) and, every :data:`MANIFEST_INTERVAL_S` and at the
    end, in the manifest (renamed into place); a rerun trusts neither blindly: a file counts as
    done only when its size and sha256 match the record.  In an object store (``root`` a URL:
    :mod:`benchmark.data.store`) each file is one put, and the lock and journal are this machine's
    (:func:`benchmark.data.store.state_dir`), with a lease object in the store.
    """

    def __init__(self, root: "str | Path | StorePath", scene: Scene, *, resume: bool = True):
        self.root = location(root)
        # the lock and the journal need a local file system: in an object store, this machine's
        # state folder of the dataset (a lease object in the store says who writes it)
        self._state = self.root if isinstance(self.root, Path) else state_dir(self.root)
        self.scene = scene
        self.scene_dict = scene.to_dict()
        self.manifest: dict[str, Any] = {
            "format": FORMAT, "package_version": package_version(), "producer": producer(),
            "scene": self.scene_dict,
            "scene_sha256": sha256_bytes(json.dumps(self.scene_dict, sort_keys=True).encode()),
            "status": "partial", "files": {}, "meta": {},
        }
        self._last_manifest: float | None = None
        self._manifest_cost_s = 0.0       # what the last manifest write took
        self._journal_fd: int | None = None
        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"{self.root}: exists and is not a folder; choose another --out")
        mpath = self.root / MANIFEST
        if mpath.is_symlink():
            raise DatasetError(f"{mpath}: is a symbolic link; a dataset's manifest must be its own file")
        if mpath.exists():
            try:
                old = json.loads(mpath.read_text())
            except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise DatasetError(f"{mpath}: unreadable manifest ({exc}); remove the folder to start "
                                   "afresh") from None
            if not isinstance(old, dict) or old.get("format") != FORMAT:
                raise DatasetError(f"{mpath}: not an {FORMAT} dataset; choose another --out folder")
            if old.get("scene_sha256") != self.manifest["scene_sha256"]:
                name = old.get("scene", {}).get("name") if isinstance(old.get("scene"), dict) else None
                raise DatasetError(f"{self.root}: holds a dataset of a different scene "
                                   f"({name!r}); choose another --out folder or delete it")
            change = producer_change(old.get("producer"), self.manifest["producer"])
            if resume and change and old.get("files"):
                log.warning("%s: rendered by another producer (%s); rendering it afresh, so that "
                            "it does not mix the frames of two", self.root, change)
                resume = False
            if resume:
                files, meta = old.get("files", {}), old.get("meta", {})
                self.manifest["files"] = dict(files) if isinstance(files, dict) else {}
                self.manifest["meta"] = dict(meta) if isinstance(meta, dict) else {}
        elif self.root.exists() and any(not _own_file(q.name) for q in self.root.iterdir()):
            raise DatasetError(f"{self.root}: folder exists, is not empty and has no {MANIFEST}; "
                               "choose another --out folder")
        self._take_lock()
        jpath = self._state / JOURNAL
        if resume and jpath.exists():
            self._replay(jpath)
        self._journal_fd = os.open(jpath, os.O_WRONLY | os.O_CREAT | os.O_APPEND
                                   | (0 if resume else os.O_TRUNC), 0o644)

    def _take_lock(self) -> None:
        _lock(self._state, self.root)
        if isinstance(self.root, StorePath):
            take_lease(self.root / LOCK)        # (an object store's puts leave no temporaries)
        else:
            clean_temporaries(self.root)

    def _replay(self, jpath: Path) -> None:
        """Add the journal's records (a torn last line, from a kill mid-append, is skipped)."""
        for line in jpath.read_bytes().split(b"\n"):
            try:
                rec = json.loads(line)
                rel, entry = rec["file"], {"sha256": str(rec["sha256"]), "bytes": int(rec["bytes"])}
            except (ValueError, KeyError, TypeError):
                continue
            if isinstance(rel, str):
                self.manifest["files"][rel] = entry

    def done(self, rel: str) -> bool:
        """Whether ``rel`` was written by an earlier run and is still intact on disk."""
        entry = self.manifest["files"].get(rel)
        p = self.root / rel
        try:
            if entry is None or not p.is_file() or p.stat().st_size != entry["bytes"]:
                return False
            return sha256_file(p) == entry["sha256"]
        except (TypeError, KeyError, OSError):
            return False

    def write(self, rel: str, data: bytes | str) -> str:
        raw = data.encode() if isinstance(data, str) else data
        atomic_write(self._checked(rel), raw)
        self.record(rel, {"sha256": sha256_bytes(raw), "bytes": len(raw)})
        return self.manifest["files"][rel]["sha256"]

    def record(self, rel: str, entry: dict) -> None:
        """Record ``rel`` as finished, as ``entry`` (sha256, bytes) says: a file this writer wrote,
        or one a worker wrote into the dataset's store (:func:`benchmark.data.store.put_files`)."""
        self._checked(rel)
        self.manifest["files"][rel] = {"sha256": str(entry["sha256"]), "bytes": int(entry["bytes"])}
        if self._journal_fd is not None:      # one write(2) per record: whole lines, in order
            os.write(self._journal_fd, json.dumps({"file": rel, **self.manifest["files"][rel]}).encode() + b"\n")

    def _checked(self, rel: str) -> Path:
        """``rel``'s path in the dataset, refusing a name outside it or one the writer keeps."""
        path = safe_relpath(self.root, rel, "dataset")
        if _own_file(path.name) or rel == MANIFEST:
            raise DatasetError(f"dataset: {rel!r} is a name the writer keeps for itself")
        return path

    def adopt(self, rel: str, src: Path, entry: dict) -> None:
        """Take ``src`` (a verified file of another dataset, its manifest ``entry``) as ``rel``:
        hard-linked where the file system allows (no bytes copied), else copied."""
        path = safe_relpath(self.root, rel, "dataset")
        if not (isinstance(path, Path) and isinstance(src, Path)):
            atomic_write(path, src.read_bytes())
            return self.record(rel, entry)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.link.tmp")
        try:
            os.link(src, tmp)
        except OSError:
            atomic_write(path, Path(src).read_bytes())
        else:
            os.replace(tmp, path)
        self.record(rel, entry)

    def forget(self, prefix: str) -> None:
        """Drop the records of the files whose names start with ``prefix`` (work files)."""
        for k in [k for k in self.manifest["files"] if k.startswith(prefix)]:
            del self.manifest["files"][k]

    def write_table(self, rel: str, df: pd.DataFrame) -> str:
        return self.write(rel, csv_bytes(df))

    def commit(self, status: str = "partial", **meta: Any) -> None:
        """Record progress.  A ``partial`` commit rewrites the manifest at most every
        :data:`MANIFEST_INTERVAL_S`, and no more than :data:`MANIFEST_SHARE` of the time (the
        journal has every file meanwhile), so that a dataset of 10^6 files does not rewrite a 100 MB
        manifest (5 CPU s) per task, nor every 10 s; any other status writes it now."""
        self.manifest["status"] = status
        self.manifest["meta"].update(meta)
        now = time.monotonic()
        wait = max(MANIFEST_INTERVAL_S, self._manifest_cost_s / MANIFEST_SHARE)
        if status == "partial" and self._last_manifest is not None and now - self._last_manifest < wait:
            return
        self.manifest["files"] = dict(sorted(self.manifest["files"].items()))
        atomic_write(self.root / MANIFEST, json.dumps(self.manifest, indent=1, sort_keys=True) + "\n")
        self._last_manifest, self._manifest_cost_s = now, time.monotonic() - now
        if self._journal_fd is not None:      # all in the manifest now (a kill before this: replayed twice, harmless)
            os.ftruncate(self._journal_fd, 0)
        if status == "complete":
            self.close()

    def close(self) -> None:
        """Stop journalling (the manifest is the record) and release the dataset's lock."""
        if self._journal_fd is not None:
            os.close(self._journal_fd)
            self._journal_fd = None
            try:
                os.unlink(self._state / JOURNAL)
            except FileNotFoundError:
                pass
        fd = _held_locks.pop(os.path.realpath(self._state), None)
        if fd is not None:
            remote = isinstance(self.root, StorePath)
            if remote:
                (self.root / LOCK).unlink(missing_ok=True)      # the lease, while the lock is held
            try:
                os.unlink(self._state / LOCK)
            except FileNotFoundError:
                pass
            os.close(fd)
            if remote:
                try:
                    self._state.rmdir()       # this machine keeps nothing of a finished dataset
                except OSError:
                    pass
