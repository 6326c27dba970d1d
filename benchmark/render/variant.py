"""Choosing the Mitsuba variant, once per process.

Dr.Jit 1.5's LLVM backend (Mitsuba's ``llvm_ad_*`` variants) needs LLVM >= 17: with LLVM 14 or 15
the process *aborts* ("Cannot select fminimum") instead of raising, so the library must be chosen
before Mitsuba is imported.  ``DRJIT_LIBLLVM_PATH`` selects one explicitly; otherwise we look for
``libLLVM-{17..22}.so`` in the usual library folders and, when none is found, warn once and fall
back to ``scalar_rgb`` (correct, but slow).

The renderer packs three LEDs into the three channels of one RGB render (the room is grey), so a
``*_mono`` request runs on the matching ``*_rgb`` variant; every layer is monochrome either way.
"""
from __future__ import annotations

import glob
import os
import sys
import threading
import warnings

LLVM_VERSIONS = range(22, 16, -1)          # newest first
LIB_DIRS = (
    "/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
    "/usr/local/lib", "/usr/lib/llvm-{v}/lib", "/usr/local/opt/llvm/lib", "/opt/homebrew/opt/llvm/lib",
)
FALLBACK = "scalar_rgb"
NO_LLVM_MESSAGE = ("no LLVM >= 17 found: install it with `apt-get install libllvm19` or set "
                   "DRJIT_LIBLLVM_PATH; falling back to scalar_rgb (slow)")

_lock = threading.Lock()
_chosen: dict[str, str] = {}          # requested -> variant actually set
_warned = False


def find_libllvm() -> str | None:
    """Path of the newest ``libLLVM`` >= 17 shared library in the usual folders, or None."""
    ext = ".dylib" if sys.platform == "darwin" else ".so"
    for v in LLVM_VERSIONS:
        for d in dict.fromkeys(d.format(v=v) for d in LIB_DIRS):
            for name in (f"libLLVM-{v}{ext}", f"libLLVM{ext}.{v}", f"libLLVM.{v}{ext}"):
                p = os.path.join(d, name)
                if os.path.exists(p):
                    return p
            hits = sorted(glob.glob(os.path.join(d, f"libLLVM{ext}.{v}.*")))
            if hits:
                return hits[0]
    return None


def _rgb(requested: str) -> str:
    return requested.replace("_mono", "_rgb").replace("_spectral", "_rgb")


def _warn_no_llvm() -> None:
    global _warned
    if not _warned:
        _warned = True
        warnings.warn(NO_LLVM_MESSAGE, RuntimeWarning, stacklevel=3)


def setup_variant(requested: str = "llvm_ad_rgb") -> str:
    """Set (once per process) and return the Mitsuba variant that serves ``requested``.

    Imports Mitsuba (and only here, so that importing :mod:`benchmark.render` stays cheap).
    Registers the distorted-camera sensor plugin for the variant.
    """
    with _lock:
        if requested in _chosen:
            variant = _chosen[requested]
            import mitsuba as mi
            if mi.variant() != variant:
                mi.set_variant(variant)
            return variant
        want = _rgb(requested)
        if want.startswith("llvm_"):
            if not os.environ.get("DRJIT_LIBLLVM_PATH"):
                lib = find_libllvm()
                if lib is None:
                    _warn_no_llvm()
                    want = FALLBACK
                else:
                    # Read by Dr.Jit when its LLVM backend starts (at the first llvm variant).
                    os.environ["DRJIT_LIBLLVM_PATH"] = lib
        import mitsuba as mi
        try:
            mi.set_variant(want)
        except (ImportError, AttributeError, RuntimeError) as exc:   # e.g. cuda without a GPU
            lib = os.environ.get("DRJIT_LIBLLVM_PATH") or find_libllvm()
            fallback = "llvm_ad_rgb" if want.startswith("cuda_") and lib else FALLBACK
            if fallback.startswith("llvm_"):
                os.environ["DRJIT_LIBLLVM_PATH"] = lib
            warnings.warn(f"Mitsuba variant {want!r} is unavailable ({exc}); using {fallback}",
                          RuntimeWarning, stacklevel=2)
            want = fallback
            mi.set_variant(want)
        from benchmark.render import diffuser, sensor_plugin
        sensor_plugin.register()
        diffuser.register()
        _chosen[requested] = want
        return want


def any_variant() -> str:
    """The Mitsuba variant already set in this process, else :func:`setup_variant`'s default
    (for helpers such as EXR I/O that work under any variant)."""
    if "mitsuba" in sys.modules:
        import mitsuba as mi
        v = mi.variant()
        if v:
            return v
    return setup_variant()
