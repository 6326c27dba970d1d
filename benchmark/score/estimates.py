"""A solver's estimates as a table, one row per frame: the scorer's input.

Three sources give the same columns (:data:`TABLE_COLUMNS`: ``frame_id, solver, ok, reason,
x_m, y_m, z_m``, the estimated rotation as ``qw, qx, qy, qz``, NaN where none, and ``time_ms``):

* the harness's :class:`~benchmark.solve.harness.FrameResult` lists (the built-in and plug-in solvers):
  :func:`from_results`;
* :class:`~benchmark.core.records.Estimate` records made in a notebook: :func:`from_records`;
* an external solver's CSV (``occbench score``), validated strictly: :func:`read_estimates`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from benchmark.core.exceptions import DatasetError
from benchmark.core.frames import quat_from_matrix
from benchmark.data.reader import read_csv_text

#: the header of an external solver's estimates CSV, in this order
ESTIMATE_COLUMNS = ["frame_id", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz", "time_ms"]
#: the largest |coordinate| of an estimate, metres: a kilometre beyond any room is not a position
MAX_COORDINATE_M = 1e6


QUATERNION = ("qw", "qx", "qy", "qz")
TABLE_COLUMNS = ["frame_id", "solver", "ok", "reason", "x_m", "y_m", "z_m", *QUATERNION, "time_ms"]


def quaternion(rotation_wc: Any) -> dict[str, float]:
    """An estimated rotation (R_wc, or None) as the ``qw, qx, qy, qz`` columns (NaN for none)."""
    if rotation_wc is None:
        return dict.fromkeys(QUATERNION, np.nan)
    R = np.asarray(rotation_wc, dtype=float)
    if R.shape != (3, 3) or not np.isfinite(R).all():
        return dict.fromkeys(QUATERNION, np.nan)
    q = quat_from_matrix(R)
    return dict(zip(QUATERNION, (q / np.linalg.norm(q)).tolist()))


def from_results(results: Iterable[Iterable[Any]]) -> pd.DataFrame:
    """The harness's results (one list of FrameResult per solver) as one table."""
    rows = []
    for rs in results:
        for r in rs:
            rows.append({"frame_id": int(r.frame_id), "solver": r.solver, "ok": bool(r.ok),
                         "reason": r.reason or "", "x_m": r.position[0], "y_m": r.position[1],
                         "z_m": r.position[2], **quaternion(r.rotation), "time_ms": r.time_ms})
    return pd.DataFrame(rows, columns=TABLE_COLUMNS)


def from_records(solver: str, estimates: Mapping[Any, Any]) -> pd.DataFrame:
    """``{frame_id: Estimate}`` (frame ids as int or as the Observation's string) from one solver as
    a table like :func:`from_results`'s; the time is unknown (NaN)."""
    rows = []
    for fid, est in estimates.items():
        pos = np.asarray(est.position_m, dtype=float).reshape(3)
        rows.append({"frame_id": int(fid), "solver": str(solver), "ok": bool(est.ok),
                     "reason": "" if est.ok else str(est.info.get("reason", "")),
                     "x_m": pos[0], "y_m": pos[1], "z_m": pos[2],
                     **quaternion(getattr(est, "rotation_wc", None)), "time_ms": np.nan})
    return pd.DataFrame(rows, columns=TABLE_COLUMNS)


def read_estimates(path: str | Path, frame_ids: Sequence[int]) -> pd.DataFrame:
    """Validate an external solver's estimates CSV strictly, naming the row of the first problem.

    An empty position (all of x_m, y_m, z_m blank) marks a frame the solver gave up on; the
    quaternion may be blank when the solver does not estimate rotation.  A coordinate beyond
    :data:`MAX_COORDINATE_M` is refused rather than scored (no room is that big, and squaring it
    overflows), and so is a negative ``time_ms`` (a blank one is unknown).  Returns the
    :data:`ESTIMATE_COLUMNS` (blanks as NaN), one row per frame.
    """
    path = Path(path)
    raw = read_csv_text(path, str(path), missing="no such file")
    if list(raw.columns) != ESTIMATE_COLUMNS:
        raise DatasetError(f"{path}: header must be {','.join(ESTIMATE_COLUMNS)} "
                           f"(got {','.join(map(str, raw.columns))})")
    known = set(int(f) for f in frame_ids)
    seen: set[int] = set()
    out = []
    for i, r in enumerate(raw.itertuples(index=False)):
        row = i + 2
        fid = _frame_id(path, row, r.frame_id, known, seen)
        vals = {col: _number(path, row, col, getattr(r, col)) for col in ESTIMATE_COLUMNS[1:]}
        pos = [vals["x_m"], vals["y_m"], vals["z_m"]]
        for col in ("x_m", "y_m", "z_m"):
            if abs(vals[col]) > MAX_COORDINATE_M:
                raise DatasetError(f"{path}: row {row}, column {col}: {vals[col]:g} m is not a position "
                                   f"(|{col}| must be at most {MAX_COORDINATE_M:g} m)")
        if vals["time_ms"] < 0:
            raise DatasetError(f"{path}: row {row}, column time_ms: {vals['time_ms']:g} is negative")
        if any(np.isnan(pos)) and not all(np.isnan(pos)):
            raise DatasetError(f"{path}: row {row}: x_m, y_m, z_m must be all given or all empty")
        q = [vals[c] for c in ("qw", "qx", "qy", "qz")]
        if any(np.isnan(q)) and not all(np.isnan(q)):
            raise DatasetError(f"{path}: row {row}: qw, qx, qy, qz must be all given or all empty")
        if not any(np.isnan(q)) and abs(np.linalg.norm(q) - 1) > 1e-3:
            raise DatasetError(f"{path}: row {row}: the quaternion is not a unit quaternion")
        out.append({"frame_id": fid, **vals})
    missing = sorted(known - seen)
    if missing:
        raise DatasetError(f"{path}: no row for frame_id {missing[0]}" +
                           (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "") +
                           "; write a row with empty x_m,y_m,z_m for a frame without an estimate")
    return pd.DataFrame(out)


def _frame_id(path: Path, row: int, text: str, known: set[int], seen: set[int]) -> int:
    try:
        fid = int(text)
    except ValueError:
        raise DatasetError(f"{path}: row {row}: frame_id {text!r} is not an integer") from None
    if fid not in known:
        raise DatasetError(f"{path}: row {row}: frame_id {fid} is not a frame of this dataset")
    if fid in seen:
        raise DatasetError(f"{path}: row {row}: frame_id {fid} appears twice")
    seen.add(fid)
    return fid


def _number(path: Path, row: int, col: str, text: str) -> float:
    """A cell as a finite float, or NaN when blank."""
    s = text.strip()
    if s == "":
        return np.nan
    try:
        v = float(s)
    except ValueError:
        raise DatasetError(f"{path}: row {row}, column {col}: {s!r} is not a number") from None
    if not np.isfinite(v):
        raise DatasetError(f"{path}: row {row}, column {col}: {s!r} is not finite "
                           "(leave x_m,y_m,z_m empty for a frame without an estimate)")
    return v
