"""The sharded layout (``occbench render --shards N``): a dataset's frames in tar shards that
training pipelines stream, named by the WebDataset convention: ``shards/shard_000003.tar`` holds,
for each of its frames in frame order, ``frame_000123.png`` (or ``.jpg``) and ``frame_000123.json``
(what a solver is given besides the image: the frame's ids, its LEDs switched on and its IMU
reading).  ``frames.csv`` names a frame's image ``shards/shard_000003.tar/frame_000123.png``.

A shard's bytes are a function of its members only (fixed order, mtime, owner and mode), so any
executor gives the same shard; the manifest lists each shard with its hash, like any file.
"""
from __future__ import annotations

import io
import json
import posixpath
import tarfile
from typing import Iterable, Mapping

from benchmark.core.exceptions import DatasetError

DIR = "shards"


def shard_name(index: int) -> str:
    return f"{DIR}/shard_{index:06d}.tar"


def shard_of(pose_index: int, n_poses: int, shards: int) -> int:
    """The shard of the ``pose_index``-th of ``n_poses`` poses: contiguous runs of poses, as even
    as they divide (a pose's frames never straddle two shards)."""
    return pose_index * min(shards, n_poses) // n_poses


def is_shard(rel: str) -> bool:
    return rel.startswith(f"{DIR}/") and rel.endswith(".tar")


def split(image: str) -> tuple[str, str] | None:
    """``(shard, member)`` for a frame image inside a shard, None for a plain file."""
    head, member = posixpath.split(image)
    return (head, member) if is_shard(head) else None


def _member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = len(data), 0, 0o644    # no clock, owner or umask in the bytes
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    tar.addfile(info, io.BytesIO(data))


def pack(members: Iterable[tuple[str, bytes]]) -> bytes:
    """A tar of ``members`` (name, bytes), in the order given, with no varying header field;
    two members of one name (as :func:`index` compares them) are a bug of the caller."""
    buf, seen = io.BytesIO(), set()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for name, data in members:
            if _key(name) in seen:
                raise ValueError(f"pack: member {name!r} twice (a reader would take one of them)")
            seen.add(_key(name))
            _member(tar, name, data)
    return buf.getvalue()


def _key(name: str) -> str:
    """A member's name as extraction would write it (``./a`` and ``a`` are one file)."""
    return posixpath.normpath(name)


def frame_json(inputs: Mapping) -> bytes:
    return (json.dumps(dict(inputs), sort_keys=True) + "\n").encode()


def index(path, rel: str) -> dict[str, tuple[int, int]]:
    """``{rel/member: (offset, size)}`` of a shard's members (read from its headers, never
    extracted: a member's name is only a key)."""
    from benchmark.data.store import open_bin
    try:
        with open_bin(path) as f, tarfile.open(fileobj=f, mode="r:") as tar:
            infos = tar.getmembers()
    except (tarfile.TarError, OSError) as exc:
        raise DatasetError(f"{path}: not a readable tar shard ({exc})") from None
    seen: dict[str, str] = {}
    for m in infos:            # (every entry: a directory or link of a file's name shadows it too)
        if _key(m.name) in seen:
            raise DatasetError(f"{path}: member {m.name!r} appears twice (as {seen[_key(m.name)]!r} "
                               "before it): which one a reader takes depends on the reader")
        seen[_key(m.name)] = m.name
    return {f"{rel}/{m.name}": (m.offset_data, m.size) for m in infos if m.isfile()}
