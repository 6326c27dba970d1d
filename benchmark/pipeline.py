"""The stages wired together: scene → dataset → detections → estimates → scores → report.

Each of :func:`render_dataset`, :func:`evaluate_dataset`, :func:`run` and :func:`score_estimates`
is what one CLI command does (the CLI only parses arguments and maps errors to exit codes);
:func:`observations` and :func:`evaluate` are the same stages for a notebook (``import benchmark``).
"""
from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import posixpath
import threading
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd
from tqdm import tqdm

from solvers import available_solvers

from . import estimates as est_table
from . import geometry, harness, mirrors, outdir, scoring
from .camera import Camera
from .dataset import OPTIONAL_TABLES, Dataset, DatasetWriter, atomic_write, open_dataset, sha256_file
from .errors import DatasetError, DetectError, UsageError
from .executor import check_scheduler, run_tasks
from .geometry import Pose, led_map, visible
from .lifetime import die_with_parent
from .occluders import occluded
from .proc import apply_drjit_threads, cores, tune_malloc
from .photometry import ToneCurve
from .records import Detections, ImuPrior, Observation
from .scene import Scene
from .seeds import rng
from .shards import frame_json, pack, shard_name, shard_of, split
from .store import StorePath, location, run_and_put
from .sensor import Sensor, compose, encode, photometric_calibration

# The imports left inside functions are the heavy ones, made only where they are first needed, so
# that `occbench --help`, `import benchmark` and a validation error answer at once: Mitsuba
# (.render), SciPy (.detect) and Matplotlib (.report).

log = logging.getLogger("occbench")

MIRROR_TRUTH = tuple(OPTIONAL_TABLES["truth/mirror_images.csv"])   # its columns, in order


def image_name(frame_id: int, output: str) -> str:
    """A frame's file in the dataset: ``images/frame_000123.png``, or ``.jpg`` where the sensor's
    ``output`` is ``jpeg`` (the one place the name and extension are decided)."""
    return f"images/frame_{frame_id:06d}.{'jpg' if output == 'jpeg' else 'png'}"


@dataclass(frozen=True)
class FramePlan:
    frame_id: int
    pose: Pose
    led_count: int
    active: tuple[int, ...]
    image: str


def plan(scene: Scene, shards: int | None = None) -> list[FramePlan]:
    """Every frame of the scene: each pose × each LED count, in a fixed order.  With ``shards``,
    each frame's image is a member of its pose's tar shard (:mod:`benchmark.shards`)."""
    order, counts = scene.leds.order, scene.leds.led_counts
    poses = geometry.poses(scene)
    out = []
    for i, p in enumerate(poses):
        for j, k in enumerate(counts):
            fid = p.pose_id * len(counts) + j
            image = image_name(fid, scene.camera.sensor.output)
            if shards:
                image = f"{shard_name(shard_of(i, len(poses), shards))}/{posixpath.basename(image)}"
            out.append(FramePlan(fid, p, k, tuple(order[:k]), image))
    return out


def scene_camera(scene: Scene) -> Camera:
    return Camera.from_spec(scene.camera, scene.render.scale)


