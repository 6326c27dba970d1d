"""``occbench render``: a scene's poses rendered into radiance layers, composed into frames by the
sensor, and written into the dataset (locally, by a process pool or by Dask workers; resumable)."""
from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from benchmark.core.exceptions import UsageError
from benchmark.core.frames import Pose
from benchmark.core.proc import apply_drjit_threads, cores, tune_malloc
from benchmark.core.seeds import rng
from benchmark.data.shards import frame_json, pack, split
from benchmark.data.store import StorePath, location, run_and_put
from benchmark.data.writer import DatasetWriter
from benchmark.run.executor import check_scheduler, run_tasks
from benchmark.run.plan import (FramePlan, camera_json, frame_inputs, plan, scene_camera, sparse_poses,
                                truth_tables)
from benchmark.scene import Scene
from benchmark.sensor import Sensor, compose, encode

log = logging.getLogger("occbench")


class StageTimes:
    """Thread-seconds spent in this process per stage of the render path outside Mitsuba:
    composition, sensor noise, encoding, writing (what ``python -m benchmarks render`` prints).
    Frames of a pose add to it from several threads and the writer from its own: thread-safe."""

    STAGES = ("compose_s", "noise_s", "encode_s", "centroid_noise_s", "write_s")

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._s = dict.fromkeys(self.STAGES, 0.0)

    def add(self, **seconds: float) -> None:
        with self._lock:
            for k, v in seconds.items():
                self._s[k] += v

    def read(self, reset: bool = False) -> dict[str, float]:
        """The totals so far; ``reset`` zeroes them in the same step."""
        with self._lock:
            out = dict(self._s)
            if reset:
                self._s = dict.fromkeys(self.STAGES, 0.0)
        return out


#: this process's render-path stage times (the render path is their one writer)
render_times = StageTimes()


def _finite(layers, pose: Pose, stage: str):
    """``layers``, or a RuntimeError (a bug of ours: exit 1) naming the pose, the stage and the
    layers with non-finite radiance: no image is ever made of them."""
    bad = layers.nonfinite()
    if bad:
        which = ", ".join(f"{k} ({n} values)" for k, n in list(bad.items())[:4])
        raise RuntimeError(f"pose {pose.pose_id} (C = {np.round(pose.C, 4).tolist()}): non-finite radiance "
                           f"after the {stage} stage in {which}")
    return layers


def render_pose_frames(scene: Scene, pose: Pose, frames: Sequence[FramePlan],
                       keep_layers: bool = False, measure: bool = True) -> dict[str, bytes]:
    """One task: render a pose's layers, compose and expose each of its frames, and measure
    their blobs' centroid noise (:mod:`.centroid_noise`). Returns files."""
    from benchmark.detect import noise_table as centroid_noise
    from benchmark.render import exr_bytes, render_pose, setup_variant
    from benchmark.render.optics import apply_to_layers

    setup_variant(scene.render.variant)
    apply_drjit_threads()        # this worker's share of the cores (OCCBENCH_DRJIT_THREADS)
    tune_malloc()
    cam = scene_camera(scene)
    layers = _finite(render_pose(scene, cam, pose), pose, "render")
    layers = _finite(apply_to_layers(layers, scene.camera.optics, scene.render.scale), pose, "optics")
    sensor = Sensor.from_spec(scene.camera, scene.render.scale)
    sensor.electron_map, sensor.dsnu_map                 # the fixed maps, once, before the threads

    def frame(fr: FramePlan) -> tuple[bytes, list[dict]]:
        # A frame's randomness is its own generator (seeded by its id): threads keep the bytes.
        g = rng(scene.seed, "frame", fr.frame_id)
        t0 = time.perf_counter()
        radiance = compose(layers, list(fr.active), scene, fr.frame_id, g)
        t1 = time.perf_counter()
        dn = sensor.capture(radiance, g)
        t2 = time.perf_counter()
        data = encode(dn, scene.camera.sensor)
        t3 = time.perf_counter()
        noise = centroid_noise.measure_frame(scene, sensor, fr, radiance, dn, data,
                                              pose_frames=frames) if measure else []
        render_times.add(compose_s=t1 - t0, noise_s=t2 - t1, encode_s=t3 - t2,
                         centroid_noise_s=time.perf_counter() - t3)
        return data, noise

    # numpy, cv2, the noise kernel (Dr.Jit) and the PNG deflate (ISA-L) release the GIL: the
    # frames of a pose run in threads
    n = max(1, min(len(frames), cores()))
    if n == 1:
        done = [frame(fr) for fr in frames]
    else:
        with ThreadPoolExecutor(n) as pool:
            done = list(pool.map(frame, frames))
    out = {fr.image: data for fr, (data, _) in zip(frames, done)}
    if measure:
        out.update(centroid_noise.pose_part(pose.pose_id, [r for _, rows in done for r in rows]))
    if keep_layers:
        base = f"layers/pose_{pose.pose_id:04d}"
        out[f"{base}/ambient.exr"] = exr_bytes(layers.ambient)
        for k, layer in sorted(layers.lamps.items()):      # flickering lamps (room.ambient.k)
            out[f"{base}/lamp_{k}.exr"] = exr_bytes(layer)
        for i, layer in sorted(layers.leds.items()):
            out[f"{base}/led_{i:02d}.exr"] = exr_bytes(layer)
    return out


