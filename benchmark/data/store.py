"""A dataset's store: where its files live, reached through fsspec (a local or shared path, or
``s3://``, ``gs://``, ``az://``, ``memory://`` where the filesystem package is installed).

Every write is atomic: on a file system a temporary name, fsynced, then renamed into place
(:func:`benchmark.data.store.atomic_write`); on an object store one put of the whole object, which
readers see whole or not at all.  A worker that writes a task's files into the store returns only
their names, sizes and hashes (:func:`put_files`); the client records them in the journal and the
manifest, which stay the one record of what is finished.
"""
from __future__ import annotations

import hashlib
import json
import os
import posixpath
import socket
import tempfile
import time
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace
from typing import Mapping

from benchmark.core.exceptions import DatasetError, UsageError


class Store:
    """A dataset's folder in a filesystem; files named by their dataset-relative path."""

    def __init__(self, url: str | os.PathLike):
        import fsspec
        from fsspec.implementations.local import LocalFileSystem

        self.url = str(url)
        try:
            self.fs, self.root = fsspec.core.url_to_fs(self.url)
        except (ImportError, ValueError) as exc:
            raise UsageError(f"{self.url}: no filesystem for this store ({_missing(self.url, exc)})") from None
        self.local = isinstance(self.fs, LocalFileSystem)
        self.root = self.root.rstrip("/")

    def path(self, rel: str) -> str:
        return f"{self.root}/{rel}"

    def put(self, rel: str, data: bytes) -> dict:
        """Write ``rel`` atomically; its manifest entry (sha256, bytes)."""
        atomic_write(self.path(rel) if self.local else StorePath(self.fs, self.path(rel)), data)
        return entry_of(data)

    def size(self, rel: str) -> int | None:
        """``rel``'s size in bytes, or None where it is not a file of the store."""
        try:
            info = self.fs.info(self.path(rel))
        except (FileNotFoundError, OSError):
            return None
        return int(info["size"]) if info.get("type") == "file" else None

    def sha256(self, rel: str) -> str:
        h = hashlib.sha256()
        with self.fs.open(self.path(rel), "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        return h.hexdigest()

    def holds(self, rel: str, entry: Mapping) -> bool:
        """Whether ``rel`` is in the store whole, as ``entry`` (a manifest's) records it."""
        try:
            return self.size(rel) == int(entry["bytes"]) and self.sha256(rel) == str(entry["sha256"])
        except (KeyError, TypeError, ValueError, OSError):
            return False

    def read(self, rel: str) -> bytes:
        try:
            return self.fs.cat_file(self.path(rel))
        except (FileNotFoundError, OSError) as exc:
            raise DatasetError(f"{self.url}/{rel}: cannot read ({exc})") from None


def _missing(url: str, exc: Exception) -> str:
    """What to install for ``url``'s protocol (fsspec knows the package of each it names)."""
    from fsspec.registry import known_implementations
    proto = url.split("://", 1)[0]
    known = known_implementations.get(proto)
    if known is None:
        return f"fsspec knows no protocol {proto!r}"
    return f"{known.get('err') or exc}: pip install {known['class'].split('.')[0]}"


def is_url(loc) -> bool:
    """Whether ``loc`` names a store by URL (``memory://``, ``s3://``, ``file://``...), not a path."""
    return isinstance(loc, StorePath) or "://" in str(loc)


def location(loc) -> "Path | StorePath":
    """A dataset's folder as the dataset code reads and writes it: a :class:`~pathlib.Path` on a
    local file system (a plain path as given, or a ``file://`` URL's), else a :class:`StorePath`."""
    if isinstance(loc, StorePath):
        return loc
    if isinstance(loc, Path) or not is_url(loc):
        return Path(loc)
    store = Store(loc)
    return Path(store.root) if store.local else StorePath(store.fs, store.root)


class StorePath:
    """A file or folder in a store that is not a local file system, with the part of
    :class:`~pathlib.Path` that the dataset code uses; ``str()`` is its URL."""

    def __init__(self, fs, path: str):
        self.fs, self.path = fs, path.rstrip("/")

    def __truediv__(self, rel: str) -> "StorePath":
        return StorePath(self.fs, f"{self.path}/{rel}")

    def __str__(self) -> str:
        return self.fs.unstrip_protocol(self.path)

    @property
    def name(self) -> str:
        return posixpath.basename(self.path)

    @property
    def protocol(self) -> str:
        p = self.fs.protocol
        return p if isinstance(p, str) else p[0]

    def exists(self) -> bool:
        return self.fs.exists(self.path)

    def is_file(self) -> bool:
        return self.fs.isfile(self.path)

    def is_dir(self) -> bool:
        return self.fs.isdir(self.path)

    def is_symlink(self) -> bool:
        return False

    def iterdir(self):
        return [StorePath(self.fs, p) for p in self.fs.ls(self.path, detail=False)]

    def stat(self):
        return SimpleNamespace(st_size=int(self.fs.size(self.path)))

    def open(self, mode: str = "rb"):
        return self.fs.open(self.path, mode)

    def read_bytes(self) -> bytes:
        return self.fs.cat_file(self.path)

    def read_text(self) -> str:
        return self.read_bytes().decode("utf-8")

    def write_bytes(self, data: bytes) -> None:
        self.fs.pipe_file(self.path, data)      # one put: whole or absent

    def unlink(self, missing_ok: bool = False) -> None:
        try:
            self.fs.rm_file(self.path)
        except FileNotFoundError:
            if not missing_ok:
                raise


def open_bin(loc):
    """``loc`` (a path, a URL or a :class:`StorePath`) opened for reading bytes."""
    if isinstance(loc, StorePath):
        return loc.open("rb")
    if is_url(loc):
        import fsspec
        return fsspec.open(str(loc), "rb").open()
    return open(loc, "rb")


def state_dir(root: StorePath) -> Path:
    """This machine's folder for the writer's lock and journal of a dataset in an object store
    (they need a local file system: ``flock`` and appends), keyed by its URL; under
    ``OCCBENCH_STATE_DIR``, else ``$XDG_CACHE_HOME/occbench`` (``~/.cache/occbench``)."""
    base = os.environ.get("OCCBENCH_STATE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "occbench")
    return Path(base) / "stores" / hashlib.sha256(str(root).encode()).hexdigest()[:24]


def take_lease(lease: StorePath) -> None:
    """Write the dataset's lease object: who writes it (host, pid, since).  Created exclusively
    (``mode="xb"``) where the store's fsspec filesystem can; a lease of another host is refused,
    one of this host taken over (the caller holds this host's lock: its writer is gone).  Where a
    store has no exclusive create, two clients on two hosts starting in the same instant may both
    take it: there the lease is a guard against a mistake, not a lock."""
    mine = json.dumps({"host": socket.gethostname(), "pid": os.getpid(),
                       "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}).encode()
    try:
        with lease.open("xb") as f:
            f.write(mine)
        return
    except FileExistsError:
        pass
    except (ValueError, NotImplementedError, TypeError):      # no exclusive create in this store
        pass
    try:
        held = json.loads(lease.read_text())
    except (ValueError, OSError):
        held = {}
    if isinstance(held, dict) and held.get("host") not in (None, socket.gethostname()):
        raise DatasetError(f"{lease}: held by a writer on host {held.get('host')} (pid "
                           f"{held.get('pid')}, since {held.get('since')}); wait for it, or delete "
                           "the lease if that writer is gone")
    lease.write_bytes(mine)


def entry_of(data: bytes) -> dict:
    return {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


@lru_cache(maxsize=8)
def _store(url: str) -> Store:           # one per worker process and store
    return Store(url)


def put_files(url: str, files: Mapping[str, bytes]) -> dict[str, dict]:
    """Write a task's files into the store at ``url`` (on the worker): their entries, in order."""
    store = _store(url)
    return {rel: store.put(rel, data) for rel, data in files.items()}


def run_and_put(url: str, fn, *args) -> dict[str, dict]:
    """A task run on a worker that writes its own files: ``fn(*args)``'s files put into the store
    at ``url``, and only their entries sent back."""
    return put_files(url, fn(*args))


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


_FILE_MODE = 0o666 & ~_umask()     # what open() would give; mkstemp alone gives 0600


def atomic_write(path: "str | Path | StorePath", data: bytes | str) -> None:
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one
    (in an object store: one put of the whole object)."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    if isinstance(path, StorePath):
        return path.write_bytes(raw)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), _FILE_MODE)   # readable by whoever may read the folder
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
