"""LED blobs in an image: segmentation, stripe-robust subpixel centroids, ids (oracle or decoded).

:func:`detect` runs five steps, one module each:

1. **Background and threshold** (:mod:`~benchmark.detect.background`).  The image (grey; colour
   is converted with Rec. 601 weights) minus its black level.  A raw frame (linear DN, anything
   but 8-bit): the background level and noise σ from the median and the MAD; a pixel is "lit"
   above ``T = background + max(6 σ, 8 % of (peak − background))``; a blob must also reach
   ``background + 1.5 (T − background)`` somewhere (noise that just crosses T does not).  A photo
   (8-bit: JPEG, a tone curve that amplifies the noise of dark areas many times, sharpening, a
   room around the bulbs, perhaps a window): its background and noise are maps, block by block
   (bulbs are not background; a window is), and the same rule holds with the local background
   and σ; a blob must also stand out of its own surroundings.
2. **Blobs** (:mod:`~benchmark.detect.segment`): connected components, and the pieces a rolling
   shutter's stripes cut a disk into merged back.
3. **Stripe axis** per blob, and 4. **centroid** (:mod:`~benchmark.detect.measure`, with the
   disk model of :mod:`~benchmark.detect.diskfit`): an ellipse times a free gain per line across
   the stripes, so the centre comes from the shape of the lit disk, not from the stripe-weighted
   intensity; big, clipped or glowing bulbs are fitted on their edge.
5. **Ids** (:mod:`~benchmark.detect.ids`): ``oracle`` (nearest projected ground-truth centre,
   one blob per LED) or ``decoded`` (the blob's line profile decoded into a frequency or an OOK
   packet; a small clipped bulb's frequency from its core and striped glow together,
   :mod:`benchmark.detect.bulbs`).  Called without ``mode``, :func:`detect` decodes, unless ``expected``
   centres are given.

**What decoding needs.**  Decoded ids need a row time (``camera.row_time_s``, or ``row_time_s``)
and, for frequency ids, an LED map in which some LED has a frequency and no two LEDs share one.
Without them no id can come out (or a wrong one: of two LEDs on one frequency, one takes the
other's blobs), so :func:`detect` raises :class:`~benchmark.core.exceptions.DetectError`, naming the key,
rather than return every id as −1.  An LED without a frequency among LEDs that have one is only
a note (:func:`read_inputs` gives it): a map may list lights that are not modulated, and the
others decode as before.  Oracle ids need none of this, and OOK packets no frequencies.

The tuning constants are the fields of :class:`DetectParams`.  :mod:`~benchmark.detect.readers`
reads the files of ``occbench detect`` (:func:`detect_file`).

**Speed** (a 12.8 MP frame in well under 0.1 s; :func:`detect_reference` is the same pipeline done
the straightforward way, the yardstick of ``benchmarks/bench_detect.py`` and the tests).  On a big
mono raw frame (≥ ``roi_min_pixels``) the image is never converted as a whole: the background and
noise come from a sparse grid of ``bg_samples`` pixels (a histogram for integer images), the blobs
are found in regions of interest from a block-max view, and steps 1–4 run exactly as above inside
each region, on that region's pixels only.  A big photo (≥ ``roi_min_pixels``) has its background,
noise and threshold maps made only in the regions a blob can be in (bounds per block say where),
to the same numbers (:mod:`~benchmark.detect.photo_rois`), and kept region by region (no
frame-sized maps to fault in); the opening under a photo's background map is made only where it
can rise above the smooth map (:mod:`~benchmark.detect.opening`), and stripe pieces are merged
with their pair matrix kept from step to step; a colour photo is converted to grey and smoothed
band by band, its block medians come from one partition each (all to the same numbers as the
straightforward way).  The disk fit's Jacobian is batched, and evaluated near the ellipse's edge
only.  The disk model's per-pixel loops (coverage, line sums, residuals) and the opening's running
minima and maxima are compiled (:mod:`~benchmark.detect._kernels`, numba): the same operations in
the same order, so the same numbers, bit for bit (``detect_reference`` runs them too).  A 12.8 MP
colour JPEG (``benchmarks/bench_detect.py --photo``) takes 0.2–0.3 s of CPU.
"""
from __future__ import annotations

import numpy as np

from benchmark.core.camera import Camera
from benchmark.core.exceptions import DetectError
from benchmark.core.frames import LedMap
from benchmark.core.photometry import ToneCurve
from benchmark.core.records import Detections
from benchmark.detect.background import (background_noise, clip_level, diff_sigma, photo_background, to_gray,
                                         use_levels)
