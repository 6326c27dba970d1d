"""A report folder that always holds one whole run.

:func:`replaced` checks the output path before any work, gives a staging folder beside it
(``<out>.occbench-tmp-XXXX``, same parent, so the renames are atomic) and, once the run is
written, replaces the report folder in one step: the old folder is renamed aside
(``<out>.occbench-old-XXXX``), the staging folder renamed in, the old one deleted.  On any error
the old folder stays as it was and the staging folder is removed; what a SIGKILL leaves (a staging
or an aside folder) is cleaned by the next run on the same folder.

Only a folder that is empty or holds an occbench report (its ``meta.json``) is replaced, never a
folder of the user's own (``--out ~``).  Entries named in ``keep`` (the dataset that
``occbench run`` keeps inside its report folder) are carried over from the old folder to the new
one, never deleted, also from what a killed run left.
"""
from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from benchmark.core.exceptions import UsageError

log = logging.getLogger("occbench")

MARKER = "meta.json"            # written last into every report: what makes a folder ours
STAGING, ASIDE = ".occbench-tmp-", ".occbench-old-"
_REPORT_KEYS = ("dataset_sha256", "scene")


def is_report(folder: Path) -> bool:
    """Whether ``folder`` holds occbench's own ``meta.json`` (evaluate's or score's)."""
    try:
        meta = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and all(k in meta for k in _REPORT_KEYS)


def check(out: Path, keep: Sequence[str] = ()) -> None:
    """Refuse an output path occbench may not replace: a file, or a folder of other things."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder; choose another --out")
    if out.is_dir():
        others = [e.name for e in out.iterdir() if e.name not in keep]
        if others and not is_report(out):
            raise UsageError(f"--out {out}: a folder that is not an occbench report (no {MARKER}; it "
                             f"holds {sorted(others)[0]!r}); choose an empty or new folder")


def _is_dataset(p: Path) -> bool:
    return (p / "manifest.json").is_file()


def clean_leftovers(out: Path, keep: Sequence[str] = ()) -> None:
    """Remove the staging and aside folders a killed run left beside ``out``.  An aside folder
    with no ``out`` is the previous whole run (killed mid-swap): it is put back.  A dataset found
    in one goes back into ``out`` (or stays, with a warning, where ``out`` has its own)."""
    parent = out.parent
    if not parent.is_dir():
        return
    # the asides first: one without ``out`` is put back before a staging folder's dataset goes in
    for p in sorted(parent.glob(f"{out.name}{ASIDE}*")) + sorted(parent.glob(f"{out.name}{STAGING}*")):
        if not p.is_dir() or p.is_symlink():
            continue
        if ASIDE in p.name and not out.exists():
            os.rename(p, out)
            continue
        stuck = False
        for name in keep:
            if _is_dataset(p / name):
                if (out / name).exists():
                    stuck = True
                else:
                    out.mkdir(exist_ok=True)
                    os.rename(p / name, out / name)
        if stuck:
            log.warning("%s: left by a killed run and holds a dataset; remove it by hand", p)
        else:
            shutil.rmtree(p)


def check_early(out: str | Path, keep: Sequence[str] = ()) -> None:
    """What :func:`replaced` checks first, for a caller with long work before it (a render)."""
    out = Path(out).absolute()
    clean_leftovers(out, keep)
    check(out, keep)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _stage(out: Path) -> Path:
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f"{out.name}{STAGING}", dir=parent))
        os.chmod(tmp, 0o777 & ~_umask())         # what mkdir gives; mkdtemp alone gives 0700
        return tmp
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write in {exc.filename or parent} "
                         f"({exc.strerror or exc})") from None


def _swap(out: Path, tmp: Path, keep: Sequence[str]) -> None:
    """Put ``tmp`` in place of ``out`` (its ``keep`` entries carried over); undone on an error."""
    moved: list[str] = []
    aside = None
    try:
        if out.exists():
            for name in keep:
                if (out / name).exists():
                    os.rename(out / name, tmp / name)
                    moved.append(name)
            aside = out.parent / f"{out.name}{ASIDE}{secrets.token_hex(4)}"
            os.rename(out, aside)
        os.rename(tmp, out)
    except BaseException:
        if aside is not None and aside.exists() and not out.exists():
            os.rename(aside, out)
        for name in moved:
            os.rename(tmp / name, out / name)
        raise
    if aside is not None:
        shutil.rmtree(aside, ignore_errors=True)


@contextmanager
def replaced(out: str | Path, keep: Sequence[str] = ()) -> Iterator[Path]:
    """Check ``out`` and yield a staging folder; on a clean exit it becomes ``out`` in one step,
    on an error (Ctrl-C included) it is removed and ``out`` is left as it was."""
    out = Path(out).absolute()
    check_early(out, keep)
    tmp = _stage(out)
    try:
        yield tmp
        _swap(out, tmp, keep)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
