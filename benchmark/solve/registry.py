"""The solver registry: the built-ins listed here by name, plug-ins by entry point or by file.

Three ways to name a solver (``make_solver`` accepts each):

* a built-in name (``BUILTINS`` below, explicit, in this order);
* an installed plug-in: a distribution that declares, in its ``pyproject.toml``::

      [project.entry-points."occbench.solvers"]
      my_solver = "my_package.module:MySolver"

* a file: ``path/to/file.py:ClassName`` (or an importable ``package.module:ClassName``).

Options (the command line's ``--solver``): any of the three, then ``:`` and ``key=value`` pairs
separated by commas, e.g. ``va_ica:polish=false,max_decades=400`` or
``path/to/file.py:ClassName:z=0.5``.  The last ``:`` starts the options when what follows holds an
``=`` (a class name never does).  ``NAME[key=value,...]``, the form a run reports, is accepted too.
Each key must be a keyword parameter of the solver's constructor and its value is converted to the
parameter's annotated type (or its default's): ``bool`` (``true`` / ``false``), ``int``, ``float``
(finite) or ``str``; anything else, an unknown key or a key given twice is a :class:`SolverError`
naming it.  A solver made with options reports the name ``NAME[key=value,...]``, the options as
written, in their order, less spaces (so ``va_ica:polish=false`` runs as ``va_ica[polish=false]``,
and ``polish=False`` would stay ``polish=False``); keyword parameters given to :func:`make_solver`
in Python also go to the constructor but leave the name as it is.

A solver is a class (or any callable returning an object) with ``name``, ``solve(obs) -> Estimate``
and, for listings, ``description`` (one line) and ``inputs`` (one of ``INPUTS``).
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import math
import re
import sys
import typing
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

ENTRY_POINT_GROUP = "occbench.solvers"
INPUTS = ("bearings", "bearings+imu", "fluxes", "image")

#: name -> "module:Class"; the built-ins, in the order tables list them
BUILTINS: dict[str, str] = {
    "va_ica": "solvers.view_angle:VaIca",
    "va_ica_paper": "solvers.view_angle:VaIcaPaper",
    "va_lm": "solvers.view_angle:VaLm",
    "pnp_sqpnp": "solvers.pnp:PnpSqpnp",
    "pnp_epnp": "solvers.pnp:PnpEpnp",
    "pnp_ippe": "solvers.pnp:PnpIppe",
    "pnp_iterative": "solvers.pnp:PnpIterative",
    "p3p_lambdatwist": "solvers.p3p:P3pLambdaTwist",
    "pnp_robust": "solvers.pnp_robust:PnpRobust",
    "aoa_distances": "solvers.aoa_distances:AoaDistances",
    "aoa_imu": "solvers.aoa_imu:AoaImu",
    "pnp_gravity": "solvers.pnp_gravity:PnpGravity",
    "rss_trilateration": "solvers.rss:RssTrilateration",
}


from benchmark.core.exceptions import SolverError


@dataclass(frozen=True)
class SolverInfo:
    name: str
    description: str
    inputs: str
    origin: str            # 'builtin' | 'entry point (<distribution>)' | 'file'
    target: str            # "module:Class", the entry point's value, or "path.py:Class"
    factory: Callable[..., Any] | None = None
    error: str | None = None     # set when a plug-in failed to load

    @property
    def builtin(self) -> bool:
        return self.origin == "builtin"


def _import_target(target: str) -> Any:
    mod, _, attr = target.partition(":")
    obj = importlib.import_module(mod)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def _info(name: str, factory: Any, origin: str, target: str) -> SolverInfo:
    desc = getattr(factory, "description", None) or (getattr(factory, "__doc__", None) or "").strip().split("\n")[0]
    return SolverInfo(name, str(desc), str(getattr(factory, "inputs", "bearings")), origin, target, factory)


def builtin_solvers() -> dict[str, SolverInfo]:
    return {n: _info(n, _import_target(t), "builtin", t) for n, t in BUILTINS.items()}


def entry_point_solvers() -> dict[str, SolverInfo]:
    out: dict[str, SolverInfo] = {}
    try:
        eps = metadata.entry_points(group=ENTRY_POINT_GROUP)
    except TypeError:                                   # Python < 3.10 API
        eps = metadata.entry_points().get(ENTRY_POINT_GROUP, [])   # type: ignore[attr-defined]
    for ep in eps:
        dist = getattr(getattr(ep, "dist", None), "name", "?")
        origin = f"entry point ({dist})"
        try:
            out[ep.name] = _info(ep.name, ep.load(), origin, ep.value)
        except Exception as e:                          # a broken plug-in must not hide the others
            out[ep.name] = SolverInfo(ep.name, f"(failed to load: {type(e).__name__}: {e})", "?", origin,
                                      ep.value, None, f"{type(e).__name__}: {e}")
    return out


def available_solvers() -> dict[str, SolverInfo]:
    """Built-ins first (in ``BUILTINS`` order), then installed plug-ins; a plug-in cannot shadow a
    built-in's name."""
    out = builtin_solvers()
    for name, info in entry_point_solvers().items():
        out.setdefault(name, info)
    return out


