"""A dataset's frames detected (ids from the truth, ``oracle``, or decoded from the light) and
given to solvers as :class:`~benchmark.core.records.Observation` records."""
from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd
from tqdm import tqdm

from benchmark.core.exceptions import DatasetError, DetectError, UsageError
from benchmark.core.frames import ImuPrior
from benchmark.core.lifetime import die_with_parent
from benchmark.core.photometry import ToneCurve
from benchmark.core.proc import cores
from benchmark.core.records import Detections, Observation
from benchmark.data.reader import Dataset, open_dataset
from benchmark.detect.params import detect_params
from benchmark.scene import Scene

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
    from benchmark.detect import detect
    from benchmark.detect.readers import read_image

    path, camera, leds, kw = task
    try:
        # the header's size checked before decoding (an image bomb), OpenCV's errors named by file
        img = read_image(path)
    except DetectError as exc:
        raise DatasetError(str(exc)) from None
    return detect(img, camera, leds, **kw)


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