from benchmark.detect.diskfit import DiskFit, fit_disk
from benchmark.detect.frame import prepare
from benchmark.detect.ids import check_decode_inputs, decoded_ids, frequencies, max_stripe_gap, oracle_ids
from benchmark.detect.measure import (Measured, common_axis, crop_blobs, measure_blobs, prepare_blob,
                                      saturation_level)
from benchmark.detect.params import DEFAULT_PARAMS, DetectParams
from benchmark.detect.readers import (DetectInputs, fit_camera, read_camera_json, read_image, read_inputs,
                                      read_leds_csv)
from benchmark.detect.segment import Blob, find_blobs, segment

__all__ = ["detect", "detect_reference", "detect_file", "detect_inputs", "detections_frame",
           "DetectParams", "DEFAULT_PARAMS", "DetectInputs", "read_inputs", "read_camera_json",
           "read_leds_csv", "read_image", "fit_camera", "camera_for_image", "to_gray",
           "background_noise", "diff_sigma", "photo_background", "clip_level", "segment", "Blob",
           "fit_disk", "DiskFit", "frame_levels", "line_centres"]


def detect(image_dn: np.ndarray, camera: Camera, leds: LedMap, *, black_level: float = 0.0,
           saturation_dn: float | None = None, mode: str | None = None,
           expected: dict[int, tuple[float, float]] | None = None, row_time_s: float | None = None,
           modulation=None, gate_px: float | None = None, tone: ToneCurve | None = None,
           params: DetectParams = DEFAULT_PARAMS, levels: dict | None = None,
           levels_out: dict | None = None, gradients: list | None = None) -> Detections:
    """LED blobs in one image → :class:`Detections` (see the module docstring).

    ``image_dn``: (H, W) or (H, W, 3) in DN (raw, PNG or JPEG values).  ``black_level``: DN of no
    light.  ``saturation_dn``: DN at and above which a pixel is clipped (default: for an 8-bit
    photo, a little below the clipped plateau of its lit pixels, else 255; the top value of an
    integer image that is visibly clipped there; else none).
    ``mode``: ``oracle`` (ids from ``expected``: {led_id: (u, v)} projected centres) or ``decoded``
    (ids from the light: frequency ids from ``leds.frequency_hz``, or OOK packets when
    ``modulation`` is a :class:`benchmark.scene.ModOok`); default ``oracle`` when ``expected`` is
    given, else ``decoded`` (as ``occbench detect`` does).  ``row_time_s``: time between lines
    (default ``camera.row_time_s``).  ``gate_px``: oracle gating radius (default: the blob's radius
    + 2 px, at least 3 px, at most half the distance between expected centres).  ``tone``: the
    image's tone curve (:class:`benchmark.core.photometry.ToneCurve`, from a camera.json's
    ``photometric``) when it is not linear: the fluxes are then summed in linear DN, as the
    photometric contract and RSS solvers need (the centroids do not use it).  ``params``: the
    tuning constants.  ``levels_out``: a dict that receives a raw frame's ``background``,
    ``sigma`` and ``peak`` (DN above black) and the stripe ``axis`` that blobs without their own
    take; ``levels``: such a dict, used instead of what this image shows (a raw frame's crop then
    gives the centroids that its whole frame gives: :mod:`benchmark.detect.noise_table`).
    ``gradients``: a list that receives, per detection, ``(origin (x0, y0), d(u, v)/dI)``: the
    centroid's first-order derivative by each grey pixel of its crop (the linearised centroid
    noise of :mod:`benchmark.detect.noise_table`).
    """
    return _run(image_dn, camera, leds, black_level=black_level, saturation_dn=saturation_dn,
                   mode=mode, expected=expected, row_time_s=row_time_s, modulation=modulation,
                   gate_px=gate_px, tone=tone, params=params, fast=True, levels=levels,
                   levels_out=levels_out, gradients=gradients)


def detect_reference(image_dn: np.ndarray, camera: Camera, leds: LedMap, **kw) -> Detections:
    """:func:`detect` the slow, straightforward way (whole-frame float image, median over 2 M
    pixels, components over the whole frame, scipy's own finite differences): the yardstick that
    ``benchmarks/bench_detect.py`` and the tests hold the fast path to."""
    return _run(image_dn, camera, leds, fast=False, **kw)