def render_poses(scene: Scene, poses: Sequence[Sequence[FramePlan]], keep_layers: bool = False,
                 shard: str | None = None) -> dict[str, bytes]:
    """One task: each pose's files (:func:`render_pose_frames`, the frames of one pose each);
    with ``shard``, their frames (and each frame's solver inputs) packed into that tar shard."""
    files: dict[str, bytes] = {}
    for frames in poses:
        files.update(render_pose_frames(scene, frames[0].pose, frames, keep_layers))
    if shard is None:
        return files
    members = []
    for fr in sorted((fr for frames in poses for fr in frames), key=lambda fr: fr.frame_id):
        name = split(fr.image)[1]
        members += [(name, files.pop(fr.image)),
                    (f"{name.rsplit('.', 1)[0]}.json", frame_json(frame_inputs(scene, fr)))]
    return {shard: pack(members), **files}


def _units(frames: Sequence[FramePlan], max_poses: int | None) -> dict[Any, list[list[FramePlan]]]:
    """The tasks: ``{pose_id: [its frames]}``, or in the sharded layout ``{shard: [each of its
    poses' frames]}``; with ``max_poses``, those of the first poses (whole shards)."""
    by_pose: dict[int, list[FramePlan]] = {}
    for fr in frames:
        by_pose.setdefault(fr.pose.pose_id, []).append(fr)
    kept = set(sorted(by_pose)[: max_poses] if max_poses else by_pose)
    units: dict[Any, list[list[FramePlan]]] = {}
    for pid in sorted(by_pose):
        sh = split(by_pose[pid][0].image)
        key = sh[0] if sh else pid
        if key in units or pid in kept:
            units.setdefault(key, []).append(by_pose[pid])
    return units


def _check_layout(writer: DatasetWriter, shards: int | None) -> None:
    """A dataset keeps the layout it began with (its manifest's ``meta.shards``)."""
    had = writer.manifest["meta"].get("shards")
    if writer.manifest["files"] and had != shards:
        was = f"--shards {had}" if had else "the plain layout (no --shards)"
        raise UsageError(f"{writer.root}: was rendered in {was}; give the same, or another --out")


