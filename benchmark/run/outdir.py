"""A report folder that always holds one whole run, written by one run at a time.

:func:`replaced` checks the output path before any work, gives a staging folder beside it
(``<out>.occbench-tmp-XXXX``, same parent, so the renames are atomic) and, once the run is
written, replaces the report folder in one step: the old folder is renamed aside
(``<out>.occbench-old-XXXX``), the staging folder renamed in, the old one deleted.  On any error
the old folder stays as it was and the staging folder is removed; what a SIGKILL leaves (a staging
or an aside folder) is cleaned by the next run on the same folder.

One run at a time: :func:`held` takes a lock (``.<out>.occbench.lock`` beside the folder, an
advisory ``flock`` that the kernel drops when the process dies) for the run's whole life, before
anything is cleaned or written, so a second run into the same folder is refused and touches
nothing, not even the first run's staging folder.

Only a folder that is empty or holds an occbench report (its ``meta.json``) is replaced, never a
folder of the user's own (``--out ~``).  Entries named in ``keep`` (the dataset that
``occbench run`` keeps inside its report folder) are carried over from the old folder to the new
one, never deleted, also from what a killed run left.

Where ``--out`` is a symbolic link, the report is written through it: the folder the link points
to is replaced (its staging folder beside it), and the link stays.  Where ``--out`` is a store URL
(``s3://bucket/report``; see :mod:`benchmark.data.store`), the report is staged locally and then
put into the store, ``meta.json`` last, and the objects of an earlier report that the new one does
not hold are deleted; a store has no lock, so two runs into one store URL are the user's to avoid.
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
from benchmark.core.locks import try_lock
from benchmark.data.store import StorePath, atomic_write, location

log = logging.getLogger("occbench")

MARKER = "meta.json"            # written last into every report: what makes a folder ours
STAGING, ASIDE = ".occbench-tmp-", ".occbench-old-"
_REPORT_KEYS = ("dataset_sha256", "scene")
_held: dict[Path, list[int]] = {}       # this process's report locks: folder -> [fd, depth]


def resolve(out: "str | Path | StorePath") -> "Path | StorePath":
    """``--out`` as a report folder: an absolute local path (a symbolic link resolved to the
    folder it points to), or a :class:`~benchmark.data.store.StorePath` for a store URL (a URL
    whose filesystem package is missing is a UsageError naming the package to install)."""
    loc = location(out)
    if isinstance(loc, StorePath):
        return loc
    loc = loc.absolute()
    return loc.resolve() if loc.is_symlink() else loc


@contextmanager
def held(out: "str | Path | StorePath") -> Iterator[None]:
    """The report folder ``out`` locked for this run: a second run (another process) is refused
    before it touches anything; the same process may re-enter (``run`` holds it over the render,
    ``replaced`` inside)."""
    out = resolve(out)
    if isinstance(out, StorePath):
        yield
        return
    if out in _held:
        _held[out][1] += 1
    else:
        lock = out.parent / f".{out.name}.occbench.lock"
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            fd = try_lock(lock, 0o666 & ~_umask())
        except OSError as exc:
            raise UsageError(f"--out {out}: cannot write in {out.parent} ({exc.strerror or exc})") from None
        if fd is None:
            raise UsageError(f"--out {out}: another occbench run is writing this report; wait for it "
                             "to finish or choose another --out")
        _held[out] = [fd, 1]
    try:
        yield
    finally:
        _held[out][1] -= 1
        if _held[out][1] == 0:
            os.close(_held.pop(out)[0])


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


def check_early(out: "str | Path | StorePath", keep: Sequence[str] = ()) -> None:
    """What :func:`replaced` checks first, for a caller with long work before it (a render): to
    be called with :func:`held`, since it cleans what a killed run left."""
    out = resolve(out)
    if isinstance(out, StorePath):
        return _check_store(out, keep)
    assert out in _held, "check_early runs with the report's lock held"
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
    _check_whole(tmp)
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


def _check_whole(tmp: Path) -> None:
    """A report is whole when its ``meta.json``, written last, is there: anything less is our
    bug, and the previous report stays."""
    if not (tmp / MARKER).is_file():
        raise RuntimeError(f"{tmp}: the report has no {MARKER}; it replaces nothing")


def _check_store(out: StorePath, keep: Sequence[str]) -> None:
    """:func:`check` for a store URL: an existing prefix must be an occbench report's."""
    if out.is_file():
        raise UsageError(f"--out {out}: exists and is not a folder; choose another --out")
    if out.is_dir():
        others = [e.name for e in out.iterdir() if e.name not in keep]
        if others and not (out / MARKER).is_file():
            raise UsageError(f"--out {out}: holds objects that are not an occbench report (no {MARKER}; "
                             f"it holds {sorted(others)[0]!r}); choose an empty or new prefix")


def _upload(tmp: Path, out: StorePath, keep: Sequence[str]) -> None:
    """Put the staged report into the store, ``meta.json`` last, then drop the objects of an
    earlier report that this one does not hold (``keep`` entries stay)."""
    _check_whole(tmp)
    files = sorted((p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file()),
                   key=lambda rel: rel == MARKER)
    for rel in files:
        atomic_write(out / rel, (tmp / rel).read_bytes())
    fs, root = out.fs, out.path.rstrip("/")
    for key in fs.find(root) if fs.exists(root) else []:
        rel = key[len(root):].lstrip("/") if key.startswith(root) else key
        if rel not in files and rel.split("/", 1)[0] not in keep:
            fs.rm_file(key)


@contextmanager
def replaced(out: "str | Path | StorePath", keep: Sequence[str] = ()) -> Iterator[Path]:
    """Lock and check ``out`` and yield a staging folder; on a clean exit it becomes ``out`` in one
    step, on an error (Ctrl-C included) it is removed and ``out`` is left as it was."""
    out = resolve(out)
    with held(out):
        check_early(out, keep)
        if isinstance(out, StorePath):
            with tempfile.TemporaryDirectory(prefix="occbench-report-") as tmp:
                yield Path(tmp)
                _upload(Path(tmp), out, keep)
            return
        tmp = _stage(out)
        try:
            yield tmp
            _swap(out, tmp, keep)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
