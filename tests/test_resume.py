"""Resumable and atomic: SIGKILL at random moments, then resume, ends byte-identical to a clean run;
no partial file is ever visible under a dataset name; stale temporaries are ignored and cleaned."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from benchmark.data.writer import JOURNAL, LOCK, TMP_RE, DatasetWriter
from benchmark.core.exceptions import DatasetError
from benchmark.data.reader import open_dataset
from benchmark.scene import load_scene

ARGS = ["--scale", "0.25", "--spp", "4"]      # 4 poses, 8 frames: about 3 s, mostly start-up


def render_cmd(out):
    return [sys.executable, "-m", "benchmark.run.cli", "--quiet", "render", "scenes/ci-small.yaml",
            "--out", str(out), *ARGS]


def dataset_files(root):
    """Every file under a dataset name (not the writer's dot-prefixed own files)."""
    out = {}
    for dirpath, _, names in os.walk(root):
        for n in names:
            if not n.startswith("."):
                p = os.path.join(dirpath, n)
                out[os.path.relpath(p, root)] = open(p, "rb").read()
    return out


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    root = tmp_path_factory.mktemp("clean") / "ds"
    t0 = time.perf_counter()
    subprocess.run(render_cmd(root), check=True, capture_output=True)
    return root, time.perf_counter() - t0


@pytest.mark.slow   # 50 s (kills at many moments); the worker-written and object-store kills below stay in the default run
def test_sigkill_at_random_moments_then_resume_equals_a_clean_run(clean, tmp_path):
    ref_root, duration = clean
    ref = dataset_files(ref_root)
    root = tmp_path / "ds"
    g = np.random.default_rng(20261212)
    kills = 0
    for attempt in range(12):          # until 3 kills; a run that finishes first starts over
        p = subprocess.Popen(render_cmd(root), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(g.uniform(0.35, 0.95) * duration)
        killed = p.poll() is None
        if killed:
            p.send_signal(signal.SIGKILL)
            kills += 1
        p.wait()
        # whatever moment it died at: every file under a dataset name is whole (the clean run's
        # bytes, as rendering is deterministic); the manifest, if there, is valid JSON
        for rel, data in dataset_files(root).items():
            if rel == "manifest.json":
                json.loads(data)
            else:
                assert data == ref[rel], f"partial or wrong file visible after a kill: {rel}"
        if kills == 3:
            break
        if not killed:
            shutil.rmtree(root)
    assert kills == 3, "the kills all came too late to test anything; the render got faster?"
    r = subprocess.run(render_cmd(root), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (root / "manifest.json").read_bytes() == (ref_root / "manifest.json").read_bytes()
    assert dataset_files(root) == ref
    left = [n for _, _, ns in os.walk(root) for n in ns if n.startswith(".")]
    assert left == [], f"the writer's own files were left behind: {left}"
    open_dataset(root)


def test_stale_temporaries_and_a_torn_journal_are_ignored_and_cleaned(clean, tmp_path):
    """What a SIGKILL mid-write leaves: a half-written temporary, a half-appended journal line."""
    import shutil

    ref_root, _ = clean
    root = tmp_path / "ds"
    shutil.copytree(ref_root, root)
    victim = root / "images" / "frame_000003.png"
    data = victim.read_bytes()
    victim.unlink()
    stale = root / "images" / ".frame_000003.png.k1ll3d.tmp"
    stale.write_bytes(data[: len(data) // 3])
    assert TMP_RE.match(stale.name)
    m = json.loads((root / "manifest.json").read_text())
    m["status"] = "partial"
    (root / "manifest.json").write_text(json.dumps(m))
    (root / JOURNAL).write_bytes(b'{"file": "images/frame_000000.png", "sha256": "ab')
    # the reader refuses the incomplete dataset, naming the repair, and never reads temporaries
    with pytest.raises(DatasetError, match=r"incomplete.*occbench render .* --resume"):
        open_dataset(root)
    # (a subprocess, like the clean run: the same code renders both)
    r = subprocess.run([sys.executable, "-m", "benchmark.run.cli", "--quiet", "render", str(root), "--out", str(root)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert victim.read_bytes() == data
    assert not stale.exists() and not (root / JOURNAL).exists() and not (root / LOCK).exists()
    assert (root / "manifest.json").read_bytes() == (ref_root / "manifest.json").read_bytes()


def test_a_folder_with_only_a_killed_runs_temporaries_resumes(tmp_path):
    """Killed before its first manifest: the folder holds nothing but the writer's own files."""
    root = tmp_path / "ds"
    root.mkdir()
    (root / ".manifest.json.abc123.tmp").write_text('{"form')
    (root / LOCK).write_text("")
    w = DatasetWriter(root, load_scene("scenes/ci-small.yaml"))
    assert not (root / ".manifest.json.abc123.tmp").exists()
    w.close()


def test_two_writers_on_one_dataset_are_refused(tmp_path):
    root = tmp_path / "ds"
    code = ("import sys, time; from benchmark.data.writer import DatasetWriter; "
            "from benchmark.scene import load_scene; "
            f"w = DatasetWriter({str(root)!r}, load_scene('scenes/ci-small.yaml')); w.commit(); "
            "print('locked', flush=True); time.sleep(30)")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(DatasetError, match="another process is writing"):
            DatasetWriter(root, load_scene("scenes/ci-small.yaml"))
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    DatasetWriter(root, load_scene("scenes/ci-small.yaml")).close()   # the lock died with it


def _workers_of(pid):
    """The pool's worker processes of the client ``pid`` (its spawned children)."""
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            out += [int(c) for c in f.read().split()]
    return [c for c in out if b"spawn_main" in open(f"/proc/{c}/cmdline", "rb").read()]


def _wait_for_a_frame(p, root, timeout_s=60.0):
    """Until the run has written its first frame (the workers are busy rendering the next)."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s and p.poll() is None:
        if any(n.endswith(".png") and not n.startswith(".") for _, _, ns in os.walk(root) for n in ns):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="finds the pool's workers in /proc")
@pytest.mark.parametrize("victim", [pytest.param("client", marks=pytest.mark.slow),
                                    pytest.param("worker", marks=pytest.mark.slow)])   # (20 s each)
def test_sigkill_in_the_worker_written_mode_then_resume_equals_a_clean_run(clean, tmp_path, victim):
    """Workers write their frames into the dataset: a kill of the client (the journal's only
    writer) or of a worker mid-run, then a rerun, gives the clean run's bytes."""
    ref_root, _ = clean
    root = tmp_path / "ds"
    _kill_then_resume(ref_root, root, [*render_cmd(root), "--workers", "2", "--writes", "workers"], victim)
    open_dataset(root)


def _kill_then_resume(ref_root, root, cmd, victim, env=None, after_kill=None) -> None:
    """Run ``cmd`` (its files in the folder ``root``), SIGKILL the client or a pool worker once a
    frame is written, check that every file visible is whole (and ``after_kill()``), rerun: the
    clean run's bytes."""
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        assert _wait_for_a_frame(p, root), "the run finished or failed before its first frame"
        if victim == "client":
            p.send_signal(signal.SIGKILL)
        else:
            workers = _workers_of(p.pid)
            assert workers, "no pool worker found"
            os.kill(workers[0], signal.SIGKILL)
        p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode != 0, "the run finished before the kill took effect"
    ref = dataset_files(ref_root)
    for rel, data in dataset_files(root).items():     # what a worker wrote is whole
        if rel != "manifest.json":
            assert data == ref[rel], f"partial or wrong file visible after a kill: {rel}"
    if after_kill is not None:
        after_kill()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert (root / "manifest.json").read_bytes() == (ref_root / "manifest.json").read_bytes()
    assert dataset_files(root) == ref


# An object store that every process sees (the pool's workers included, unlike memory://): an
# fsspec filesystem over a local folder that is not a LocalFileSystem, so the writer takes its
# object-store path (whole-object puts, the lease, the journal in this machine's state folder);
# a put is a rename, whole or absent, as an object store's is.  Installed by an entry point.
OBJDIR_FS = """
import os, tempfile
from fsspec.spec import AbstractFileSystem
from fsspec.implementations.local import LocalFileSystem

class ObjDir(AbstractFileSystem):
    protocol = "objdir"
    def __init__(self, **kw):
        super().__init__(**kw)
        self.local = LocalFileSystem(auto_mkdir=True)
    def ls(self, path, detail=True, **kw):
        return self.local.ls(path, detail=detail)
    def info(self, path, **kw):
        return self.local.info(path)
    def _open(self, path, mode="rb", **kw):
        return self.local._open(path, mode)
    def cat_file(self, path, start=None, end=None, **kw):
        return self.local.cat_file(path, start, end)
    def pipe_file(self, path, value, **kw):
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), prefix=".put.")
        with os.fdopen(fd, "wb") as f:
            f.write(value)
        os.replace(tmp, path)
    def rm_file(self, path):
        os.remove(path)
"""


@pytest.fixture
def objdir_env(tmp_path):
    site = tmp_path / "site"
    (site / "objdir_fs-0.dist-info").mkdir(parents=True)
    (site / "objdir_fs.py").write_text(OBJDIR_FS)
    (site / "objdir_fs-0.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nName: objdir-fs\nVersion: 0\n")
    (site / "objdir_fs-0.dist-info" / "entry_points.txt").write_text("[fsspec.specs]\nobjdir = objdir_fs:ObjDir\n")
    path = os.pathsep.join(p for p in (os.getcwd(), str(site), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, "OCCBENCH_STATE_DIR": str(tmp_path / "state")}


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="finds the pool's workers in /proc")
@pytest.mark.parametrize("victim", [pytest.param("client", marks=pytest.mark.slow), "worker"])  # (20 s each)
def test_sigkill_with_workers_writing_into_an_object_store_then_resume(clean, tmp_path, objdir_env, victim):
    """The same in an object store (``--out objdir://…``): the client's journal in its state
    folder, its lease in the store taken over by the rerun, and released at the end."""
    ref_root, _ = clean
    root = tmp_path / "ds"
    cmd = [*render_cmd(f"objdir://{root}"), "--workers", "2", "--writes", "workers"]
    _kill_then_resume(ref_root, root, cmd, victim, env=objdir_env,
                      after_kill=lambda: _object_store_state(root, tmp_path / "state"))
    assert not (root / LOCK).exists() and not list((tmp_path / "state" / "stores").iterdir())


def _object_store_state(root, state):
    """After the kill: the lease in the store, the journal on this machine, none in the store."""
    assert (root / LOCK).exists() and not (root / JOURNAL).exists()
    assert [p.name for p in state.glob("stores/*/*")] in ([JOURNAL, LOCK], [LOCK, JOURNAL])
