"""Executors: the same bytes whichever ran it; Dask retries; per-worker Dr.Jit threads."""
import json

import pytest

from benchmark.cli import main
from benchmark.executor import IN_FLIGHT_PER_WORKER, run_tasks

pytest.importorskip("distributed")

TINY = ["--scale", "0.25", "--spp", "4"]     # ci-small: 4 poses, 8 frames


def test_local_pool_and_dask_give_identical_datasets(tmp_path):
    runs = {"local": [], "pool2": ["--workers", "2"], "dask2": ["--executor", "dask", "--workers", "2"]}
    manifests = {}
    for name, extra in runs.items():
        out = tmp_path / name
        assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(out), *TINY, *extra]) == 0
        manifests[name] = (out / "manifest.json").read_bytes()
    assert manifests["pool2"] == manifests["local"]
    assert manifests["dask2"] == manifests["local"]
    files = json.loads(manifests["local"])["files"]
    assert sum(k.startswith("images/") for k in files) == 8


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
    from benchmark import executor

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

    from benchmark import pipeline
    from benchmark.scene import scene_from_dict, load_scene

    d = load_scene("scenes/ci-small.yaml").to_dict()
    d["render"].update(scale=0.25, spp=4)
    scene = scene_from_dict(d)
    frames = pipeline.plan(scene)[:1]
    before = dr.thread_count()
    try:
        monkeypatch.setenv("OCCBENCH_DRJIT_THREADS", "1")
        files = pipeline.render_pose_frames(scene, frames[0].pose, frames)
        from benchmark.centroid_noise import part_name
        assert dr.thread_count() == 1 and list(files) == [frames[0].image, part_name(frames[0].pose.pose_id)]
        monkeypatch.setenv("OCCBENCH_DRJIT_THREADS", "zero")
        with pytest.raises(ValueError, match="OCCBENCH_DRJIT_THREADS"):
            pipeline.render_pose_frames(scene, frames[0].pose, frames)
    finally:
        dr.set_thread_count(before)
