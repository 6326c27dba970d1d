"""Run a solver over frames, recording every failure with its reason, and never stopping the run.

``run_solver(solver, observations, timeout_s=10)`` returns one :class:`FrameResult` per frame, in
order.  A frame fails, with ``failure`` naming how, when the solver

* gives up (``ok=False``; its ``info['reason']``)                                     ``'solver'``
* raises                                                                              ``'exception'``
* returns something that is not a valid estimate: not an Estimate, a position that is not a finite
  (3,) vector, a rotation that is not a finite 3×3 rotation matrix                    ``'invalid'``
* runs past ``timeout_s``                                                             ``'timeout'``
* kills its process (``os._exit``, a segfault, the OOM killer)                         ``'crash'``
* cannot be built at all (import error, bad parameters)                              ``'load'``

Isolation (``isolation=``), chosen for throughput:

``'inline'``
    ``solve`` runs in this process.  No per-frame cost.  A Python-level overrun is interrupted by
    ``SIGALRM`` (main thread on POSIX only) and an overrun inside C code is recorded as a timeout
    once it returns; exceptions and invalid results are caught.  A hard crash or a hang in C code
    would take the run down: for trusted code only.
``'process'``
    ``solve`` runs in one long-lived worker process (forkserver start where available, else spawn)
    that receives the frames one at a time over a pipe (about 0.1 ms per frame).  The parent waits
    for each answer with a deadline; on a timeout it kills the worker, on a crash it notes the exit
    signal or code, and either way it starts a fresh worker for the next frame.  The solver is
    rebuilt in the worker from its ``make_solver`` spec or, failing that, from a pickle.
``'auto'`` (default)
    Inline for the built-ins (``benchmark.solve.registry.BUILTINS``, which are tested and seeded), a worker process
    for everything else (entry points, ``file.py:Class``, objects of unknown origin).

``run_solvers(solvers, observations)`` runs several solvers, the built-ins in parallel over forked
worker processes (one per CPU), frames in chunks; each frame's result is what ``run_solver`` gives.

Plug-ins (``file.py:Class``): ``prepare`` looks each one up in a throw-away process first, so that
a class the file does not have is refused at once (``SolverError``) and the reports can name the
plug-in by its class's ``name`` attribute, without importing it here.  A worker's stdout and
stderr go to ``log_dir/<name>.log``, never to this process's; the reason of a frame failed by
``'exception'``, ``'crash'`` or ``'load'`` ends with the last lines of that output.  Every worker
process dies with its parent (``benchmark.core.lifetime``), even one killed by SIGKILL.

Time: ``time_ms`` is the wall time of ``solve`` itself (measured where it runs, so the pipe is not
counted); a frame that timed out reports the time it was given.
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
import logging
import multiprocessing as mp
import os
import pickle
import re
import signal
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from benchmark.core.exceptions import SolverError
from benchmark.core.lifetime import die_with_parent
from benchmark.core.names import safe_name
from benchmark.core.proc import cores
from benchmark.core.records import Observation
from benchmark.solve.registry import (BUILTINS, load_solver, make_solver, run_spec, solver_options,
                                      spec_label, split_spec)

log = logging.getLogger("occbench.harness")

FAILURES = ("solver", "exception", "invalid", "timeout", "crash", "load")


class HarnessError(RuntimeError):
    """The harness itself cannot proceed (e.g. a solver that cannot be sent to a worker)."""


@dataclass(frozen=True, eq=False)
class FrameResult:
    frame_id: str
    solver: str
    ok: bool
    reason: str                       # "" when ok
    position: np.ndarray              # (3,) world, metres; NaN when not ok
    rotation: np.ndarray | None       # (3, 3) R_wc, or None
    time_ms: float
    failure: str = ""                 # "" when ok, else one of FAILURES
    info: Mapping[str, Any] = field(default_factory=dict)

    @property
    def position_m(self) -> np.ndarray:
        return self.position

    @property
    def rotation_wc(self) -> np.ndarray | None:
        return self.rotation


# ---------------------------------------------------------------------------------- validation
def _clean_info(info: Any) -> dict:
    if not isinstance(info, Mapping):
        return {}
    out = {}
    for k, v in info.items():
        try:
            pickle.dumps(v)
            out[str(k)] = v
        except Exception:
            out[str(k)] = repr(v)
    return out


def validate(est: Any) -> tuple[bool, str, np.ndarray, np.ndarray | None, dict, str]:
    """(ok, reason, position, rotation, info, failure) of whatever ``solve`` returned."""
    nan = np.full(3, np.nan)
    if not all(hasattr(est, a) for a in ("position_m", "ok")):
        return False, f"solve returned {type(est).__name__}, not an Estimate", nan, None, {}, "invalid"
    info = _clean_info(getattr(est, "info", {}))
    try:
        ok = bool(est.ok)
    except Exception:
        return False, "Estimate.ok is not a truth value", nan, None, info, "invalid"
    if not ok:
        reason = str(info.get("reason") or "the solver gave up without a reason")
        return False, reason, nan, None, info, "solver"
    try:
        pos = np.array(est.position_m, dtype=float)
    except (TypeError, ValueError):
        return False, f"position_m is not numeric ({type(est.position_m).__name__})", nan, None, info, "invalid"
    if pos.shape != (3,):
        return False, f"position_m has shape {pos.shape}, expected (3,)", nan, None, info, "invalid"
    if not np.all(np.isfinite(pos)):
        return False, f"position_m is not finite: {pos.tolist()}", nan, None, info, "invalid"
    rot = getattr(est, "rotation_wc", None)
    if rot is not None:
        try:
            rot = np.array(rot, dtype=float)
        except (TypeError, ValueError):
            return False, "rotation_wc is not numeric", nan, None, info, "invalid"
        if rot.shape != (3, 3):
            return False, f"rotation_wc has shape {rot.shape}, expected (3, 3)", nan, None, info, "invalid"
        if not np.all(np.isfinite(rot)):
            return False, "rotation_wc is not finite", nan, None, info, "invalid"
        orth = float(np.abs(rot.T @ rot - np.eye(3)).max())
        if orth > 1e-4 or np.linalg.det(rot) <= 0:
            return (False, f"rotation_wc is not a rotation matrix (max |RᵀR − I| = {orth:.2g}, "
                    f"det = {np.linalg.det(rot):.3g})", nan, None, info, "invalid")
    return True, "", pos, rot, info, ""


def _result(obs: Observation, name: str, v: tuple, dt_s: float) -> FrameResult:
    ok, reason, pos, rot, info, failure = v
    return FrameResult(str(obs.frame_id), name, ok, reason, pos, rot, dt_s * 1e3, failure, info)


def _failed(obs: Observation, name: str, failure: str, reason: str, dt_s: float) -> FrameResult:
    return FrameResult(str(obs.frame_id), name, False, reason, np.full(3, np.nan), None, dt_s * 1e3, failure, {})


def _exc_text(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    return f"{type(e).__name__}: {s[0][:300]}" if s else type(e).__name__


# -------------------------------------------------------------------------------------- inline
class _Timeout(BaseException):
    """Raised by the SIGALRM handler; a BaseException so that ``except Exception`` in a solver
    does not swallow it."""


def _solve_inline(solver: Any, obs: Observation, timeout_s: float | None) -> tuple[str, Any, float]:
    use_alarm = (timeout_s is not None and timeout_s > 0 and hasattr(signal, "setitimer")
                 and threading.current_thread() is threading.main_thread())
    armed = [True]
    old = None
    if use_alarm:
        def _on_alarm(signum, frame):
            if armed[0]:
                raise _Timeout()
        old = signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, float(timeout_s))
    t0 = time.perf_counter()
    try:
        try:
            payload = solver.solve(obs)
            kind = "done"
        finally:
            armed[0] = False          # an alarm from here on is ignored
            dt = time.perf_counter() - t0
    except _Timeout:
        kind, payload = "timeout", None
    except KeyboardInterrupt:
        raise
    except BaseException as e:        # SystemExit from a solver must not end the run
        kind, payload = "raised", _exc_text(e)
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, old)
    return kind, payload, dt


# ----------------------------------------------------------------------------- plug-in output
_ESCAPES = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x1b\][^\x07\x1b]*(?:\x07|\x1b\\)?|\x1b[@-_]")
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")
TAIL_LINES = 3                # of a plug-in's output, in the reason of a frame it failed
TAIL_WIDTH = 160              # characters a line


def log_tail(path: str | os.PathLike | None, since: int = 0, lines: int = TAIL_LINES,
             width: int = TAIL_WIDTH) -> str:
    """The last ``lines`` non-blank lines written to a log after its byte ``since``, as one line:
    terminal escapes and control characters dropped, each line cut to ``width`` characters,
    joined by `` | ``."""
    if path is None:
        return ""
    try:
        with open(path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            start = max(since, size - 64 * width)
            f.seek(start)
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return ""
    text = _ESCAPES.sub("", text).replace("\r", "\n").replace("\t", " ")
    rows = [r.strip() for r in _CONTROL.sub("", text).split("\n")]
    if start > since:
        rows = rows[1:]                   # the first row read may be the end of a longer one
    rows = [r if len(r) <= width else r[: width - 1] + "…" for r in rows if r][-lines:]
    return " | ".join(rows)


def _size(path: str) -> int:
    try:
        return os.stat(path).st_size
    except OSError:
        return 0


def _with_output(text: str, log: str | None, since: int = 0) -> str:
    tail = log_tail(log, since)
    return f'{text}; its last output: "{tail}"' if tail else text


def _redirect_output(path: str) -> None:
    """This process's stdout and stderr (the file descriptors, so C code's too) into ``path``.
    Python's streams are made anew, line-buffered: a crash loses at most the line being written,
    and a line costs one write (an unbuffered stream, as under PYTHONUNBUFFERED, costs several)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    sys.stdout, sys.stderr = (io.TextIOWrapper(open(k, "wb", closefd=False), encoding="utf-8",
                                               errors="backslashreplace", line_buffering=True)
                              for k in (1, 2))


