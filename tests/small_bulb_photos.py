"""Photographs of small, clipped, frequency-modulated bulbs, made without occbench's renderer,
sensor or optics: the few-period decoder's test against what it has never seen.

The regime of real phone photos of a Luxapose-like rig (a Lumia 1020: 47 540 rows/s): a bulb of
20–40 px whose disk holds one to two stripe periods, heavily over-exposed so that its core clips,
inside a wide glow.  Made as a camera makes it:

* the bulb's unmodulated image is a disk (anti-aliased by 4 x 4 supersampling) convolved with a
  wide-tailed lens point-spread function, ``(1 − a)·Gaussian(σ) + a·K``, K ∝ (1 + (r/r_c)²)^(−n/2)
  on a disk of radius R, normalised (written here independently of benchmark.render.optics);
* the rolling shutter: pixel (row r) receives that image times the LED's waveform averaged over
  row r's exposure window (the waveform sampled finely in time here, not integrated
  analytically): the glow is striped with its own rows' phase, as in real photos;
* the LED's off state is a few per cent on, its edges rise in a few µs;
* sensor: shot noise (a full well of some thousands of e⁻), read noise, full-well clip with the
  excess blooming along the columns, a warm white LED's colour, the sRGB tone curve (or none:
  linear), 8-bit rounding, and JPEG (OpenCV, 4:2:0 chroma) at quality ~90;
* the photo either way round (stripes across rows or across columns).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.signal import fftconvolve

LUMIA_ROW_S = 1.0 / 47540.0
LUX_HZ = (2000.0, 2500.0, 3000.0, 3500.0, 4000.0)


@dataclass
class SmallBulb:
    gray: np.ndarray          # (H, W) float64 grey (Rec. 601) of the decoded JPEG, 0..255
    frequency_hz: float
    centre: tuple[float, float]
    radius_px: float          # the disk's
    axis: int                 # 0: stripes across rows, 1: across columns
    line_time_s: float
    clip: float               # the grey level of a clipped pixel
    line_weights: np.ndarray  # the waveform's exposure mean per line (rows, or columns when axis 1)
    srgb: bool                # the sRGB tone curve (else linear values)


def psf_kernel(sigma_px: float, fraction: float, r_c: float, n: float, radius: int) -> np.ndarray:
    yy, xx = np.mgrid[-radius:radius + 1, -radius:radius + 1].astype(float)
    r2 = xx * xx + yy * yy
    core = np.exp(-0.5 * r2 / sigma_px ** 2)
    tail = (1.0 + r2 / r_c ** 2) ** (-0.5 * n) * (r2 <= radius * radius)
    return (1 - fraction) * core / core.sum() + fraction * tail / tail.sum()


def line_weights(f: float, duty: float, phase: float, t: np.ndarray, exposure: float,
                 rise_s: float, floor: float, n_sub: int = 64) -> np.ndarray:
    tau = t[:, None] + (np.arange(n_sub) + 0.5)[None, :] / n_sub * exposure
    x = ((tau - phase) * f) % 1.0
    on = np.where(x < duty, 1.0 - np.exp(-(x / f) / rise_s), np.exp(-((x - duty) / f) / rise_s))
    return floor + (1.0 - floor) * on.mean(axis=1)


def small_bulb(g: np.random.Generator, f: float, *, periods: float, size: int = 160,
               line_time_s: float = LUMIA_ROW_S, overexpose: float | None = None,
               srgb: bool | None = None, jpeg_quality: int = 90,
               axis: int | None = None, modulated: bool = True) -> SmallBulb:
    """One bulb whose disk spans ``periods`` stripe periods of ``f``, in a ``size`` x ``size``
    crop (``modulated=False``: a steady lamp of the same mean light)."""
    period = 1.0 / (f * line_time_s)
    R = 0.5 * periods * period
    cu, cv = size / 2 + g.uniform(-4, 4), size / 2 + g.uniform(-4, 4)
    ss = 4
    yy, xx = np.mgrid[0:size * ss, 0:size * ss]
    disk = ((((xx + 0.5) / ss - 0.5 - cu) ** 2 + ((yy + 0.5) / ss - 0.5 - cv) ** 2) <= R * R)
    disk = disk.reshape(size, ss, size, ss).mean(axis=(1, 3))
    ker = psf_kernel(g.uniform(0.6, 1.2), g.uniform(0.05, 0.15), g.uniform(1.5, 4.0),
                     g.uniform(2.6, 3.4), size // 2)
    G = np.clip(fftconvolve(disk, ker, mode="same"), 0.0, None)
    exposure = g.uniform(1 / 20000, 1 / 8000)
    w = line_weights(f, g.uniform(0.4, 0.6), g.uniform(0, 1 / f),
                     g.uniform(0, 1) + np.arange(size) * line_time_s, exposure,
                     g.uniform(1e-6, 5e-6), g.uniform(0.0, 0.04))
    if not modulated:                                  # a steady lamp: its mean light in every line
        w = np.full_like(w, w.mean())
    over = g.uniform(3.0, 20.0) if overexpose is None else overexpose
    lin = over * G * w[:, None] + 1e-5                  # a dark room

    full_well = g.uniform(3000, 8000)
    e = g.poisson(np.clip(lin, 0, 50) * full_well).astype(float) + g.normal(0, 2.0, lin.shape)
    # full-well clip; the excess blooms up and down the columns (rows readout), leaky
    excess = np.maximum(e - full_well, 0.0)
    e = np.minimum(e, full_well) + 0.15 * cv2.GaussianBlur(excess, (1, 13), sigmaX=0.1, sigmaY=1.5)
    x = np.clip(e / full_well, 0.0, 1.0)
    tint = np.array([1.0, 0.96, 0.88])                 # a warm white LED, white-balanced (R, G, B)
    x = x[..., None] * tint
    srgb = bool(g.integers(2)) if srgb is None else srgb
    if srgb:
        # the sRGB tone curve (a linear toe, then a 1/2.4 power)
        x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
        top = 1.055 * tint ** (1 / 2.4) - 0.055
    else:
        top = tint
    rgb = np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)
    ax = int(g.integers(2)) if axis is None else axis
    if ax == 1:
        rgb = np.ascontiguousarray(rgb.transpose(1, 0, 2))
        cu, cv = cv, cu
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    assert ok
    dec = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    gray = cv2.cvtColor(dec, cv2.COLOR_BGR2GRAY).astype(float)
    clip = float(255.0 * (0.299 * top[0] + 0.587 * top[1] + 0.114 * top[2]))
    return SmallBulb(gray, float(f), (float(cu), float(cv)), float(R), ax, line_time_s, clip, w, srgb)