def _is_path(path: str) -> bool:
    return path.endswith(".py") or "/" in path or "\\" in path


def split_spec(spec: str) -> tuple[str, str]:
    """``(target, options)`` of a solver spec: ``va_ica:polish=false`` → ``('va_ica', 'polish=false')``
    (the rule in the module docstring); the options without spaces around keys and values, ``''``
    when there are none."""
    s = spec.strip()
    if s.endswith("]") and "[" in s:
        i = s.rindex("[")
        head, tail = s[:i].strip(), s[i + 1:-1]
        if not tail.strip():
            raise SolverError(f"{spec}: empty options in [...]")
    else:
        head, sep, tail = s.rpartition(":")
        if not (sep and "=" in tail):
            if sep and head in BUILTINS:
                raise SolverError(f"{spec}: options after {head}: are key=value pairs separated by commas")
            return s, ""
    return head.strip(), ",".join(f"{k}={v}" for k, v in option_pairs(tail, spec))


def option_pairs(options: str, spec: str) -> list[tuple[str, str]]:
    """``'a=1, b=x'`` → ``[('a', '1'), ('b', 'x')]``, refusing a pair without ``=``, a key that is not
    an identifier and a key given twice."""
    pairs: list[tuple[str, str]] = []
    for item in options.split(","):
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key.isidentifier():
            raise SolverError(f"{spec}: option {item.strip()!r} is not key=value")
        if any(k == key for k, _ in pairs):
            raise SolverError(f"{spec}: option {key} is given twice")
        pairs.append((key, value))
    return pairs


def spec_label(spec: str) -> str:
    """The name a solver known only by its spec is reported under: the class (or solver) name, then
    ``[options]`` (as :func:`split_spec` gives them)."""
    target, options = split_spec(spec)
    base = target.rpartition(":")[2] if ":" in target else target
    return f"{base}[{options}]" if options else base


_TYPES: dict[str, type] = {"bool": bool, "int": int, "float": float, "str": str}


def _param_type(p: inspect.Parameter) -> type | None:
    """bool, int, float or str from the parameter's annotation (``X | None`` allowed) or default."""
    a: Any = p.annotation
    if a is inspect.Parameter.empty:
        a = None if p.default in (inspect.Parameter.empty, None) else type(p.default)
    if isinstance(a, str):                      # postponed annotations: 'float', 'int | None'
        parts = [t.strip() for t in a.split("|") if t.strip() != "None"]
        a = _TYPES.get(parts[0]) if len(parts) == 1 else None
    else:
        args = [t for t in typing.get_args(a) if t is not type(None)]
        if len(args) == 1:
            a = args[0]
    return a if a in (bool, int, float, str) else None