def _flushed_note(text: str, log: str, since: int) -> str:
    """In the worker, after a failure: ``text`` with the last lines of output since byte
    ``since``, then the traceback into the log (after the lines are taken: they are the
    plug-in's own)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    note = _with_output(text, log, since)
    with contextlib.suppress(Exception):
        traceback.print_exc()
    return note


# ------------------------------------------------------------------------------------- process
def _build(blob: tuple) -> Any:
    kind = blob[0]
    if kind == "spec":
        return make_solver(blob[1], **blob[2])
    if kind == "pickle":
        return pickle.loads(blob[1])
    raise ValueError(f"unknown solver blob {kind!r}")


def _child_setup(owner: int, log: str) -> None:
    die_with_parent(owner)
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's business
    except (ValueError, OSError):
        pass
    _redirect_output(log)


def _worker_main(conn, owner: int, log: str, blob: tuple) -> None:     # runs in the worker process
    _child_setup(owner, log)
    since = _size(log)
    try:
        solver = _build(blob)
    except BaseException as e:
        conn.send(("load-error", _flushed_note(_exc_text(e), log, since)))
        return
    conn.send(("ready",))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        i, obs = msg
        since = _size(log)
        t0 = time.perf_counter()
        try:
            est = solver.solve(obs)
            dt = time.perf_counter() - t0
            reply = ("done", i, dt, validate(est))
        except BaseException as e:
            dt = time.perf_counter() - t0
            reply = ("raised", i, dt, _flushed_note(_exc_text(e), log, since))
        try:
            conn.send(reply)
        except Exception as e:
            conn.send(("raised", i, dt, f"the result could not be sent back: {_exc_text(e)}"))


def _probe_main(conn, owner: int, log: str, spec: str) -> None:        # runs in a probe process
    """Import a plug-in's module, look its class up and type its options, without building it."""
    _child_setup(owner, log)
    try:
        target, options = split_spec(spec)
        try:
            factory = load_solver(target)
        except SolverError as e:
            # raised from an error of the plug-in's own code (its import) it is the run's to
            # record; raised by itself (no such file, no such class) it is the spec's: refused
            conn.send(("unknown" if e.__cause__ is not None else "refused", str(e)))
            return
        if options:
            solver_options(factory, options, spec)          # unknown keys, bad values: refused
        name, inputs = getattr(factory, "name", None), getattr(factory, "inputs", "")
        name = name.strip() if isinstance(name, str) and name.strip() else target.rpartition(":")[2]
        conn.send(("ok", f"{name}[{options}]" if options else name, inputs if isinstance(inputs, str) else ""))
    except SolverError as e:
        conn.send(("refused", str(e)))
    except BaseException as e:
        conn.send(("unknown", _exc_text(e)))


