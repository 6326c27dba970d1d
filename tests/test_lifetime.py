"""Workers die with their parent: SIGKILL of ``occbench evaluate`` or ``occbench render`` leaves no
process behind, whichever pool was running (a plug-in's worker, the built-ins' pool, the detection
pool, the render pool), with the kernel's parent-death signal and with the portable fallback.

Each case starts occbench in a subprocess, waits until its workers are busy (each writes a marker
file named by its pid when its task starts, then sleeps), kills occbench with SIGKILL and waits for
every process that was below it.  A pool worker that outlived its parent used to wait forever.
"""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from benchmark.run.cli import main
from scene_edits import base

psutil = pytest.importorskip("psutil")

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--scale", "0.25", "--spp", "4", "--poses", "1"]
START_S = 240          # occbench's start, the render or detection before the workers: a loaded machine
GONE_S = 20            # measured: well under a second; generous for a loaded 2-core machine

# Run in the subprocess before occbench's main: `hold` replaces a function that a worker runs
PRELUDE = textwrap.dedent('''
    import os, sys, time
    MARK = sys.argv[1]

    def hold(*args, **kwargs):
        open(os.path.join(MARK, str(os.getpid())), "w").close()
        time.sleep(1000)
''')

CASES = {
    # the built-ins' pool (forked workers of harness.run_solvers)
    "builtin pool": '''
        import solvers.pnp
        solvers.pnp.PnpSqpnp.solve = hold
    ''',
    # the same, where PR_SET_PDEATHSIG is not available: the parent-watch thread
    "builtin pool, watch thread": '''
        import benchmark.core.lifetime, solvers.pnp
        benchmark.core.lifetime.parent_death_signal = lambda: False
        solvers.pnp.PnpSqpnp.solve = hold
    ''',
    # the report's plot pool (report.plots.draw_plots, forked workers), each worker holding a plot
    "plot pool": '''
        import benchmark.report.plots as P
        P.plot_rmse_vs_leds = P.plot_pe_cdf = P.plot_pe_map = hold
    ''',
    # detection's pool (run.observe.detect_frames), here forced on for two small frames
    "detection pool": '''
        import benchmark.run.observe as P
        P.DETECT_POOL_MIN_PX = 0
        P._detect_task = hold
        os.environ["OCCBENCH_DETECT_WORKERS"] = "2"
    ''',
}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny") / "ds"
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(root), *TINY]) == 0
    return root


def _running(p) -> bool:
    try:
        return p.status() != psutil.STATUS_ZOMBIE       # a zombie is dead, just not yet reaped
    except psutil.NoSuchProcess:
        return False


def _kill_and_check(cmd: list[str], ready, tmp_path: Path, want: int) -> None:
    """Start ``cmd``; once ``ready()`` holds, SIGKILL it: every process below it must end."""
    with open(tmp_path / "stderr.txt", "wb") as err:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
    tree = []
    try:
        t0 = time.monotonic()
        while not ready():
            assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()[-2000:]
            assert time.monotonic() - t0 < START_S, "the workers never started"
            time.sleep(0.1)
        tree = psutil.Process(proc.pid).children(recursive=True)
        assert len(tree) >= want, tree
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    t0 = time.monotonic()
    while any(_running(p) for p in tree) and time.monotonic() - t0 < GONE_S:
        time.sleep(0.05)
    left = [(p, _describe(p)) for p in tree if _running(p)]
    for p, _ in left:                          # leave nothing behind for the next test
        p.kill()
    assert not left, [d for _, d in left]


def _describe(p) -> str:
    try:
        return f"{p.pid}: {' '.join(p.cmdline())[:150]}"
    except psutil.Error:
        return str(p.pid)


def _markers(mark: Path, n: int):
    return lambda: len(list(mark.iterdir())) >= n


@pytest.mark.parametrize("case", list(CASES))
def test_sigkill_of_evaluate_leaves_no_pool_worker(tiny, tmp_path, case):
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    if cpus < 2 and (case.startswith("builtin") or case == "plot pool"):
        pytest.skip("one CPU: the built-ins and the plots run without a pool")
    mark = tmp_path / "mark"
    mark.mkdir()
    script = PRELUDE + textwrap.dedent(CASES[case]) + textwrap.dedent(f'''
        from benchmark.run.cli import main
        sys.exit(main(["--quiet", "evaluate", {str(tiny)!r}, "--out", {str(tmp_path / "r")!r},
                       "--solver", "pnp_sqpnp"]))
    ''')
    # two workers, each holding a task, except in detection (one task of two frames, one idle worker)
    busy = 1 if case == "detection pool" else 2
    _kill_and_check([sys.executable, "-c", script, str(mark)], _markers(mark, busy), tmp_path, want=2)


def test_sigkill_of_evaluate_leaves_no_plugin_worker(tiny, tmp_path):
    """A plug-in busy in ``solve``: its worker is a child of the fork server, not of occbench."""
    mark = tmp_path / "mark"
    mark.mkdir()
    plugin = tmp_path / "holds.py"
    plugin.write_text(PRELUDE.replace("MARK = sys.argv[1]", f"MARK = {str(mark)!r}") + textwrap.dedent('''
        class Holds:
            def solve(self, obs):
                hold()
    '''))
    cmd = [sys.executable, "-m", "benchmark.run.cli", "--quiet", "evaluate", str(tiny), "--out",
           str(tmp_path / "r"), "--timeout", "1000", "--solver", f"{plugin}:Holds"]
    _kill_and_check(cmd, _markers(mark, 1), tmp_path, want=2)


def test_sigkill_of_render_leaves_no_pool_worker(tmp_path):
    """The local render pool (spawned workers), killed while its workers render."""
    d = base()
    d["poses"]["x_m"]["num"] = d["poses"]["y_m"]["num"] = 4      # 16 poses: the pool stays busy
    scene = tmp_path / "scene.yaml"
    scene.write_text(yaml.safe_dump(d))
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "benchmark.run.cli", "--quiet", "render", str(scene), "--out", str(out),
           "--scale", "0.25", "--spp", "4", "--workers", "2"]
    # the first pose written: both workers are past their start, rendering the next ones
    _kill_and_check(cmd, lambda: any((out / "images").glob("*.png")), tmp_path, want=2)