def option_ranges(factory: Any) -> dict[str, tuple[float | None, float | None]]:
    """``factory``'s declared ranges: its class attribute ``OPTION_RANGES``, ``{name: (low, high)}``
    (inclusive; None for no bound).  Every numeric option of a built-in declares one."""
    return dict(getattr(factory, "OPTION_RANGES", None) or {})


def check_ranges(factory: Any, values: dict[str, Any], spec: str) -> None:
    """A :class:`SolverError` for the first option outside its declared range, before any work."""
    ranges = option_ranges(factory)
    for key, value in values.items():
        low, high = ranges.get(key, (None, None))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if (low is not None and value < low) or (high is not None and value > high):
            raise SolverError(f"{spec}: option {key}={value!r} is outside its range "
                              f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]")


def option_table(factory: Any) -> list[tuple[str, str, Any, str]]:
    """(name, type, default, range) of each option ``factory`` takes, for ``occbench solvers --options``."""
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return []
    ranges = option_ranges(factory)
    rows = []
    for n, p in sig.parameters.items():
        if p.kind not in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            continue
        typ = _param_type(p)
        low, high = ranges.get(n, (None, None))
        span = "" if n not in ranges else f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
        rows.append((n, getattr(typ, "__name__", "?"), None if p.default is p.empty else p.default, span))
    return rows


def _convert(key: str, value: str, typ: type | None, spec: str) -> Any:
    if typ is bool:
        if value.lower() not in ("true", "false"):
            raise SolverError(f"{spec}: option {key} expects a bool (true or false), got {value!r}")
        return value.lower() == "true"
    if typ is int:
        if not re.fullmatch(r"[+-]?\d+", value):
            raise SolverError(f"{spec}: option {key} expects an int, got {value!r}")
        return int(value)
    if typ is float:
        try:
            x = float(value)
        except ValueError:
            x = math.nan
        if not math.isfinite(x):
            raise SolverError(f"{spec}: option {key} expects a finite float, got {value!r}")
        return x
    if typ is str:
        return value
    raise SolverError(f"{spec}: option {key} cannot be given as text (its type is not bool, int, float or str)")


