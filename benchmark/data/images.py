"""A frame's image, loaded when a solver asks for it: from a file or a store (:class:`ImageFile`),
or from a member of a tar shard (:class:`ShardMember`); both decode with the sensor's codec."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ImageFile:
    """``Observation.load_image`` for a frame's image file: decoded at each call, in whichever
    process makes it (a plug-in's worker process reads the file itself; nothing is decoded for the
    solvers that never ask)."""

    path: str

    def __call__(self) -> np.ndarray:
        from benchmark.data.store import is_url, open_bin
        from benchmark.sensor import decode

        if is_url(self.path):       # a file of an object store (benchmark.data.store)
            with open_bin(self.path) as f:
                return decode(f.read(), self.path)
        return decode(self.path)


@dataclass(frozen=True)
class ShardMember:
    """``Observation.load_image`` for a frame stored in a tar shard (``--shards``): the member's
    bytes at ``offset`` in the shard file, read and decoded at each call."""

    path: str
    member: str
    offset: int
    size: int

    def __str__(self) -> str:
        return f"{self.path}/{self.member}"

    def read(self) -> bytes:
        from benchmark.data.store import open_bin

        with open_bin(self.path) as f:
            f.seek(self.offset)
            return f.read(self.size)

    def __call__(self) -> np.ndarray:
        from benchmark.sensor import decode

        return decode(self.read(), str(self))
