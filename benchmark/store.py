"""A dataset's store: where its files live, reached through fsspec (a local or shared path, or
``s3://``, ``gs://``, ``az://``, ``memory://`` where the filesystem package is installed).

Every write is atomic: on a file system a temporary name, fsynced, then renamed into place
(:func:`benchmark.dataset.atomic_write`); on an object store one put of the whole object, which
readers see whole or not at all.  A worker that writes a task's files into the store returns only
their names, sizes and hashes (:func:`put_files`); the client records them in the journal and the
manifest, which stay the one record of what is finished.
"""
from __future__ import annotations

import hashlib
import os
from functools import lru_cache
from typing import Mapping

from .errors import DatasetError, UsageError


class Store:
    """A dataset's folder in a filesystem; files named by their dataset-relative path."""

    def __init__(self, url: str | os.PathLike):
        import fsspec
        from fsspec.implementations.local import LocalFileSystem

        self.url = str(url)
        try:
            self.fs, self.root = fsspec.core.url_to_fs(self.url)
        except (ImportError, ValueError) as exc:
            raise UsageError(f"{self.url}: no filesystem for this store ({exc})") from None
        self.local = isinstance(self.fs, LocalFileSystem)
        self.root = self.root.rstrip("/")

    def path(self, rel: str) -> str:
        return f"{self.root}/{rel}"

    def put(self, rel: str, data: bytes) -> dict:
        """Write ``rel`` atomically; its manifest entry (sha256, bytes)."""
        if self.local:
            from .dataset import atomic_write
            atomic_write(self.path(rel), data)
        else:
            self.fs.pipe_file(self.path(rel), data)      # one put: whole or absent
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