def render_dataset(scene: Scene, out: str | Path, *, resume: bool = True, keep_layers: bool = False,
                   progress: bool = True, executor: str = "local", workers: int | None = None,
                   scheduler: str | None = None, max_poses: int | None = None,
                   writes: str = "auto", shards: int | None = None) -> Path:
    """Render ``scene`` into the dataset folder ``out``; a rerun does only what is missing (a
    dataset made before ``truth/centroid_noise.csv`` existed gets it: its poses are rendered
    again for their radiance, their image files kept).  ``writes``: who writes the frames into
    ``out`` (:func:`worker_writes`); ``shards``: the frames in that many tar shards
    (:mod:`benchmark.data.shards`) instead of ``images/``.  ``out``: a folder, or a store's URL
    (:mod:`benchmark.data.store`)."""
    from benchmark.detect.noise_table import NoiseTable

    out = location(out)
    by_worker = worker_writes(writes, executor, workers, scheduler, out)   # a bad value refused first
    frames = plan(scene, shards)
    sparse = sparse_poses(scene, frames)
    if sparse:
        poses_txt = ", ".join(f"pose {p} ({n} of {k} LEDs)" for p, k, n in sparse[:12])
        log.warning("%d frame(s) capture fewer than 3 LEDs: %s%s", len(sparse), poses_txt,
                    " …" if len(sparse) > 12 else "")
    if executor == "dask" and scheduler:
        check_scheduler(scheduler)        # before the writer makes the dataset folder
    writer = DatasetWriter(out, scene, resume=resume)
    _check_layout(writer, shards)
    units = _units(frames, max_poses)
    by_pose = {fs[0].pose.pose_id: fs for u in units.values() for fs in u}
    noise = NoiseTable(writer, by_pose)

    def expected(key) -> list[str]:
        names = [key] if shards else [fr.image for fr in units[key][0]]
        names += [n for fs in units[key] for n in noise.pending(fs[0].pose.pose_id)]
        if keep_layers:
            names += [f"layers/pose_{fs[0].pose.pose_id:04d}/ambient.exr" for fs in units[key]]
        return names

    # (a task rendered again for its noise table alone keeps its verified images as they are)
    kept = {n for k in units for n in expected(k) if writer.done(n)}
    todo = [k for k in units if not all(n in kept for n in expected(k))]
    if len(todo) < len(units):
        log.info("resuming: %d of %d tasks already rendered", len(units) - len(todo), len(units))
    writer.commit("partial", **({"shards": shards} if shards else {}))

    def write_files(files: dict[str, bytes | dict]) -> None:
        t = time.perf_counter()
        for rel, data in files.items():     # a worker that wrote its files sent their entries
            if rel not in kept:
                writer.record(rel, data) if isinstance(data, dict) else writer.write(rel, data)
        writer.commit("partial")
        render_times.add(write_s=time.perf_counter() - t)

    # One writer thread, in order: a task's files are hashed, written and fsynced while the next
    # renders (~15 ms a 12.8 MP frame, most of it waiting on the disk).  A write error surfaces at
    # the next task, or at the end; leaving the block waits for the writes queued.
    with ThreadPoolExecutor(1, thread_name_prefix="occbench-write") as wpool:
        queued: list = []

        def finished(key, files: dict[str, bytes | dict]) -> None:
            while queued and queued[0].done():
                queued.pop(0).result()          # (raises a failed write's error)
            queued.append(wpool.submit(write_files, files))

        url = str(out) if isinstance(out, StorePath) else str(out.resolve())
        fn, head = (run_and_put, (url, render_poses)) if by_worker else (render_poses, ())
        tasks = [(k, (*head, scene, units[k], keep_layers, k if shards else None)) for k in todo]
        n_frames = sum(len(fs) for k in todo for fs in units[k])
        run_tasks(fn, tasks, finished, executor=executor, workers=workers, scheduler=scheduler,
                  progress=progress, unit="task", frames_per_task=n_frames // max(1, len(todo)),
                  desc=f"render {scene.name}")
        for f in queued:
            f.result()

    all_frames = sorted((fr for fs in by_pose.values() for fr in fs), key=lambda fr: fr.frame_id)
    write_tables(writer, scene, all_frames)
    noise.finish(sorted(by_pose))
    writer.commit("complete", poses=len(by_pose))   # `occbench render DATASET` repairs as many
    return out


WRITES = ("auto", "client", "workers")


def worker_writes(writes: str, executor: str, workers: int | None, scheduler: str | None,
                  out: "Path | StorePath | None" = None) -> bool:
    """Whether the workers write their files into the dataset themselves (and send back only
    names, sizes and hashes) rather than send the bytes to this process.  ``auto``: they do in a
    local pool or a Dask ``LocalCluster`` (the same file system), not in this process nor on an
    external cluster, whose workers may not see the folder (``workers`` says they do).  Never
    into ``memory://``: it is this process's memory, which no worker process sees."""
    if writes not in WRITES:
        raise UsageError(f"--writes: {writes!r} is not one of {', '.join(WRITES)}")
    if isinstance(out, StorePath) and out.protocol == "memory":
        if writes == "workers":
            raise UsageError(f"--writes workers: {out} is this process's memory, which the workers "
                             "cannot write into; give --writes client or another --out")
        return False
    if writes != "auto":
        return writes == "workers"
    return (executor == "dask" and not scheduler) or (executor == "local" and (workers or 1) > 1)


def write_tables(writer: DatasetWriter, scene: Scene, frames: Sequence[FramePlan]) -> None:
    """Every file but the images: what the solver is told and the truth (:mod:`.realism`), and the
    drawn errors into the manifest's ``meta.errors``."""
    from benchmark.data import realism

    poses = list({fr.pose.pose_id: fr.pose for fr in frames}.values())
    true_json = camera_json(scene)
    for rel, data in realism.dataset_files(scene, poses, true_json, truth_tables(scene, frames)).items():
        writer.write(rel, data) if isinstance(data, str) else writer.write_table(rel, data)
    summary = realism.errors_summary(scene, poses, true_json)
    if summary is not None:
        writer.commit("partial", errors=summary)
