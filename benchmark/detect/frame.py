"""A frame made ready for segmentation: its grey image, its background, noise and threshold."""
from __future__ import annotations

import cv2
import numpy as np

from benchmark.detect.background import (Frame, _photo_levels, _raw_levels, gray_smoothed, raw_saturation,
                                         to_gray)
from benchmark.detect.params import DetectParams
from benchmark.detect.photo_rois import photo_levels


def prepare(image_dn: np.ndarray, black_level: float, saturation_dn: float | None, fast: bool,
            params: DetectParams, aspect: float = 1.0) -> Frame:
    """The :class:`Frame` of an image: its kind, grey values, background, noise and threshold,
    and (a raw frame's) saturation level where none is given.  ``fast``: a big mono raw frame
    takes the regions path, and a big photo has its maps made in regions of interest only
    (:mod:`~benchmark.detect.photo_rois`; ``aspect`` = fy / fx sets how far apart a blob's
    pieces may be)."""
    raw = np.asarray(image_dn)
    mono = raw.ndim == 2 or (raw.ndim == 3 and raw.shape[2] == 1)
    # 8-bit images are photos (JPEG, an ISP's tone curve), the rest raw frames (linear DN)
    photo = raw.dtype == np.uint8
    regions = fast and mono and not photo and raw.shape[0] * raw.shape[1] >= params.roi_min_pixels
    if regions:
        fr = _regions_frame(raw, black_level)
    else:
        smooth = None
        if photo and black_level == 0:
            img, smooth = gray_smoothed(raw, params.photo_blur)
        else:
            img = to_gray(raw)
        if black_level != 0 or np.shares_memory(img, raw):   # (x − 0 is x: no copy for it)
            img, smooth = img - np.float32(black_level), None
        fr = Frame(raw, black_level, photo, False, *img.shape, img=img, smooth=smooth)
    fr.saturation_dn = saturation_dn
    if saturation_dn is None and not photo:
        fr.saturation_dn = (raw_saturation(fr.src, fr.top) if regions
                            else raw_saturation(raw if raw.ndim == 2 else raw[..., min(1, raw.shape[2] - 1)]))
    if photo:


        if not (fast and fr.H * fr.W >= params.roi_min_pixels and photo_levels(fr, aspect, params)):
            _photo_levels(fr, params)
    else:
        _raw_levels(fr, params)
    fr.peak_min = fr.bg + params.peak_factor * (fr.thr - fr.bg)
    return fr


def _regions_frame(raw: np.ndarray, black_level: float) -> Frame:
    # the big mono frame stays as it is; grey values (float32, black subtracted) are made only
    # for the samples and regions that need them
    src = raw if raw.ndim == 2 else raw[..., 0]
    cv_ok = src.dtype in (np.uint8, np.int8, np.uint16, np.int16, np.int32, np.float32, np.float64)
    top = float(cv2.minMaxLoc(src)[1]) if (cv_ok and src.size) else float(src.max())
    return Frame(raw, black_level, False, True, *src.shape, src=src, top=top)