# ------------------------------------------------------------------------------ ground truth
def truth_tables(scene: Scene, frames: Sequence[FramePlan]) -> dict[str, pd.DataFrame]:
    """frames.csv, imu.csv and truth/*.csv: pure functions of the scene, no rendering needed."""
    cam, leds = scene_camera(scene), led_map(scene)
    f_rows, gt_rows, lp_rows, imu_rows = [], [], [], []
    vis_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    glossy = mirrors.mirrors(scene)
    mir_rows: list[dict] = []
    mir_cache: dict[int, list[dict]] = {}
    for fr in frames:
        p = fr.pose
        if p.pose_id not in vis_cache:
            vis_cache[p.pose_id] = (visible(cam, p, leds) & ~occluded(scene, p, leds),   # furniture
                                    cam.project(leds.positions, p.R_wc, p.C))
        vis, uv = vis_cache[p.pose_id]
        active = np.zeros(len(leds), bool)
        active[list(fr.active)] = True
        f_rows.append(frame_row(fr))
        q = p.quaternion
        gt_rows.append({"frame_id": fr.frame_id, "x_m": p.C[0], "y_m": p.C[1], "z_m": p.C[2],
                        "qw": q[0], "qx": q[1], "qy": q[2], "qz": q[3],
                        "captured_leds": int((vis & active).sum())})
        for i in fr.active:
            lp_rows.append({"frame_id": fr.frame_id, "led_id": int(leds.ids[i]), "u_px": uv[i, 0],
                            "v_px": uv[i, 1], "visible": int(vis[i])})
        if glossy:
            if p.pose_id not in mir_cache:
                mir_cache[p.pose_id] = mirrors.images_in_view(scene, cam, p, leds, glossy)
            mir_rows += [{"frame_id": fr.frame_id, "led_id": int(leds.ids[r["led"]]),
                          **{k: r[k] for k in MIRROR_TRUTH[2:]}}
                         for r in mir_cache[p.pose_id] if active[r["led"]]]
        imu_rows.append(imu_row(scene, fr))
    out = {"frames.csv": pd.DataFrame(f_rows), "imu.csv": pd.DataFrame(imu_rows),
           "truth/ground_truth.csv": pd.DataFrame(gt_rows), "truth/led_pixels.csv": pd.DataFrame(lp_rows)}
    if glossy:          # a room with no glossy plane has none (and its dataset the files it had)
        out["truth/mirror_images.csv"] = pd.DataFrame(mir_rows, columns=list(MIRROR_TRUTH))
    return out


def frame_row(fr: FramePlan) -> dict:
    """The frame's row of frames.csv."""
    return {"frame_id": fr.frame_id, "pose_id": fr.pose.pose_id, "led_count": fr.led_count,
            "active_leds": " ".join(map(str, fr.active)), "image": fr.image}


def imu_row(scene: Scene, fr: FramePlan) -> dict:
    """The frame's row of imu.csv: the phone's gravity and compass reading."""
    imu = geometry.simulate_imu(scene, fr.pose, fr.frame_id)
    return {"frame_id": fr.frame_id, "gravity_x": imu.gravity_c[0], "gravity_y": imu.gravity_c[1],
            "gravity_z": imu.gravity_c[2], "yaw_rad": imu.yaw_rad}


def frame_inputs(scene: Scene, fr: FramePlan) -> dict:
    """A shard's ``frame_000123.json``: what a solver is given with the image (its rows of
    frames.csv and imu.csv, the same numbers)."""
    imu = imu_row(scene, fr)
    return {"frame_id": fr.frame_id, "pose_id": fr.pose.pose_id, "led_count": fr.led_count,
            "active_leds": [int(i) for i in fr.active],
            "gravity_c": [float(imu[f"gravity_{a}"]) for a in "xyz"], "yaw_rad": float(imu["yaw_rad"])}


def sparse_poses(scene: Scene, frames: Sequence[FramePlan], min_leds: int = 3) -> list[tuple[int, int]]:
    """(pose_id, captured) for poses that capture fewer than ``min_leds`` of the LEDs switched on."""
    cam, leds = scene_camera(scene), led_map(scene)
    out = []
    for fr in frames:
        n = int(((visible(cam, fr.pose, leds) & ~occluded(scene, fr.pose, leds))[list(fr.active)]).sum())
        if n < min_leds:
            out.append((fr.pose.pose_id, fr.led_count, n))
    return out


# ---------------------------------------------------------------------------------- render
def camera_json(scene: Scene) -> dict:
    cam = scene_camera(scene)
    d = cam.to_json()
    d["photometric"] = photometric_calibration(scene.camera, scene.render.scale)
    # What a photometric solver must know of the lights: their mean output over a frame.
    mod = scene.leds.modulation
    d["photometric"]["modulation_mean"] = {"none": 1.0, "frequency": getattr(mod, "duty", 1.0),
                                           "ook": 0.5}[mod.type]
    d["sensor"] = scene.camera.sensor.model_dump(mode="json")
    return d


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


