"""Seeded random streams: every draw in occbench comes from a generator derived from the scene seed,
the item's ids and the draw's purpose, by hashing.  No global random state: same inputs, same bytes."""
from __future__ import annotations

import hashlib
from typing import Any

import numpy as np


def rng(seed: int, *keys: Any) -> np.random.Generator:
    """A generator derived from the scene seed and the item's ids, e.g. ``rng(seed, 'noise', pose, frame)``.

    Hashing (not ``seed + i``) keeps streams for different purposes and items independent.
    """
    h = hashlib.blake2b(repr((int(seed),) + tuple(keys)).encode(), digest_size=16).digest()
    return np.random.Generator(np.random.PCG64(int.from_bytes(h, "little")))


def seed_int(seed: int, *keys: Any, bits: int = 31) -> int:
    """An integer seed (for Mitsuba's sampler) from the same hash as :func:`rng`."""
    h = hashlib.blake2b(repr((int(seed),) + tuple(keys)).encode(), digest_size=8).digest()
    return int.from_bytes(h, "little") % (1 << bits)
