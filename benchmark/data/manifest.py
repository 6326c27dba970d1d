"""What a dataset's manifest records of its maker: the format, the package version, and the
producer (a sha256 of the code that makes the files, the libraries' versions, the noise chain)."""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Sequence

FORMAT = "occbench/dataset-v1"

# The modules whose code decides a dataset's bytes (the evaluator, the report and the solvers do
# not): a change to any of them makes a dataset's frames the work of another renderer.
#: the code that makes a dataset's files (paths under benchmark/: a package, or a module without .py)
PRODUCER_MODULES = ("core", "scene", "world", "render", "sensor", "data", "run/plan", "run/rendering")
PRODUCER_LIBRARIES = ("mitsuba", "drjit", "numpy", "opencv-python-headless", "isal")
MANIFEST = "manifest.json"


def package_version() -> str:
    try:
        from importlib.metadata import version
        return version("occbench")
    except Exception:  # noqa: BLE001 - running from a source tree that is not installed
        return "0+unknown"


_producer: dict | None = None


def producer() -> dict:
    """What makes a dataset's files: a sha256 of the source of :data:`PRODUCER_MODULES`, the
    versions of :data:`PRODUCER_LIBRARIES` and the noise chain in use (the fused kernel and the
    numpy chain draw different, equally valid noise).  Recorded in the manifest; a dataset is
    resumed only by the producer that began it, so that no dataset mixes frames of two."""
    global _producer
    if _producer is None:
        from importlib.metadata import PackageNotFoundError, version

        from benchmark.sensor import kernel as sensor_kernel
        libs = {}
        for lib in PRODUCER_LIBRARIES:
            try:
                libs[lib] = version(lib)
            except PackageNotFoundError:
                libs[lib] = None
        _producer = {"occbench": package_version(), "code_sha256": code_sha256(PRODUCER_MODULES), "libraries": libs,
                     "noise": "drjit-llvm" if sensor_kernel.available() else "numpy"}
    return dict(_producer)


def code_sha256(modules: Sequence[str]) -> str:
    """A sha256 of the source of ``modules`` (of :mod:`benchmark`; a package: all its files)."""
    here = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for name in modules:
        q = here / name
        for f in sorted(q.rglob("*.py")) if q.is_dir() else [q.with_suffix(".py")]:
            h.update(f.relative_to(here).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def producer_change(old: Any, new: dict) -> str:
    """How producer ``old`` (a manifest's) differs from ``new``, in a few words; '' if it does not."""
    if not isinstance(old, dict):
        return "its manifest records none"
    diffs = []
    if old.get("code_sha256") != new["code_sha256"]:
        diffs.append(f"occbench code {str(old.get('code_sha256'))[:8]} -> {new['code_sha256'][:8]}")
    o_libs = old.get("libraries") if isinstance(old.get("libraries"), dict) else {}
    diffs += [f"{k} {o_libs.get(k)} -> {v}" for k, v in new["libraries"].items() if o_libs.get(k) != v]
    if old.get("noise") != new["noise"]:
        diffs.append(f"noise {old.get('noise')} -> {new['noise']}")
    return ", ".join(diffs)