def _run(image_dn, camera, leds, *, black_level=0.0, saturation_dn=None, mode=None,
            expected=None, row_time_s=None, modulation=None, gate_px=None, tone=None,
            params: DetectParams = DEFAULT_PARAMS, fast=True, levels=None, levels_out=None,
            gradients=None) -> Detections:
    mode = _mode(mode, expected)
    row_time = camera.row_time_s if row_time_s is None else float(row_time_s)
    if mode == "decoded":
        check_decode_inputs(row_time, leds, modulation)
    aspect = camera.fy / camera.fx
    fr = _frame(image_dn, black_level, saturation_dn, fast, params, aspect, levels)
    if levels_out is not None and not fr.photo:
        levels_out.update(background=fr.bg, sigma=fr.sigma_px, peak=fr.peak)
    if fr.empty:
        return Detections.empty()
    crops = crop_blobs(fr, find_blobs(fr, aspect, max_stripe_gap(leds, row_time), params))
    if not crops:
        return Detections.empty()
    found = measure_blobs(fr, crops, saturation_level(fr, crops, params), aspect, fast, params, tone,
                          axis=None if levels is None else levels.get("axis"), axis_out=levels_out,
                          gradient=gradients is not None)
    if gradients is not None:
        gradients.extend((m.origin, m.grad) for m in found)
    if params.shape_model != "disk":      # a panel, a linear fixture or a ring: no disk to fit
        from benchmark.detect.shapes import recentre
        found = recentre(fr, crops, found, params)
    cut = np.array([touches_border(c, fr.W, fr.H) for c in crops], dtype=bool)
    if mode == "oracle":
        return _detections(found, *oracle_ids(found, expected, gate_px), None, cut)
    ids, conf, fhz, fsig = decoded_ids(found, leds, row_time, modulation, fr)
    if not (frequencies(leds) > 0).any():
        fhz = fsig = None
    return _detections(found, ids, conf, fhz, cut, fsig)


def _frame(image_dn, black_level, saturation_dn, fast, params: DetectParams, aspect: float, levels):
    """The prepared frame with its background, noise and threshold, as every entry point must set
    them: a crop's from its whole frame's ``levels``; else this image's, and for fixtures that are
    not disks the noise from nearby pixels' differences where that is lower (a lit wall beside a
    dark ceiling widens the whole frame's MAD; a crop's levels hold its frame's already)."""
    fr = prepare(image_dn, black_level, saturation_dn, fast, params, aspect)
    if levels is not None and not fr.photo:
        use_levels(fr, levels, params)
    elif params.shape_model != "disk":
        from benchmark.detect.shapes import steady_noise
        steady_noise(fr, params)
    return fr


def frame_levels(image_dn: np.ndarray, camera: Camera, leds: LedMap, *, black_level: float = 0.0,
                 saturation_dn: float | None = None, row_time_s: float | None = None,
                 params: DetectParams = DEFAULT_PARAMS, **_ignored) -> dict:
    """What :func:`detect`'s ``levels_out`` receives for this image (a raw frame's background,
    noise and peak; the stripe axis of the blobs that cannot tell their own, when it has blobs),
    without measuring a blob: the levels and the axis come before the fits, and the centroid
    noise's windows (:mod:`benchmark.detect.noise_table`) need only them.  ``_ignored``: the rest of
    :func:`detect`'s keywords, so that one set of them serves both."""
    row_time = camera.row_time_s if row_time_s is None else float(row_time_s)
    aspect = camera.fy / camera.fx
    fr = _frame(image_dn, black_level, saturation_dn, True, params, aspect, None)
    out: dict = {} if fr.photo else dict(background=fr.bg, sigma=fr.sigma_px, peak=fr.peak)
    if fr.empty:
        return out
    crops = crop_blobs(fr, find_blobs(fr, aspect, max_stripe_gap(leds, row_time), params))
    if crops:
        out["axis"] = common_axis([prepare_blob(fr, c) for c in crops])
    return out


def line_centres(image_dn: np.ndarray, camera: Camera, leds: LedMap, *, black_level: float = 0.0,
                 saturation_dn: float | None = None, expected: dict[int, tuple[float, float]] | None = None,
                 row_time_s: float | None = None, gate_px: float | None = None,
                 params: DetectParams = DEFAULT_PARAMS, levels: dict | None = None,
                 **_ignored) -> Detections | None:
    """:func:`detect`'s oracle ids and centres where the fixtures are not disks
    (``params.shape_model == 'any'``: the centre is the line centroid,
    :func:`~benchmark.detect.shapes.line_centroid`), without the disk fits, which such a centre
    does not use (the centroid noise's plain exposures of panels, :mod:`benchmark.detect.noise_table`).
    The oracle gate takes each blob's radius from its area.  None where a blob has no line
    centroid (:func:`detect` then falls back on its disk fit: call it).  Other fields are
    zero."""
    from benchmark.detect.shapes import line_centroid
    row_time = camera.row_time_s if row_time_s is None else float(row_time_s)
    aspect = camera.fy / camera.fx
    fr = _frame(image_dn, black_level, saturation_dn, True, params, aspect, levels)
    crops = [] if fr.empty else crop_blobs(fr, find_blobs(fr, aspect, max_stripe_gap(leds, row_time), params))
    if not crops:
        return Detections.empty()
    saturation_level(fr, crops, params)
    prepared = [prepare_blob(fr, c) for c in crops]
    axis = levels.get("axis") if levels is not None else None
    consensus = common_axis(prepared) if axis is None else axis
    found = []
    for c, b in zip(crops, prepared):
        ax = consensus if b.axis is None else b.axis
        u, v, _, _ = line_centroid(b.I, c.dil, ax, params.disk_level)
        if not np.isfinite(u):
            return None
        found.append(Measured(u + c.x0, v + c.y0, float(c.area), 0.0, bool(b.sat.any()), None, None, ax,
                              False, float(np.sqrt(c.area / np.pi))))
    cut = np.array([touches_border(c, fr.W, fr.H) for c in crops], dtype=bool)
    return _detections(found, *oracle_ids(found, expected, gate_px), None, cut)


