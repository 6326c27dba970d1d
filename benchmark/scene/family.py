"""Scene families: a scene file whose values are drawn (``uniform``, ``randint``, ``choice``) from
its seed, so that one file and ``--seed`` give many rooms."""
from __future__ import annotations

import copy
import math
from typing import Any

from benchmark.core.exceptions import SceneError
from benchmark.core.seeds import rng

RANDOM_KEYS = ("uniform", "randint", "choice")


def is_number(v: Any) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def resolve_family(data: dict, seed: int, source: str = "<scene>") -> dict:
    """A scene *family* → one scene: every ``{uniform: [low, high]}`` (numbers, or two equal-length
    lists for a vector), ``{randint: [low, high]}`` (inclusive) and ``{choice: [a, b, ...]}`` in
    the document is replaced by a value drawn from ``rng(seed, 'family', key path)``: each key its
    own stream, so the same seed gives the same room, and adding a key does not move the others.
    A chosen value may itself hold random values.  The dataset records the resolved scene."""

    def walk(node: Any, path: str) -> Any:
        if isinstance(node, dict) and len(node) == 1 and next(iter(node)) in RANDOM_KEYS:
            kind, arg = next(iter(node.items()))
            g = rng(seed, "family", path)
            where = f"{source}: {path or '(top)'}: {kind}"
            if kind == "choice":
                if not isinstance(arg, list) or not arg:
                    raise SceneError(f"{where}: needs a non-empty list of options")
                return walk(copy.deepcopy(arg[int(g.integers(len(arg)))]), path)
            if not (isinstance(arg, list) and len(arg) == 2):
                raise SceneError(f"{where}: needs [low, high]")
            lo, hi = arg
            if kind == "randint":
                if not (isinstance(lo, int) and isinstance(hi, int) and not isinstance(lo, bool)
                        and not isinstance(hi, bool) and lo <= hi):
                    raise SceneError(f"{where}: needs integers [low, high] with low <= high")
                return int(g.integers(lo, hi + 1))
            if is_number(lo) and is_number(hi) and lo <= hi:
                return float(g.uniform(lo, hi))
            if (isinstance(lo, list) and isinstance(hi, list) and len(lo) == len(hi) and lo
                    and all(is_number(a) and is_number(b) and a <= b for a, b in zip(lo, hi))):
                return [float(g.uniform(a, b)) for a, b in zip(lo, hi)]
            raise SceneError(f"{where}: needs finite numbers [low, high] (or two equal-length lists) "
                             "with low <= high")
        if isinstance(node, dict):
            return {k: walk(v, f"{path}.{k}" if path else str(k)) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v, f"{path}.{i}") for i, v in enumerate(node)]
        return node

    return walk(data, "")