def _mp_context():
    methods = mp.get_all_start_methods()
    if "forkserver" in methods:
        ctx = mp.get_context("forkserver")
        try:
            ctx.set_forkserver_preload(["benchmark.solve.harness", "benchmark.solve._forkserver"])
        except Exception:
            pass
        return ctx
    return mp.get_context("spawn")


@contextlib.contextmanager
def _main_without_bogus_path():
    """The worker re-imports ``__main__`` from its file; a main that has no real file (``python -``,
    some notebooks) would make every worker fail.  Hide such a path while the worker starts (the
    worker never needs ``__main__``: it rebuilds the solver from its spec or a pickle)."""
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    bogus = (main is not None and getattr(main, "__spec__", None) is None and path is not None
             and not os.path.isfile(path))
    if bogus:
        del main.__file__
    try:
        yield
    finally:
        if bogus:
            main.__file__ = path


def _start(target: Callable, log: str, *args: Any):
    """A child process running ``target(conn, owner, log, *args)``: (process, this end's conn)."""
    ctx = _mp_context()
    parent, child = ctx.Pipe(duplex=True)
    proc = ctx.Process(target=target, args=(child, os.getpid(), log, *args), daemon=True,
                       name="occbench-solver")
    with _main_without_bogus_path():
        proc.start()
    child.close()
    return proc, parent