def render_pose_frames(scene: Scene, pose: Pose, frames: Sequence[FramePlan],
                       keep_layers: bool = False, measure: bool = True) -> dict[str, bytes]:
    """One task: render a pose's layers, compose and expose each of its frames, and measure
    their blobs' centroid noise (:mod:`.centroid_noise`). Returns files."""
    from . import centroid_noise
    from .optics import apply_to_layers
    from .render import exr_bytes, render_pose, setup_variant

    setup_variant(scene.render.variant)
    apply_drjit_threads()        # this worker's share of the cores (OCCBENCH_DRJIT_THREADS)
    tune_malloc()
    cam = scene_camera(scene)
    layers = render_pose(scene, cam, pose)
    layers = apply_to_layers(layers, scene.camera.optics, scene.render.scale)   # the lens's PSF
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
    (:mod:`benchmark.shards`) instead of ``images/``.  ``out``: a folder, or a store's URL
    (:mod:`benchmark.store`)."""
    from .centroid_noise import NoiseTable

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
    from . import realism

    poses = list({fr.pose.pose_id: fr.pose for fr in frames}.values())
    true_json = camera_json(scene)
    for rel, data in realism.dataset_files(scene, poses, true_json, truth_tables(scene, frames)).items():
        writer.write(rel, data) if isinstance(data, str) else writer.write_table(rel, data)
    summary = realism.errors_summary(scene, poses, true_json)
    if summary is not None:
        writer.commit("partial", errors=summary)


def scene_evaluation(scene: Scene, mode: str | None = None) -> tuple[str, float]:
    """(mode, fail threshold): ``mode`` if given, else the scene's ``evaluation`` (oracle ids and
    the default threshold where the scene names none)."""
    ev = scene.evaluation
    return (mode or (ev.mode if ev is not None else "oracle"),
            ev.fail_threshold_m if ev is not None else scoring.DEFAULT_FAIL_THRESHOLD_M)


# ------------------------------------------------------------------------------- detection
MODES = ("oracle", "decoded")      # LED ids from the ground truth, or decoded from the light
DETECT_WORKERS_ENV = "OCCBENCH_DETECT_WORKERS"
DETECTION_COLUMNS = ["frame_id", "led_id", "u_px", "v_px", "area_px", "flux", "saturated", "confidence",
                     "truncated"]


def imu_prior(row, scene: Scene) -> ImuPrior:
    g = np.array([row.gravity_x, row.gravity_y, row.gravity_z], dtype=float)
    return ImuPrior(g, float(row.yaw_rad), np.radians(scene.imu.tilt_sigma_deg),
                    np.radians(scene.imu.yaw_sigma_deg))


def _detect_workers(n_frames: int) -> int:
    """Processes for detection: ``OCCBENCH_DETECT_WORKERS``, else the CPUs this process may use."""
    return max(1, min(cores(DETECT_WORKERS_ENV), 8, n_frames))


DETECT_POOL_MIN_PX = 200e6      # pixels in a dataset from which detection runs in a process pool


def _detect_task(task) -> Detections:
    """One frame: decode its image file and detect (a worker process's unit of work)."""
    from .detect import detect
    from .detect.readers import read_image

    path, camera, leds, kw = task
    try:
        # the header's size checked before decoding (an image bomb), OpenCV's errors named by file
        img = read_image(path)
    except DetectError as exc:
        raise DatasetError(str(exc)) from None
    return detect(img, camera, leds, **kw)


def detect_params(scene: Scene):
    """The detector's settings for a scene: the disk fit for disks and rings (a ring's outer rim
    is an ellipse's, and the fit finds its centre, the hole's, to ~0.06 px rms on striped synthetic
    rings, where the line coverage errs by ~0.8 px along the stripes), no shape model for panels
    and linear fixtures (:mod:`benchmark.detect.shapes`; ``tests/test_led_shapes.py``)."""
    from .detect import DEFAULT_PARAMS
    if scene.leds.shape.type in ("disk", "ring"):
        return DEFAULT_PARAMS
    return replace(DEFAULT_PARAMS, shape_model="any")


def detect_frames(ds: Dataset, mode: str = "oracle", progress: bool = True) -> pd.DataFrame:
    """Run the detector on every frame; one row per blob found (:data:`DETECTION_COLUMNS`)."""
    if mode not in MODES:
        raise UsageError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
    _, led_pixels = ds.truth() if mode == "oracle" else (None, None)
    photometric = ds.camera_json.get("photometric", {})
    # After an ISP (Bayer, gamma, JPEG) the black level is already subtracted from the output.
    black = float(photometric.get("black_level_dn", ds.scene.camera.sensor.black_level_dn))
    sat = photometric.get("saturation_dn")
    tone = ToneCurve.from_photometric(photometric)
    rows = []
    frames = list(ds.frames.itertuples(index=False))
    tasks = []
    for fr in frames:
        expected = None
        if led_pixels is not None:
            lp = led_pixels[(led_pixels.frame_id == fr.frame_id) & (led_pixels.visible == 1)]
            expected = {int(r.led_id): (float(r.u_px), float(r.v_px)) for r in lp.itertuples()}
        tasks.append((ds.image(fr.image), ds.camera, ds.leds,
                      dict(black_level=black, saturation_dn=sat, mode=mode, expected=expected,
                           row_time_s=ds.camera.row_time_s, modulation=ds.scene.leds.modulation,
                           tone=tone, params=detect_params(ds.scene))))
    # PNG decoding (~0.1 s for a 12.8 MP 16-bit frame) and detection run in worker processes
    # when the dataset is big enough for that to pay
    n_px = ds.camera.width * ds.camera.height * len(frames)
    workers = _detect_workers(len(frames)) if n_px >= DETECT_POOL_MIN_PX else 1
    if workers > 1:
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=die_with_parent,
                                 initargs=(os.getpid(),)) as ex:
            try:
                results = list(tqdm(ex.map(_detect_task, tasks, chunksize=2), total=len(tasks),
                                    desc="detect", unit="frame", disable=not progress, leave=False))
            except BaseException:
                ex.shutdown(wait=True, cancel_futures=True)     # a bad image: stop, do not finish
                raise
    else:
        results = (_detect_task(t) for t in tqdm(tasks, desc="detect", unit="frame",
                                                 disable=not progress, leave=False))
    for fr, d in zip(frames, results):
        for i in range(len(d)):
            rows.append({"frame_id": int(fr.frame_id), "led_id": int(d.led_id[i]), "u_px": float(d.u[i]),
                         "v_px": float(d.v[i]), "area_px": float(d.area[i]), "flux": float(d.flux[i]),
                         "saturated": bool(d.saturated[i]),
                         "confidence": float(d.confidence[i]) if d.confidence is not None else 1.0,
                         "truncated": bool(d.truncated[i]) if d.truncated is not None else False})
    return pd.DataFrame(rows, columns=DETECTION_COLUMNS)