def solver_options(factory: Any, options: str, spec: str) -> dict[str, Any]:
    """The options text converted against ``factory``'s signature (the module docstring's rules)."""
    pairs = option_pairs(options, spec)
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError) as e:
        raise SolverError(f"{spec}: cannot read the constructor's parameters ({e})") from e
    named = {n: p for n, p in sig.parameters.items()
             if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    takes_any = any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in named:
            out[key] = _convert(key, value, _param_type(named[key]), spec)
        elif takes_any:
            out[key] = value
        else:
            raise SolverError(f"{spec}: unknown option {key!r} (options: {', '.join(named) or 'none'})")
    return out


def load_solver(spec: str) -> Any:
    """``path/to/file.py:ClassName`` or ``package.module:ClassName`` → the class (or factory)."""
    path, sep, attr = spec.rpartition(":")
    if not sep or not path or not attr:
        raise SolverError(f"{spec!r}: expected path/to/file.py:ClassName or package.module:ClassName")
    if _is_path(path):
        p = Path(path).expanduser().resolve()
        if not p.is_file():
            raise SolverError(f"{spec}: no such file {path}")
        modname = "occbench_plugin_" + hashlib.sha1(str(p).encode()).hexdigest()[:12]
        mod = sys.modules.get(modname)
        if mod is None:
            s = importlib.util.spec_from_file_location(modname, p)
            if s is None or s.loader is None:
                raise SolverError(f"{spec}: cannot import {path}")
            mod = importlib.util.module_from_spec(s)
            sys.modules[modname] = mod
            try:
                s.loader.exec_module(mod)
            except Exception as e:
                del sys.modules[modname]
                raise SolverError(f"{spec}: importing {path} failed: {type(e).__name__}: {e}") from e
    else:
        try:
            mod = importlib.import_module(path)
        except Exception as e:
            raise SolverError(f"{spec}: cannot import {path}: {type(e).__name__}: {e}") from e
    obj = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise SolverError(f"{spec}: {path} has no {attr}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise SolverError(f"{spec}: {attr} is not a class or factory")
    return obj


def _factory(target: str) -> tuple[Any, str]:
    """(factory, origin) of a spec without options."""
    if ":" in target:
        return load_solver(target), "file"
    if target in BUILTINS:
        return _import_target(BUILTINS[target]), "builtin"
    plugins = entry_point_solvers()
    info = plugins.get(target)
    if info is None:
        have = ", ".join(list(BUILTINS) + sorted(plugins))
        raise SolverError(f"unknown solver {target!r} (available: {have}; or give "
                          "path/to/file.py:ClassName)")
    if info.factory is None:
        raise SolverError(f"solver {target!r} failed to load: {info.error}")
    return info.factory, info.origin


def _absolute(target: str) -> str:
    """A ``path.py:Class`` target with its path made absolute (rebuildable from any directory)."""
    path, _, attr = target.rpartition(":")
    return f"{Path(path).expanduser().resolve()}:{attr}" if ":" in target and _is_path(path) else target


def make_solver(name_or_spec: str, **params: Any) -> Any:
    """A solver instance from a built-in or plug-in name, or a ``file.py:Class`` spec, each with
    options (the module docstring); ``params`` go to the constructor too.

    The instance remembers how it was made (``_occbench_spec``) so that the harness can rebuild it
    in a worker process.
    """
    target, options = split_spec(name_or_spec)
    factory, origin = _factory(target)
    opts = solver_options(factory, options, name_or_spec) if options else {}
    both = sorted(set(opts) & set(params))
    if both:
        raise SolverError(f"{name_or_spec}: option {both[0]} is given twice (in the spec and as a parameter)")
    check_ranges(factory, {**opts, **params}, name_or_spec)
    try:
        solver = factory(**opts, **params)
    except TypeError as e:
        raise SolverError(f"{name_or_spec}: bad parameters {sorted({**opts, **params})}: {e}") from e
    if not callable(getattr(solver, "solve", None)):
        raise SolverError(f"{name_or_spec}: the object has no solve(obs) method")
    name = getattr(solver, "name", None)
    if not isinstance(name, str):
        name = target.rpartition(":")[2] if ":" in target else target
    if options:
        name = f"{name}[{options}]"
    try:
        solver.name = name
    except Exception:
        pass
    spec = _absolute(target) + (f":{options}" if options else "")
    try:
        solver._occbench_spec = (spec, dict(params), origin)
    except Exception:
        pass
    return solver


def run_spec(spec: str) -> Any:
    """What a run hands the harness for one ``--solver``, checked before any work.

    A built-in or an installed plug-in is made here (its options checked against its constructor);
    a plug-in by path (``path/to/file.py:Class`` or ``package.module:Class``) is never imported here
    (the harness builds it in a worker process, so that its import may raise, hang or crash and the
    run records it): a missing file is refused at once, the path made absolute, the options'
    syntax checked (their types when the worker builds it), and the spec string returned.
    """
    target, options = split_spec(spec)
    if ":" not in target:
        return make_solver(spec)
    path, _, attr = target.rpartition(":")
    if not path or not attr:
        raise SolverError(f"{spec!r}: expected path/to/file.py:ClassName or package.module:ClassName")
    if _is_path(path) and not Path(path).expanduser().is_file():
        raise SolverError(f"{spec}: no such file {path}")
    return _absolute(target) + (f":{options}" if options else "")


__all__ = ["BUILTINS", "ENTRY_POINT_GROUP", "INPUTS", "SolverError", "SolverInfo", "available_solvers",
           "builtin_solvers", "entry_point_solvers", "load_solver", "make_solver", "option_pairs", "run_spec",
           "solver_options", "spec_label", "split_spec"]