def _exit_text(code: int | None) -> str:
    if code is None:
        return "the worker stopped answering"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


class _Worker:
    """One long-lived worker process for a plug-in, restarted after a crash or a timeout; its
    stdout and stderr go to ``log`` (a new file per run, appended to across restarts), or to a
    temporary file, removed at ``close``, when there is none."""

    def __init__(self, blob: tuple, startup_timeout_s: float, log: str | os.PathLike | None = None):
        self.blob = blob
        self.startup_timeout_s = startup_timeout_s
        self.proc = None
        self.conn = None
        self.load_error: str | None = None
        self.starts = 0
        self.since = 0                      # the log's size when the current frame was sent
        self.temporary = log is None
        if log is None:
            fd, log = tempfile.mkstemp(prefix="occbench-solver-", suffix=".log")
            os.close(fd)
        else:
            Path(log).parent.mkdir(parents=True, exist_ok=True)
            open(log, "wb").close()
        self.log = os.path.abspath(log)     # the solver may change its directory

    def alive(self) -> bool:
        return self.proc is not None and self.proc.is_alive()

    def start(self) -> None:
        self.since = _size(self.log)
        self.proc, self.conn = _start(_worker_main, self.log, self.blob)
        self.starts += 1
        if not self.conn.poll(self.startup_timeout_s):
            self.kill()
            self.load_error = f"the worker did not start within {self.startup_timeout_s:g} s"
            return
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            self.proc.join(1.0)
            code = self.proc.exitcode
            self.kill()
            self.load_error = _with_output(f"the worker died while building the solver ({_exit_text(code)})",
                                           self.log, self.since)
            return
        if msg[0] == "load-error":
            self.kill()
            self.load_error = f"the solver could not be built: {msg[1]}"

    def kill(self) -> None:
        if self.proc is not None:
            if self.proc.is_alive():
                self.proc.kill()
            self.proc.join(5.0)
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
        self.proc, self.conn = None, None

    def close(self) -> None:
        if self.alive():
            try:
                self.conn.send(None)
                self.proc.join(2.0)
            except (OSError, BrokenPipeError):
                pass
        self.kill()
        if self.temporary:
            with contextlib.suppress(OSError):
                os.unlink(self.log)

    def solve(self, i: int, obs: Observation, timeout_s: float | None) -> tuple:
        """('done', dt, validated) | ('raised', dt, text) | ('timeout',) | ('crash', text)."""
        self.since = _size(self.log)        # what the frame prints comes after
        try:
            self.conn.send((i, obs))
        except (BrokenPipeError, OSError, EOFError):
            return self._crashed(1.0)
        # the deadline allows for the pipe and a loaded machine on top of the solver's time
        wait = None if timeout_s is None else timeout_s + max(0.5, 0.25 * timeout_s)
        if not self.conn.poll(wait):
            self.kill()
            return ("timeout",)
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            return self._crashed(2.0)
        kind, j, dt, payload = msg
        if j != i:                          # cannot happen with one request in flight
            self.kill()
            return ("crash", "the worker answered for another frame")
        return (kind, dt, payload)

    def _crashed(self, wait_s: float) -> tuple:
        self.proc.join(wait_s)
        code = self.proc.exitcode
        self.kill()
        return ("crash", _exit_text(code))