def frame_observations(ds: Dataset, dets: pd.DataFrame) -> list[Observation]:
    """One Observation per frame of ``ds`` (frames.csv order): its detections with an id, the
    camera, the LED map, the IMU prior and the photometric calibration."""
    imu = ds.imu.set_index("frame_id")
    photometric = ds.camera_json.get("photometric")
    groups = {fid: g for fid, g in dets[dets.led_id >= 0].groupby("frame_id")}
    obs = []
    for fid, image in zip(ds.frames.frame_id, ds.frames.image):
        g = groups.get(fid)
        if g is None:
            d = Detections.empty()
        else:
            d = Detections(g.led_id.to_numpy(int), g.u_px.to_numpy(float), g.v_px.to_numpy(float),
                           g.area_px.to_numpy(float), g.flux.to_numpy(float), g.saturated.to_numpy(bool),
                           g.confidence.to_numpy(float),
                           truncated=g.truncated.to_numpy(bool) if "truncated" in g else None)
        prior = imu_prior(imu.loc[fid], ds.scene) if fid in imu.index else None
        obs.append(Observation(str(fid), d, ds.camera, ds.leds, prior, ds.image(image),
                               photometric))
    return obs


def observation_detections(obs: Iterable[Observation]) -> pd.DataFrame:
    """The detections table (:data:`DETECTION_COLUMNS`) that Observations carry: the inverse of
    :func:`frame_observations` for the detections with an id (what the bound is built on)."""
    parts = []
    for o in obs:
        d = o.detections
        conf = d.confidence if d.confidence is not None else np.ones(len(d))
        cut = d.truncated if d.truncated is not None else np.zeros(len(d), dtype=bool)
        parts.append(pd.DataFrame({"frame_id": int(o.frame_id), "led_id": d.led_id, "u_px": d.u,
                                   "v_px": d.v, "area_px": d.area, "flux": d.flux,
                                   "saturated": d.saturated, "confidence": conf, "truncated": cut}))
    if not parts:
        return pd.DataFrame(columns=DETECTION_COLUMNS)
    return pd.concat(parts, ignore_index=True)[DETECTION_COLUMNS]


