"""The harness records every way a solver can fail, with its reason, and the run goes on."""
from __future__ import annotations

import ctypes
import os
import time
from pathlib import Path

import numpy as np
import pytest

from benchmark.core.camera import Camera
from benchmark.core.frames import LedMap
from benchmark.solve.harness import (
    FrameResult,
    Plugin,
    log_tail,
    plugin,
    prepare,
    run_solver,
    run_solvers,
    validate)
from benchmark.core.records import Detections, Estimate, Observation

HERE = Path(__file__).resolve()


# ------------------------------------------------------------------ solvers that misbehave on cue
class Moody:
    """Behaves per frame id: 'ok', 'raise', 'nan', 'shape', 'none', 'rot', 'hang', 'spin', 'exit',
    'segv', 'giveup'."""

    name = "moody"
    description = "misbehaves on cue"
    inputs = "bearings"

    def solve(self, obs):
        what = obs.frame_id.split("-")[0]
        if what == "raise":
            raise ValueError("boom")
        if what == "nan":
            return Estimate(np.array([np.nan, 0.0, 0.0]), None, True, {})
        if what == "shape":
            return Estimate(np.zeros(2), None, True, {})
        if what == "none":
            return None
        if what == "rot":
            return Estimate(np.zeros(3), np.ones((3, 3)), True, {})
        if what == "hang":
            time.sleep(60)
        if what == "spin":
            while True:
                pass
        if what == "exit":
            os._exit(3)
        if what == "segv":
            ctypes.string_at(0)
        if what == "giveup":
            return Estimate.fail("not enough LEDs")
        return Estimate(np.array([1.0, 2.0, 0.5]), np.eye(3), True, {"reason": ""})


class Chatty:
    """Prints what it sees, then fails on cue: 'raise', 'exit'; answers otherwise."""

    name = "chatty"

    def solve(self, obs):
        print(f"chatty sees {obs.frame_id}")
        what = obs.frame_id.split("-")[0]
        if what == "raise":
            raise ValueError("boom")
        if what == "exit":
            os._exit(4)
        return Estimate(np.array([1.0, 2.0, 0.5]), None, True, {})


class Unbuildable:
    name = "unbuildable"

    def __init__(self):
        raise RuntimeError("no licence")

    def solve(self, obs):  # pragma: no cover
        raise AssertionError


def _obs(frame_id: str) -> Observation:
    cam = Camera(K=np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), dist=np.zeros(5), width=640, height=480)
    leds = LedMap(np.arange(3), np.array([[0, 0, 2.0], [1, 0, 2], [0, 1, 2]]), np.full(3, 0.02), np.zeros(3))
    return Observation(frame_id, Detections.from_points([0, 1, 2], [[300, 200], [400, 200], [300, 300]]), cam, leds)


SPEC = f"{HERE}:Moody"


def _by_id(results: list[FrameResult]) -> dict[str, FrameResult]:
    return {r.frame_id: r for r in results}


# ---------------------------------------------------------------------------------------- tests
def test_validate_accepts_a_good_estimate_and_names_bad_ones():
    assert validate(Estimate(np.zeros(3), np.eye(3), True, {}))[0]
    assert "shape (2,)" in validate(Estimate(np.zeros(2)))[1]
    assert "not finite" in validate(Estimate(np.array([0, np.inf, 0.0])))[1]
    assert "not an Estimate" in validate(42)[1]
    assert "not a rotation" in validate(Estimate(np.zeros(3), 2 * np.eye(3)))[1]
    assert "shape (2, 2)" in validate(Estimate(np.zeros(3), np.eye(2)))[1]