def _portable(obs: Observation, wants_image: bool) -> Observation:
    """An observation the pipe can carry: an unpicklable image loader is replaced by the image
    itself (for image solvers) or dropped (for the others)."""
    if obs.load_image is None:
        return obs
    try:
        pickle.dumps(obs.load_image)
        return obs
    except Exception:
        if wants_image:
            return dataclasses.replace(obs, load_image=_Const(obs.load_image()))
        return dataclasses.replace(obs, load_image=None)


@dataclass(frozen=True)
class _Const:
    value: Any

    def __call__(self):
        return self.value


# ----------------------------------------------------------------------------------- plug-ins
@dataclass(frozen=True)
class Plugin:
    """A plug-in known by its spec, built only in its worker process (never imported here);
    ``name`` and ``inputs`` are what its class declares, as :func:`plugin` found them."""

    spec: str
    name: str
    inputs: str = ""


def plugin(spec: str, *, timeout_s: float = 120.0) -> Plugin:
    """``path/to/file.py:Class`` (or ``package.module:Class``, either with ``:key=value`` options)
    looked up in a throw-away worker process: a :class:`SolverError` when the file or module has
    no such class or the class no such option (one line, before any work, like a missing file),
    else its ``name`` (the class's ``name`` attribute where it is a string, else the class's own
    name; then ``[options]``) and ``inputs``.  A module whose import raises, crashes or hangs is
    not refused here: the run records that on every frame (failure ``'load'``)."""
    fallback = Plugin(spec, spec_label(spec))
    proc, conn = _start(_probe_main, os.devnull, spec)
    try:
        ans = conn.recv() if conn.poll(timeout_s) else ("unknown", "")
    except (EOFError, OSError):
        ans = ("unknown", "")
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join(5.0)
        conn.close()
    if ans[0] == "refused":
        raise SolverError(ans[1])
    if ans[0] != "ok":
        return fallback
    return Plugin(spec, ans[1] or fallback.name, ans[2])


def prepare(solvers: Sequence[Any], *, startup_timeout_s: float = 120.0) -> list[Any]:
    """Solvers given by name or spec, made: an instance for a built-in or an installed plug-in
    name (``benchmark.solve.registry.run_spec``), a :class:`Plugin` for a ``file.py:Class`` spec, anything else as
    it is.  :class:`SolverError` for an unknown name, a missing file or class, a bad option, or two
    solvers of one name (their results would be mixed in every table)."""
    made = [run_spec(s) if isinstance(s, str) else s for s in solvers]
    made = [plugin(s, timeout_s=startup_timeout_s) if isinstance(s, str) else s for s in made]
    seen: set[str] = set()
    for s in made:
        name = _name(s)
        if name in seen:
            raise SolverError(f"two solvers are named {name!r}: give each solver once, and plug-ins "
                              "names of their own (a class attribute `name`)")
        seen.add(name)
    return made


def _name(solver: Any) -> str:
    return str(getattr(solver, "name", None) or type(solver).__name__)


def _log_path(log_dir: str | os.PathLike | None, name: str) -> Path | None:
    if log_dir is None:
        return None


    return Path(log_dir) / f"{safe_name(name)}.log"


# ------------------------------------------------------------------------------------ the API
def _is_builtin(solver: Any) -> bool:
    target = BUILTINS.get((getattr(solver, "name", None) or "").partition("[")[0])   # va_ica[polish=false]
    if target is None:
        return False
    mod, _, cls = target.partition(":")
    return type(solver).__module__ == mod and type(solver).__name__ == cls