def observations(dataset: str | Path | Dataset, mode: str = "oracle", *,
                 progress: bool = False) -> list[Observation]:
    """Detect the LEDs in every frame of ``dataset`` (a folder, or what :func:`open_dataset`
    returned) and give each frame as the Observation a solver receives, in frames.csv order.

    ``mode``: ``'oracle'`` takes each blob's LED id from the ground truth (the projected centres);
    ``'decoded'`` decodes it from the light, as on a phone.  Blobs left without an id are dropped,
    as ``occbench evaluate`` drops them.
    """
    ds = _opened(dataset)
    return frame_observations(ds, detect_frames(ds, mode, progress))


# ----------------------------------------------------------------------------- solve and score
def _opened(dataset: str | Path | Dataset) -> Dataset:
    return dataset if isinstance(dataset, Dataset) else open_dataset(dataset)


def solver_specs(solvers: Sequence[Any] | None = None) -> list[Any]:
    """What the harness runs for each solver (a name or spec, ``NAME:key=value,...``, or a solver
    object; default: every available solver), each spec checked before any work: a built-in made,
    its options typed; a plug-in file looked up in a throw-away process
    (:func:`benchmark.harness.prepare`)."""
    return harness.prepare(list(solvers) if solvers else list(available_solvers()))


def solve(obs: Sequence[Observation], specs: Sequence[Any], *, timeout_s: float = 10.0,
          progress: bool = True, log_dir: str | Path | None = None) -> pd.DataFrame:
    """Run each solver of ``specs`` (:func:`solver_specs`) over ``obs`` in the harness; their
    estimates as one table (:func:`benchmark.estimates.from_results`).  A plug-in file
    (path.py:Class) is never imported here: the harness builds it in its worker process, so that
    its import, constructor or solve may raise, hang or crash and the run records it (failure
    'load', 'timeout', 'crash') and goes on.  A plug-in's output goes to ``log_dir/<name>.log``."""
    with tqdm(total=len(specs) * len(obs), desc="solve", unit="frame", disable=not progress,
              leave=False) as bar:
        results = harness.run_solvers(specs, obs, timeout_s=timeout_s, log_dir=log_dir,
                                      progress=lambda done, _total: bar.update(done - bar.n))
    return est_table.from_results(results)


def score(ds: Dataset, est: pd.DataFrame, dets: pd.DataFrame | None = None, *,
          fail_threshold_m: float = scoring.DEFAULT_FAIL_THRESHOLD_M,
          against: str = "rendered") -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score an estimates table against the ground truth: ``(scored per-frame table, metrics)``
    (:func:`benchmark.scoring.score_frames`, :func:`~benchmark.scoring.metrics`).

    With ``dets`` (the detections the solvers were given), each frame also gets its Cramér–Rao
    bound (:func:`benchmark.bound.frame_bound`): for its own geometry (the LEDs detected with an
    id) and each blob's centroid noise measured by exposing the frame again and again.

    ``against``: score against where the phone was (``rendered``) or against the marked points an
    experiment records (``marked``, ``truth/placement.csv``; the rendered pose where it has none)."""
    gt_pose, _ = ds.truth()
    gt = gt_pose
    if against == "marked" and ds.placement() is not None:
        gt = gt.drop(columns=["x_m", "y_m", "z_m"]).merge(ds.placement(), on="frame_id")
    truth = gt.rename(columns={c: f"true_{c}" for c in ("x_m", "y_m", "z_m", *est_table.QUATERNION)})
    frames = ds.frames.merge(truth, on="frame_id")
    per_frame = est.merge(frames, on="frame_id")
    if dets is not None:
        # each blob's centroid noise measured by repeated exposures (truth/centroid_noise.csv)
        from .bound import frame_bound
        per_frame = per_frame.merge(frame_bound(ds, dets), on="frame_id", how="left")
        if "truncated" in dets:
            per_frame = per_frame.merge(scoring.cut_leds(dets, ds.frames.frame_id), on="frame_id", how="left")
    images = ds.mirror_images()
    if images is not None:
        per_frame = per_frame.merge(scoring.mirror_images(images, ds.frames.frame_id), on="frame_id",
                                    how="left")
    scored = scoring.score_frames(per_frame, fail_threshold_m)
    table = scoring.metrics(scored)
    if dets is not None:
        from .bound import bound_notes
        table["bound_note"] = bound_notes(table) if len(table) else pd.Series(dtype=object)
    return scored, table


def noise_source(scored: pd.DataFrame) -> str:
    """Which centroid noise the scored frames' bound used, in words (for meta.json and the report)."""
    from .bound import SIGMA_SOURCES
    got = sorted(set(scored["sigma_source"].dropna())) if "sigma_source" in scored else []
    return "; ".join(SIGMA_SOURCES.get(k, k) for k in got) or "none (no bound)"