def test_process_isolation_records_every_failure_and_goes_on():
    ids = ["ok-1", "raise-1", "nan-1", "shape-1", "none-1", "rot-1", "giveup-1", "ok-2", "hang-1",
           "ok-3", "exit-1", "ok-4", "segv-1", "ok-5"]
    t0 = time.perf_counter()
    res = run_solver(SPEC, [_obs(i) for i in ids], timeout_s=0.5, isolation="process")
    wall = time.perf_counter() - t0
    assert [r.frame_id for r in res] == ids
    r = _by_id(res)
    for i in ("ok-1", "ok-2", "ok-3", "ok-4", "ok-5"):
        assert r[i].ok and r[i].failure == "" and np.allclose(r[i].position, [1, 2, 0.5]), (i, r[i])
        assert r[i].rotation is not None and r[i].time_ms >= 0
    expect = {"raise-1": ("exception", "ValueError: boom"), "nan-1": ("invalid", "not finite"),
              "shape-1": ("invalid", "shape (2,)"), "none-1": ("invalid", "NoneType"),
              "rot-1": ("invalid", "not a rotation"), "giveup-1": ("solver", "not enough LEDs"),
              "hang-1": ("timeout", "time limit"), "exit-1": ("crash", "exited with code 3"),
              "segv-1": ("crash", "SIGSEGV")}
    for i, (failure, text) in expect.items():
        assert not r[i].ok and r[i].failure == failure and text in r[i].reason, (i, r[i])
        assert np.all(np.isnan(r[i].position)) and r[i].rotation is None
    assert wall < 30


def test_inline_isolation_catches_exceptions_invalid_results_and_python_hangs():
    ids = ["ok-1", "raise-1", "nan-1", "shape-1", "hang-1", "spin-1", "ok-2"]
    t0 = time.perf_counter()
    res = run_solver(Moody(), [_obs(i) for i in ids], timeout_s=0.3, isolation="inline")
    assert time.perf_counter() - t0 < 5
    r = _by_id(res)
    assert r["ok-1"].ok and r["ok-2"].ok
    assert r["raise-1"].failure == "exception" and "boom" in r["raise-1"].reason
    assert r["nan-1"].failure == "invalid" and r["shape-1"].failure == "invalid"
    assert r["hang-1"].failure == "timeout" and r["spin-1"].failure == "timeout"


def test_a_solver_that_cannot_be_built_fails_every_frame_with_the_reason():
    res = run_solver(f"{HERE}:Unbuildable", [_obs("a"), _obs("b")], timeout_s=2, isolation="process")
    assert [r.failure for r in res] == ["load", "load"]
    assert all("no licence" in r.reason for r in res)


def test_auto_runs_builtins_inline_and_plugins_in_a_worker():
    from benchmark.solve.registry import make_solver

    # a built-in inline: no worker (its pid is ours); a file plug-in in a worker
    res = run_solver(make_solver("pnp_sqpnp"), [_obs("x")], timeout_s=5)
    assert res[0].solver == "pnp_sqpnp" and res[0].failure in ("", "solver")
    res = run_solver(make_solver(SPEC), [_obs("exit-1"), _obs("ok-1")], timeout_s=5)
    assert res[0].failure == "crash" and res[1].ok          # the crash did not take us down


def test_worker_overhead_per_frame_is_small():
    obs = [_obs(f"ok-{k}") for k in range(200)]
    t0 = time.perf_counter()
    res = run_solver(SPEC, obs, timeout_s=5, isolation="process")
    dt = time.perf_counter() - t0
    assert all(r.ok for r in res)
    assert dt < 10, dt          # generous for a loaded 2-core machine (typically < 0.5 s)


def test_run_solvers_gives_what_each_solver_gives_alone():
    """The built-ins spread over worker processes, frames in chunks; a plug-in in its own worker:
    the same results, in order, as one run_solver per solver."""
    from benchmark.world.geometry import led_map, poses
    from benchmark.core.frames import visible
    from benchmark.scene import load_scene
    from benchmark.solve.registry import make_solver

    scene = load_scene("paper-sim")
    cam, leds = Camera.from_spec(scene.camera, 0.25), led_map(scene)
    g = np.random.default_rng(7)
    frames = []
    for p in list(poses(scene))[:6]:
        vis = visible(cam, p, leds)
        uv = cam.project(leds.positions[vis], p.R_wc, p.C) + g.normal(0, 0.3, (int(vis.sum()), 2))
        frames.append(Observation(f"pose-{p.pose_id}", Detections.from_points(leds.ids[vis], uv), cam, leds))
    solvers = ["va_ica", "p3p_lambdatwist", SPEC, "pnp_sqpnp"]
    got = run_solvers(solvers, frames, timeout_s=10, workers=2)
    assert sum(r.ok for rs in got for r in rs) >= 3 * len(frames)      # real estimates compared
    for spec, rs in zip(solvers, got):
        alone = run_solver(spec if ":" in spec else make_solver(spec), frames, timeout_s=10)
        assert [(r.frame_id, r.solver) for r in rs] == [(r.frame_id, r.solver) for r in alone]
        for a, b in zip(rs, alone):
            assert (a.ok, a.reason, a.failure) == (b.ok, b.reason, b.failure), spec
            np.testing.assert_array_equal(a.position, b.position)