def _blob(solver: Any) -> tuple:
    if isinstance(solver, Plugin):
        return ("spec", solver.spec, {})
    spec = getattr(solver, "_occbench_spec", None)
    if spec is not None:
        return ("spec", spec[0], spec[1])
    try:
        data = pickle.dumps(solver)
        pickle.loads(data)
        return ("pickle", data)
    except Exception as e:
        raise HarnessError(f"solver {getattr(solver, 'name', solver)!r} cannot be sent to a worker process "
                           f"({_exc_text(e)}); make it with benchmark.solve.registry.make_solver or run it inline") from e


def run_solver(solver: Any, observations: Iterable[Observation], *, timeout_s: float | None = 10.0,
               isolation: str = "auto", startup_timeout_s: float = 120.0,
               progress: Callable[[int, int], None] | None = None,
               log_dir: str | os.PathLike | None = None) -> list[FrameResult]:
    """Run ``solver`` (an instance, a :class:`Plugin`, or a name / spec as :func:`prepare` takes)
    on every frame.

    See the module docstring for ``isolation`` and the failure kinds.  ``timeout_s=None`` means no
    per-frame limit.  ``progress(done, total)`` is called after each frame.  A worker process's
    stdout and stderr go to ``log_dir/<name>.log`` (a temporary file, removed after, without
    ``log_dir``), never to this process's.
    """
    if isolation not in ("auto", "inline", "process"):
        raise ValueError(f"isolation must be 'auto', 'inline' or 'process', not {isolation!r}")
    obs_list: Sequence[Observation] = list(observations)
    if isinstance(solver, str):
        if isolation == "inline":
            solver = make_solver(solver)
        else:
            solver = prepare([solver], startup_timeout_s=startup_timeout_s)[0]
    name = _name(solver)
    mode = isolation
    if mode == "auto":
        mode = "inline" if _is_builtin(solver) else "process"
    if mode == "inline":
        return _run_inline(solver, name, obs_list, timeout_s, progress)
    return _run_process(solver, name, obs_list, timeout_s, startup_timeout_s, progress,
                        _log_path(log_dir, name))


def _run_inline(solver, name, obs_list, timeout_s, progress) -> list[FrameResult]:
    out: list[FrameResult] = []
    for k, obs in enumerate(obs_list):
        kind, payload, dt = _solve_inline(solver, obs, timeout_s)
        out.append(_settle(obs, name, kind, payload, dt, timeout_s))
        if progress:
            progress(k + 1, len(obs_list))
    return out


def _run_process(solver, name, obs_list, timeout_s, startup_timeout_s, progress, log) -> list[FrameResult]:
    wants_image = getattr(solver, "inputs", "") == "image"
    worker = _Worker(_blob(solver), startup_timeout_s, log)
    out: list[FrameResult] = []
    try:
        for k, obs in enumerate(obs_list):
            if worker.load_error is None and not worker.alive():
                worker.start()
            if worker.load_error is not None:
                out.append(_failed(obs, name, "load", worker.load_error, 0.0))
            else:
                ans = worker.solve(k, _portable(obs, wants_image), timeout_s)
                if ans[0] == "timeout":
                    out.append(_failed(obs, name, "timeout", f"ran past the time limit of {timeout_s:g} s "
                                       "(worker killed and restarted)", timeout_s or 0.0))
                elif ans[0] == "crash":
                    out.append(_failed(obs, name, "crash", _with_output(
                        f"the solver's process crashed: {ans[1]} (worker restarted)", worker.log,
                        worker.since), 0.0))
                elif ans[0] == "raised":
                    out.append(_settle(obs, name, "raised", ans[2], ans[1], timeout_s))
                else:
                    out.append(_settle(obs, name, "validated", ans[2], ans[1], timeout_s))
            if progress:
                progress(k + 1, len(obs_list))
    finally:
        worker.close()
    return out


_pool_work: tuple = ()            # (solvers, observations, timeout_s) in a run_solvers worker


def _pool_init(solvers: Sequence[Any], obs: Sequence[Observation], timeout_s: float | None,
               owner: int) -> None:
    global _pool_work
    die_with_parent(owner)
    _pool_work = (solvers, obs, timeout_s)      # inherited through fork, never pickled