def evaluate(dataset: str | Path | Dataset, solvers: Sequence[Any] | None = None, *,
             estimates: Mapping[str, Mapping[Any, Any]] | None = None,
             observations: Sequence[Observation] | None = None, mode: str | None = None,
             timeout_s: float = 10.0, progress: bool = False) -> pd.DataFrame:
    """Score solvers on ``dataset`` and return the metrics table that ``occbench evaluate`` writes
    (one row per solver and LED count: RMSE per axis and 3-D, median, p90, max, failure rate,
    time, the Cramér–Rao bound and the efficiency).  Nothing is written.

    - ``solvers``: names, ``file.py:Class`` specs or solver objects, run over every frame in the
      harness (failures, crashes and time limits recorded as by the CLI); default: every
      available solver, unless ``estimates`` are given.
    - ``estimates``: your own results, ``{solver name: {frame_id: Estimate}}``.
    - ``observations``: the frames as :func:`observations` gave them (the solvers' inputs and the
      detections the bound is built on); default: detected here in ``mode`` (where not given,
      the scene's ``evaluation.mode``).
    """
    specs = solver_specs(solvers) if solvers or not estimates else []
    ds = _opened(dataset)
    mode, threshold = scene_evaluation(ds.scene, mode)
    if observations is None:
        dets = detect_frames(ds, mode, progress)
        obs = frame_observations(ds, dets)
    else:
        obs = list(observations)
        dets = observation_detections(obs)
    tables = [est_table.from_records(name, e) for name, e in (estimates or {}).items()]
    if specs:
        tables.insert(0, solve(obs, specs, timeout_s=timeout_s, progress=progress))
    est = pd.concat(tables, ignore_index=True)
    if est.groupby("solver").frame_id.apply(lambda f: f.duplicated().any()).any():
        raise UsageError("evaluate: a solver name appears twice (in solvers and estimates?)")
    return score(ds, est, dets, fail_threshold_m=threshold)[1]


def evaluate_dataset(dataset: str | Path, out: str | Path, *, solvers: Sequence[str] | None = None,
                     mode: str | None = None, timeout_s: float = 10.0, progress: bool = True,
                     timings: dict[str, float] | None = None, against: str = "rendered") -> pd.DataFrame:
    """Detect, solve with every solver, score and report ``dataset`` into ``out``.

    ``mode`` (and the failure threshold): the scene's ``evaluation`` where not given.
    ``timings``, if given, receives the wall seconds of each stage (``open_s``, ``detect_s``,
    ``solve_s``, ``score_s``, ``report_s``): what ``python -m benchmarks evaluate`` prints.
    ``against``: see :func:`score`."""
    from . import report

    last = time.perf_counter()

    def stage(name: str) -> None:          # the stage that ends now
        nonlocal last
        now = time.perf_counter()
        if timings is not None:
            timings[name] = now - last
        last = now

    specs = solver_specs(solvers)       # every spec checked before any work
    out = Path(out)
    # the run is written into a staging folder that replaces ``out`` in one step at the end:
    # an error, Ctrl-C or kill leaves the previous report as it was
    with outdir.replaced(out, keep=_kept(out, dataset)) as tmp:
        ds = open_dataset(dataset)
        mode, threshold = scene_evaluation(ds.scene, mode)
        stage("open_s")
        dets = detect_frames(ds, mode, progress)
        stage("detect_s")
        atomic_write(tmp / "detections.csv", dets.to_csv(index=False))
        est = solve(frame_observations(ds, dets), specs, timeout_s=timeout_s, progress=progress,
                    log_dir=tmp / "logs")
        stage("solve_s")
        scored, table = score(ds, est, dets, fail_threshold_m=threshold, against=against)
        meta = {"dataset_sha256": ds.sha256, "package_version": ds.manifest.get("package_version"),
                "scene": ds.scene.name, "mode": mode, "fail_threshold_m": threshold,
                **({"scored_against": "marked points"} if against == "marked" else {}),
                "solvers": [s if isinstance(s, str) else s.name for s in specs],
                "bound_noise": noise_source(scored)}
        stage("score_s")
        report.write_scene_report(scored, table, ds.scene.name, tmp, room_size_m=ds.scene.room.size_m,
                                  fail_threshold_m=threshold)
        atomic_write(tmp / outdir.MARKER, json.dumps(meta, indent=1, sort_keys=True) + "\n")
    stage("report_s")
    return table