@pytest.mark.parametrize("bad", ["nope", f"{HERE}:Missing", "/no/such/file.py:X"])
def test_unknown_solvers_are_user_errors(bad):
    from benchmark.core.exceptions import SolverError
    from benchmark.solve.registry import make_solver

    with pytest.raises(SolverError):
        make_solver(bad)


def test_worker_output_goes_to_its_log_and_a_failed_frames_own_lines_to_its_reason(tmp_path):
    ids = ["ok-1", "raise-1", "exit-1", "ok-2"]
    res = _by_id(run_solver(f"{HERE}:Chatty", [_obs(i) for i in ids], timeout_s=5, log_dir=tmp_path / "logs"))
    assert res["raise-1"].reason == 'raised ValueError: boom; its last output: "chatty sees raise-1"'
    assert res["exit-1"].reason == ("the solver's process crashed: exited with code 4 (worker restarted); "
                                    'its last output: "chatty sees exit-1"')
    assert res["ok-1"].ok and res["ok-2"].ok and res["ok-2"].solver == "chatty"
    log = (tmp_path / "logs" / "chatty.log").read_text()
    assert [t for t in log.splitlines() if t.startswith("chatty")] == [f"chatty sees {i}" for i in ids]
    assert "Traceback" in log and "ValueError: boom" in log          # the whole story is in the log


def test_without_a_log_dir_the_output_still_reaches_the_reason_and_no_file_is_left(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    res = run_solver(f"{HERE}:Chatty", [_obs("raise-1")], timeout_s=5)
    assert res[0].reason.endswith('its last output: "chatty sees raise-1"'), res[0].reason
    assert list(tmp_path.iterdir()) == []


def test_log_tail_gives_the_last_lines_clean_and_short(tmp_path):
    p = tmp_path / "x.log"
    p.write_bytes(b"old\n\x1b[1;31mred\x1b[0m\n\n10%\r50%\r100%\n\x07bell\tand tab\n" + b"z" * 300 + b"\n")
    assert log_tail(p, since=4) == "100% | bell and tab | " + "z" * 159 + "…"
    assert log_tail(p, lines=10) == "old | red | 10% | 50% | 100% | bell and tab | " + "z" * 159 + "…"
    assert log_tail(p, since=p.stat().st_size) == "" and log_tail(tmp_path / "none.log") == ""


def test_a_missing_class_is_refused_at_once_and_a_plugin_is_named_by_its_name(tmp_path):
    from benchmark.core.exceptions import SolverError

    with pytest.raises(SolverError, match=r"test_harness.py:Nope: .* has no Nope"):
        prepare([f"{HERE}:Nope"])
    with pytest.raises(SolverError, match="unknown option 'z'"):          # Moody() takes none
        prepare([f"{HERE}:Moody:z=1"])
    assert plugin(SPEC) == Plugin(SPEC, "moody", "bearings")
    assert plugin(f"{HERE}:Unbuildable").name == "unbuildable"
    # a module that raises or crashes on import is the run's to record (failure 'load'), not refused
    for i, body in enumerate(["import os\nos._exit(9)\n", "raise ImportError('no torch')\n"]):
        (tmp_path / f"m{i}.py").write_text(body)
        assert plugin(f"{tmp_path}/m{i}.py:S") == Plugin(f"{tmp_path}/m{i}.py:S", "S", "")
    with pytest.raises(SolverError, match="two solvers are named 'moody'"):
        prepare([SPEC, SPEC])
