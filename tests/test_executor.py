"""Executors: the same bytes whichever ran it; Dask retries; per-worker Dr.Jit threads."""
import json

import pytest

from benchmark.run.cli import main
from benchmark.run.executor import IN_FLIGHT_PER_WORKER, run_tasks

pytest.importorskip("distributed")

TINY = ["--scale", "0.25", "--spp", "4"]     # ci-small: 4 poses, 8 frames


@pytest.mark.slow   # 90 s on the 2-core machine (a dask cluster's three layouts); the store and resume tests run the pool
def test_local_pool_and_dask_give_identical_datasets_whoever_writes(tmp_path, monkeypatch):
    """Bytes back to the client or written by the workers: the same manifest, the same files."""
    from benchmark.data.writer import DatasetWriter

    client_wrote = []            # images this process received and wrote
    write = DatasetWriter.write
    monkeypatch.setattr(DatasetWriter, "write", lambda self, rel, data: (
        client_wrote.append(rel) if rel.startswith("images/") else None, write(self, rel, data))[1])
    runs = {"local": [], "local-workers": ["--writes", "workers"],
            "pool2": ["--workers", "2"], "pool2-client": ["--workers", "2", "--writes", "client"],
            "dask2": ["--executor", "dask", "--workers", "2"],
            "dask2-client": ["--executor", "dask", "--workers", "2", "--writes", "client"],
            "local-shards": ["--shards", "3"], "dask2-shards": ["--executor", "dask", "--workers", "2", "--shards", "3"]}
    manifests, contents = {}, {}
    for name, extra in runs.items():
        out = tmp_path / name
        client_wrote.clear()
        assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(out), *TINY, *extra]) == 0
        assert len(client_wrote) == (8 if name in ("local", "pool2-client", "dask2-client") else 0), name
        assert not any(r.startswith("shards/") for r in client_wrote) or name == "local-shards"
        manifests[name] = (out / "manifest.json").read_bytes()
        contents[name] = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for name in runs:
        ref = "local-shards" if "shards" in name else "local"
        assert manifests[name] == manifests[ref], name
        assert contents[name] == contents[ref], name
    files = json.loads(manifests["local"])["files"]
    assert sum(k.startswith("images/") for k in files) == 8
    assert set(contents["local"]) == {*files, "manifest.json"}     # nothing the manifest omits
    sharded = json.loads(manifests["local-shards"])["files"]
    assert sum(k.startswith("shards/") for k in sharded) == 3 and set(contents["local-shards"]) == {
        *sharded, "manifest.json"}


def test_auto_writes_are_the_workers_only_where_they_share_this_file_system():
    from benchmark.core.exceptions import UsageError
    from benchmark.run.rendering import worker_writes

    assert not worker_writes("auto", "local", None, None)
    assert not worker_writes("auto", "local", 1, None)
    assert worker_writes("auto", "local", 2, None)
    assert worker_writes("auto", "dask", 2, None)
    assert not worker_writes("auto", "dask", None, "tcp://h:8786")
    assert worker_writes("workers", "dask", None, "tcp://h:8786")
    assert not worker_writes("client", "local", 4, None)
    with pytest.raises(UsageError, match="--writes"):
        worker_writes("both", "local", None, None)


def test_dask_retries_failed_tasks_and_bounds_what_is_in_flight(tmp_path, monkeypatch):
    marker = tmp_path / "tried"
    marker.mkdir()

    def flaky(i):                     # a closure: cloudpickle sends it by value to the workers
        import os
        p = os.path.join(str(marker), str(i))
        if not os.path.exists(p):     # the first try of every task fails (a worker hiccup)
            open(p, "w").close()
            raise RuntimeError(f"transient failure {i}")
        return {"i": i}

    import distributed

    got, seen = {}, []
    submit = distributed.Client.submit

    def counted(self, *args, **kwargs):     # tasks in flight once this one is submitted
        seen.append(len(seen) + 1 - len(got))
        return submit(self, *args, **kwargs)

    monkeypatch.setattr(distributed.Client, "submit", counted)
    run_tasks(flaky, [(i, (i,)) for i in range(30)], lambda k, r: got.__setitem__(k, r["i"]),
              executor="dask", workers=1, progress=False, retries=1)
    assert got == {i: i for i in range(30)}
    # one worker of one thread: a window of IN_FLIGHT_PER_WORKER, filled and never exceeded
    assert len(seen) == 30 and max(seen) == IN_FLIGHT_PER_WORKER, seen


def test_local_pool_runs_every_task_through_its_window(monkeypatch):
    from benchmark.run import executor

    got, seen = {}, []

    class Counted(executor.ProcessPoolExecutor):
        def submit(self, *args, **kwargs):  # tasks in flight once this one is submitted
            seen.append(len(seen) + 1 - len(got))
            return super().submit(*args, **kwargs)

    monkeypatch.setattr(executor, "ProcessPoolExecutor", Counted)
    run_tasks(divmod, [(i, (i, 7)) for i in range(25)], lambda k, r: got.__setitem__(k, r), workers=2,
              progress=False)
    assert got == {i: divmod(i, 7) for i in range(25)}
    # 25 tasks, two workers: a window of 2 × IN_FLIGHT_PER_WORKER, filled and never exceeded
    assert len(seen) == 25 and max(seen) == 2 * IN_FLIGHT_PER_WORKER, seen


def test_render_path_honours_the_per_worker_thread_count(monkeypatch):
    import drjit as dr

    from benchmark.run import rendering
    from benchmark.run import plan
    from benchmark.scene import scene_from_dict, load_scene

    d = load_scene("scenes/ci-small.yaml").to_dict()
    d["render"].update(scale=0.25, spp=4)
    scene = scene_from_dict(d)
    frames = plan.plan(scene)[:1]
    before = dr.thread_count()
    try:
        monkeypatch.setenv("OCCBENCH_DRJIT_THREADS", "1")
        files = rendering.render_pose_frames(scene, frames[0].pose, frames)
        from benchmark.detect.noise_table import part_name
        assert dr.thread_count() == 1 and list(files) == [frames[0].image, part_name(frames[0].pose.pose_id)]
        monkeypatch.setenv("OCCBENCH_DRJIT_THREADS", "zero")
        with pytest.raises(ValueError, match="OCCBENCH_DRJIT_THREADS"):
            rendering.render_pose_frames(scene, frames[0].pose, frames)
    finally:
        dr.set_thread_count(before)