def _kept(out: Path, dataset: str | Path) -> tuple[str, ...]:
    """The entry of the report folder ``out`` that holds the dataset (``occbench run``'s
    ``OUT/dataset``), kept when the report is replaced; a report cannot replace its dataset."""
    d = location(dataset)
    if isinstance(d, StorePath):         # an object store's dataset is in no report folder
        return ()
    o, d = Path(out).resolve(), d.resolve()
    if o == d:
        raise UsageError(f"--out {out}: is the dataset folder; choose another --out")
    return (d.relative_to(o).parts[0],) if d.is_relative_to(o) else ()


def run(scene: Scene, out: str | Path, *, solvers: Sequence[str] | None = None, mode: str | None = None,
        progress: bool = True, dataset: str | Path | None = None, **render_kw) -> pd.DataFrame:
    """Render (or resume) the scene's dataset, evaluate every solver, and report into ``out``."""
    out = Path(out)
    ds_dir = location(dataset) if dataset else out / "dataset"
    outdir.check_early(out, _kept(out, ds_dir))     # before the render, which may take hours
    render_dataset(scene, ds_dir, progress=progress, **render_kw)
    return evaluate_dataset(ds_dir, out, solvers=solvers, mode=mode, progress=progress)


def score_estimates(dataset: str | Path, estimates: str | Path, out: str | Path,
                    name: str | None = None, *, mode: str | None = None, progress: bool = True) -> pd.DataFrame:
    """Score an external solver's CSV (:func:`benchmark.estimates.read_estimates`) and report it
    into ``out`` exactly as :func:`evaluate_dataset` reports a built-in: the same tables and
    columns, the bound built on the LEDs each frame captured (the detector run in ``mode``, as
    evaluate runs it; the scene's ``evaluation.mode`` where not given), ``detections.csv`` and
    ``meta.json``."""
    from . import report

    if mode is not None and mode not in MODES:
        raise UsageError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
    out = Path(out)
    with outdir.replaced(out, keep=_kept(out, dataset)) as tmp:     # one whole report, as evaluate's
        ds = open_dataset(dataset)
        mode, threshold = scene_evaluation(ds.scene, mode)
        est = est_table.read_estimates(estimates, ds.frames.frame_id.tolist())
        est["solver"] = name or Path(estimates).stem
        est["ok"] = est[["x_m", "y_m", "z_m"]].notna().all(axis=1)
        est["reason"] = np.where(est.ok, "", "no estimate")
        est = est[est_table.TABLE_COLUMNS]
        dets = detect_frames(ds, mode, progress)
        atomic_write(tmp / "detections.csv", dets.to_csv(index=False))
        scored, table = score(ds, est, dets, fail_threshold_m=threshold)
        report.write_scene_report(scored, table, ds.scene.name, tmp, room_size_m=ds.scene.room.size_m,
                                  fail_threshold_m=threshold)
        meta = {"dataset_sha256": ds.sha256, "package_version": ds.manifest.get("package_version"),
                "scene": ds.scene.name, "mode": mode, "fail_threshold_m": threshold,
                "solvers": [str(est.solver.iloc[0])], "estimates_sha256": sha256_file(Path(estimates)),
                "bound_noise": noise_source(scored)}
        atomic_write(tmp / outdir.MARKER, json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return table