def _pool_task(i: int, start: int, stop: int) -> list[FrameResult]:
    solvers, obs, timeout_s = _pool_work
    return run_solver(solvers[i], obs[start:stop], timeout_s=timeout_s, isolation="inline")


def run_solvers(solvers: Sequence[Any], observations: Iterable[Observation], *,
                timeout_s: float | None = 10.0, workers: int | None = None,
                progress: Callable[[int, int], None] | None = None,
                log_dir: str | os.PathLike | None = None) -> list[list[FrameResult]]:
    """:func:`run_solver` (isolation ``'auto'``) for each of ``solvers`` (as :func:`prepare`
    takes them): their results, in order.

    The solvers that run inline (the built-ins) are spread over ``workers`` forked processes
    (default: the CPUs this process may use), each solver's frames in ``workers`` chunks so that
    one slow solver does not leave the other CPUs idle.  A frame's result is the same in any
    process: the built-ins hold no state across frames and draw their randomness per frame, and
    each frame's ``time_ms`` is still measured around its own ``solve``, one process per CPU.  The
    others (plug-ins, with their own worker process, its output in ``log_dir``) run here
    afterwards, one at a time, so that their times too are taken on an otherwise idle machine.
    ``progress(done, total)`` counts frames over all solvers.
    """
    obs_list = list(observations)
    made = prepare(solvers)
    pooled = [i for i, s in enumerate(made) if _is_builtin(s)]
    if workers is None:
        workers = cores()
    if (workers < 2 or len(obs_list) < 2 or "fork" not in mp.get_all_start_methods()
            or mp.current_process().daemon):          # a daemonic process may not start workers
        pooled = []
    out: list[list[FrameResult] | None] = [None] * len(made)
    total, done = len(made) * len(obs_list), 0
    if pooled:
        parts = _run_pooled(made, pooled, obs_list, timeout_s, workers,
                            (lambda d: progress(d, total)) if progress else None)
        for i in pooled:
            out[i] = parts[i]
            done += len(obs_list)
    for i, s in enumerate(made):
        if out[i] is None:
            base = done
            out[i] = run_solver(s, obs_list, timeout_s=timeout_s, log_dir=log_dir,
                                progress=(lambda d, t, b=base: progress(b + d, total)) if progress else None)
            done += len(obs_list)
    return out


def _run_pooled(made, pooled, obs_list, timeout_s, workers, progress) -> dict[int, list[FrameResult]]:
    from concurrent.futures import ProcessPoolExecutor

    n, done = len(obs_list), 0
    bounds = [(n * k // workers, n * (k + 1) // workers) for k in range(workers)]
    bounds = [b for b in bounds if b[1] > b[0]]
    parts: dict[int, list] = {i: [None] * len(bounds) for i in pooled}
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"), initializer=_pool_init,
                             initargs=(made, obs_list, timeout_s, os.getpid())) as ex:
        futures = {ex.submit(_pool_task, i, a, b): (i, k) for i in pooled for k, (a, b) in enumerate(bounds)}
        try:
            for f, (i, k) in futures.items():
                parts[i][k] = f.result()
                done += len(parts[i][k])
                if progress:
                    progress(done)
        except BaseException:
            ex.shutdown(wait=True, cancel_futures=True)
            raise
    return {i: [r for part in parts[i] for r in part] for i in pooled}


def _settle(obs, name, kind, payload, dt, timeout_s) -> FrameResult:
    if kind == "timeout" or (timeout_s is not None and timeout_s > 0 and dt > timeout_s and kind != "raised"):
        return _failed(obs, name, "timeout", f"ran past the time limit of {timeout_s:g} s ({dt:.3g} s)",
                       max(dt, timeout_s or 0.0))
    if kind == "raised":
        return _failed(obs, name, "exception", f"raised {payload}", dt)
    v = validate(payload) if kind == "done" else payload
    return _result(obs, name, v, dt)


__all__ = ["FAILURES", "FrameResult", "HarnessError", "Plugin", "log_tail", "plugin", "prepare",
           "run_solver", "run_solvers", "validate"]
