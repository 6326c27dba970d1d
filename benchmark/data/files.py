"""Byte-level helpers for a dataset's files: their sha256, CSV bytes as every table is written,
and relative paths that cannot leave the dataset."""
from __future__ import annotations

import hashlib
import io
from pathlib import Path

import pandas as pd

from benchmark.core.exceptions import DatasetError
from benchmark.data.store import StorePath, open_bin


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: "Path | StorePath") -> str:
    h = hashlib.sha256()
    with open_bin(path) as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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
    if isinstance(root, StorePath):      # no links in an object store: the names are the keys
        return p
    real_root = root.resolve()
    try:
        p.resolve().relative_to(real_root)
    except ValueError:
        raise DatasetError(f"{what}: path {rel!r} resolves outside the dataset (a symlink?)") from None
    return p