def touches_border(c, W: int, H: int) -> bool:
    """Whether a blob's lit pixels reach the image's outermost row or column: the LED may be cut
    by the frame edge (``Detections.truncated``)."""
    ys, xs = np.nonzero(c.m)
    return bool(len(xs) and (c.x0 + xs.min() == 0 or c.y0 + ys.min() == 0
                             or c.x0 + xs.max() == W - 1 or c.y0 + ys.max() == H - 1))


def _mode(mode: str | None, expected) -> str:
    if mode is None:
        return "oracle" if expected is not None else "decoded"
    if mode not in ("oracle", "decoded"):
        raise DetectError(f"mode must be 'oracle' or 'decoded', got {mode!r}")
    return mode


def _detections(found: list[Measured], ids: np.ndarray, conf: np.ndarray,
                fhz: np.ndarray | None, cut: np.ndarray, fsig: np.ndarray | None = None) -> Detections:
    return Detections(ids, np.asarray([m.u for m in found]), np.asarray([m.v for m in found]),
                      np.asarray([m.area for m in found]), np.asarray([m.flux for m in found]),
                      np.asarray([m.saturated for m in found], dtype=bool), conf, fhz, cut, fsig)


# ---------------------------------------------------------------------------------- files (CLI)
def detect_inputs(inputs: DetectInputs, *, black_level: float = 0.0,
                  saturation_dn: float | None = None):
    """Decoded detections of files read by :func:`read_inputs`: one row per LED found (a
    DataFrame, sorted by id and u)."""
    det = detect(inputs.image, inputs.camera, inputs.leds, black_level=black_level,
                 saturation_dn=saturation_dn, mode="decoded")
    df = detections_frame(det)
    return df.sort_values(["led_id", "u_px"], kind="stable").reset_index(drop=True)


def detect_file(image_path, camera_json_path, leds_csv_path, mode: str = "decoded", *,
                black_level: float = 0.0, saturation_dn: float | None = None):
    """``occbench detect``: an image file + camera.json + leds.csv → one row per LED found.

    Columns ``led_id, u_px, v_px, area_px, flux, saturated, confidence``, for frequency ids
    ``frequency_hz`` and its 1σ ``frequency_sigma_hz`` (empty where the decoder gives none), and
    ``truncated`` (the blob touches the image border).  Bad files raise
    :class:`~benchmark.core.exceptions.DetectError` with one line naming the file and the problem.  The
    readers' notes are dropped: :func:`read_inputs` gives them.
    """
    inputs = read_inputs(image_path, camera_json_path, leds_csv_path)
    if mode == "oracle":
        raise DetectError("oracle ids need ground truth; files on disk are detected in 'decoded' mode")
    return detect_inputs(inputs, black_level=black_level, saturation_dn=saturation_dn)


def detections_frame(det: Detections):
    import pandas as pd

    d = {"led_id": det.led_id.astype(int), "u_px": det.u, "v_px": det.v, "area_px": det.area,
         "flux": det.flux, "saturated": det.saturated.astype(bool),
         "confidence": det.confidence if det.confidence is not None else np.ones(len(det))}
    if det.frequency_hz is not None:
        d["frequency_hz"] = det.frequency_hz
    if det.frequency_sigma_hz is not None:
        d["frequency_sigma_hz"] = det.frequency_sigma_hz
    if det.truncated is not None:
        d["truncated"] = det.truncated.astype(bool)
    return pd.DataFrame(d)


def camera_for_image(cam: Camera, w: int, h: int, what: str) -> Camera:
    """:func:`fit_camera` for interactive use: its note printed to stderr."""
    import sys

    cam, notes = fit_camera(cam, w, h, what)
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    return cam
