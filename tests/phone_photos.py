"""Photographs of frequency-modulated LEDs as a real phone takes them, made without occbench's
renderer or sensor: the decoder's test against what it has never seen.

The model follows what rolling-shutter photographs of Luxapose-style bulbs show (MobiCom 2014's
test rig: five LEDs at 2, 2.5, 3, 3.5 and 4 kHz; a Lumia 1020 reads a line every 21 µs):

* bulbs are not flat disks: a bright core fading towards the rim, a glow around them (lens flare
  and the diffuser), and a driver that never quite switches off (a floor of a few per cent) and
  switches with a finite rise time;
* line ``r`` sees the waveform's mean over its exposure ``[t0 + r·row_time, … + exposure]``; the
  glow around a bulb is the same light, so it is striped too;
* over-exposure: the bright stripes clip at 255, and blooming smears them along the readout;
* the phone's ISP: tone curve, sharpening (unsharp mask with overshoot), noise, and JPEG at phone
  qualities with 4:2:0 chroma (OpenCV's default);
* a dim room around the bulbs, and the photo either way round (portrait photos have their stripes
  across columns);
* optionally a window (``window=k``): a large bright pane, unmodulated, k times as bright as the
  bulbs' cores (linear, before clipping), with a frame dividing it into four panes, a sky
  gradient and soft edges; the bulbs keep clear of it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

LUXAPOSE_HZ = (2000.0, 2500.0, 3000.0, 3500.0, 4000.0)


@dataclass
class Photo:
    image: np.ndarray                  # (H, W, 3) uint8 RGB, as decoded from the JPEG
    jpeg: bytes
    centres: dict[int, tuple[float, float]]   # led index → (u, v) of the bulb's centre
    frequency_hz: dict[int, float]
    row_time_s: float
    transposed: bool                   # stripes across columns
    radii_px: dict[int, float] = field(default_factory=dict)
    window_px: tuple[float, float, float, float] | None = None   # (x0, y0, x1, y1) in the image


def _line_weight(f, duty, phase, t_lines, exposure, rise_s, floor, n_sub=48):
    """Mean over each line's exposure of a square wave with finite rise time and an off-floor."""
    tau = t_lines[:, None] + (np.arange(n_sub) + 0.5)[None, :] / n_sub * exposure
    x = ((tau - phase) * f) % 1.0
    # on during [0, duty): the edges are first-order low-passed (rise time ``rise_s``)
    t_on = x / f
    t_off = (x - duty) / f
    on = np.where(x < duty, 1.0 - np.exp(-t_on / rise_s), np.exp(-t_off / rise_s))
    return floor + (1.0 - floor) * on.mean(axis=1)


def _window_box(seed: int, W: int, H: int) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) of the window, from its own generator (the bulbs' draws stay as they are)."""
    g = np.random.default_rng([seed, 17])
    w, h = g.uniform(0.2, 0.3) * W, g.uniform(0.3, 0.45) * H
    x0, y0 = g.uniform(0.02 * W, 0.98 * W - w), g.uniform(0.02 * H, 0.98 * H - h)
    return float(x0), float(y0), float(x0 + w), float(y0 + h)


def _clear_of(box, cu: float, cv: float, margin: float) -> bool:
    x0, y0, x1, y1 = box
    return cu < x0 - margin or cu > x1 + margin or cv < y0 - margin or cv > y1 + margin


def _window_light(box, xx: np.ndarray, yy: np.ndarray) -> np.ndarray:
    """Relative light of the window: 1 at its brightest; panes (a sky gradient, a little texture)
    with a dark frame between them, edges softened by the lens (about 2 px)."""
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    inside = (xx >= x0) & (xx < x1) & (yy >= y0) & (yy < y1)
    bar = 0.04 * min(w, h)
    frame = (np.abs(xx - 0.5 * (x0 + x1)) < bar / 2) | (np.abs(yy - 0.5 * (y0 + y1)) < bar / 2)
    sky = 1.0 - 0.25 * (yy - y0) / h + 0.05 * np.sin(xx / 23.0) * np.cos(yy / 37.0)
    light = np.where(inside & ~frame, sky, np.where(inside, 0.03, 0.0))
    return cv2.GaussianBlur(light, (0, 0), 2.0)


def _bulb_box(cu: float, cv: float, reach: float, H: int, W: int) -> tuple[slice, slice]:
    """The image rows and columns within ``reach`` px of a bulb's centre."""
    return (slice(max(int(cv - reach), 0), min(int(cv + reach) + 1, H)),
            slice(max(int(cu - reach), 0), min(int(cu + reach) + 1, W)))


def _add_bulb(lin, box, xx, yy, cu, cv, r, aspect, rot, glow_px, light) -> None:
    """A bulb at (cu, cv), radius r (px), seen a little off-axis (``aspect``, turned by ``rot``):
    a soft-edged disk (about a pixel of anti-aliasing and lens blur) with a bright core and a glow
    ``glow_px`` long, times ``light`` (per line: the modulation, and the exposure), added into
    ``lin`` on ``box``."""
    dx, dy = xx[box] - cu, yy[box] - cv
    xr = np.cos(rot) * dx + np.sin(rot) * dy
    yr = (-np.sin(rot) * dx + np.cos(rot) * dy) / aspect
    rho = np.hypot(xr, yr) / r
    edge = np.clip((1.0 - rho) * r + 0.5, 0.0, 1.0)
    core = 0.55 + 0.45 * np.exp(-(rho / 0.55) ** 2)
    bulb = edge * core
    glow = 0.08 * np.exp(-np.maximum(rho - 1.0, 0.0) * r / glow_px) * (rho > 1)
    lin[box] += (bulb + glow) * light


def _room(xx, yy, W):
    """A dim room: a smooth gradient and some texture, unmodulated."""
    return np.clip(0.02 + 0.03 * (xx / W) + 0.02 * np.sin(yy / 97.0) * np.cos(xx / 131.0), 0, None)


def _isp(lin, noise, tint_scale) -> np.ndarray:
    """Linear light (1 = clipping) → a phone's 8-bit RGB: blooming along the readout (columns of
    the sensor), clipping, ``noise``, a tone curve, sharpening (overshoot at edges, stripes
    included) and a warm white balance."""
    over = np.maximum(lin - 1.0, 0.0)
    lin = np.minimum(lin, 1.0) + cv2.GaussianBlur(over, (1, 13), sigmaX=0.1, sigmaY=2.0) * 0.3
    lin += noise
    lin = np.clip(lin, 0.0, 1.0)
    tone = lin ** (1 / 2.2)
    blur = cv2.GaussianBlur(tone, (0, 0), 1.2)
    tone = np.clip(tone + 0.6 * (tone - blur), 0.0, 1.0)
    tint = np.array([1.0, 0.97, 0.9]) * tint_scale   # warm white LEDs
    return np.clip(np.round(tone[..., None] * tint[None, None, :] * 255.0), 0, 255).astype(np.uint8)


def phone_photo(seed: int, *, width: int = 2016, height: int = 1512, row_time_s: float = 21e-6,
                freqs=LUXAPOSE_HZ, min_periods: float = 3.0, overexpose: float = 3.0,
                jpeg_quality: int | None = None, transpose: bool | None = None,
                room: bool = True, window: float = 0.0) -> Photo:
    g = np.random.default_rng(seed)
    if transpose is None:
        transpose = bool(g.integers(2))
    if jpeg_quality is None:
        jpeg_quality = int(g.integers(70, 96))
    # sensor frame: lines are rows of the (landscape) sensor
    H, W = height, width
    exposure = float(g.uniform(0.15, 0.45)) / max(freqs)   # shorter than the fastest half-period
    t0 = float(g.uniform(0, 1))
    t_lines = t0 + np.arange(H) * row_time_s
    lin = np.zeros((H, W), np.float64)
    yy, xx = np.mgrid[0:H, 0:W]
    centres, radii = {}, {}
    win = _window_box(seed, W, H) if window > 0 else None
    # bulbs at spread-out places, each big enough for min_periods stripe periods of its frequency
    placed = []
    for i, f in enumerate(freqs):
        period_lines = 1.0 / (f * row_time_s)
        r_min = 0.5 * min_periods * period_lines
        r = float(g.uniform(r_min, max(1.6 * r_min, 60.0)))
        for _ in range(200):
            cu, cv = g.uniform(r + 40, W - r - 40), g.uniform(r + 40, H - r - 40)
            if (all(np.hypot(cu - pu, cv - pv) > r + pr + 60 for pu, pv, pr in placed)
                    and (win is None or _clear_of(win, cu, cv, r + 40))):
                break
        placed.append((cu, cv, r))
        centres[i], radii[i] = (float(cu), float(cv)), r
        aspect = float(g.uniform(0.85, 1.0))           # seen a little off-axis
        rot = float(g.uniform(0, np.pi))
        glow_px = float(g.uniform(4, 15))
        # the bulb's light beyond 26 glow lengths is below 1e-12: the box around it holds the rest
        box = _bulb_box(cu, cv, r + 26.0 * glow_px, H, W)
        w = _line_weight(f, float(g.uniform(0.35, 0.65)), float(g.uniform(0, 1 / f)), t_lines,
                         exposure, float(g.uniform(2e-6, 1.5e-5)), float(g.uniform(0.0, 0.06)))
        _add_bulb(lin, box, xx, yy, cu, cv, r, aspect, rot, glow_px,
                  w[box[0], None] * overexpose * float(g.uniform(0.7, 1.3)))
    if win is not None:
        lin += _window_light(win, xx, yy) * window * overexpose
    if room:
        lin += _room(xx, yy, W)
    noise = g.normal(0.0, 0.004, lin.shape)
    rgb = _isp(lin, noise, float(g.uniform(0.95, 1.0)))
    if transpose:
        rgb = np.ascontiguousarray(np.transpose(rgb, (1, 0, 2)))
        centres = {i: (v, u) for i, (u, v) in centres.items()}
        win = None if win is None else (win[1], win[0], win[3], win[2])
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    assert ok
    img = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return Photo(img, buf.tobytes(), centres, {i: float(f) for i, f in enumerate(freqs)},
                 row_time_s, transpose, radii, win)


def pose_photo(camera, R_wc, C, positions, freqs, seed: int, *, radius_px: float = 20.0,
               overexpose: float = 2.0, noise: float = 0.004, noise_seed: int = 0,
               jpeg_quality: int = 92, room: bool = True) -> Photo:
    """A photo that ``camera`` (its lines are rows) takes from the pose (R_wc, C) of LEDs at
    ``positions`` (world, m) modulated at ``freqs``: each bulb drawn as :func:`phone_photo` draws
    them (a disk of ``radius_px`` seen face on, its core, glow and stripes), centred where the
    camera projects the LED (a disk's perspective shift, some hundredths of a pixel, left out: the
    centres are exact).  The noise (σ ``noise``, linear) comes from (seed, noise_seed), the rest
    from ``seed`` alone, so that photos of one seed differ by their noise only."""
    g = np.random.default_rng(seed)
    H, W = camera.height, camera.width
    row_time = camera.row_time_s
    exposure = float(g.uniform(0.15, 0.45)) / max(freqs)
    t_lines = float(g.uniform(0, 1)) + np.arange(H) * row_time
    lin = np.zeros((H, W), np.float64)
    yy, xx = np.mgrid[0:H, 0:W]
    uv = camera.project(np.asarray(positions, dtype=float), R_wc, C)
    centres, radii = {}, {}
    for i, ((cu, cv), f) in enumerate(zip(uv, freqs)):
        glow_px = float(g.uniform(4, 10))
        box = _bulb_box(cu, cv, radius_px + 26.0 * glow_px, H, W)
        w = _line_weight(f, float(g.uniform(0.4, 0.6)), float(g.uniform(0, 1 / f)), t_lines,
                         exposure, float(g.uniform(2e-6, 1e-5)), float(g.uniform(0.0, 0.04)))
        _add_bulb(lin, box, xx, yy, cu, cv, radius_px, 1.0, 0.0, glow_px,
                  w[box[0], None] * overexpose * float(g.uniform(0.9, 1.1)))
        centres[i], radii[i] = (float(cu), float(cv)), radius_px
    if room:
        lin += _room(xx, yy, W)
    rgb = _isp(lin, np.random.default_rng([seed, noise_seed, 1]).normal(0.0, noise, lin.shape),
               float(g.uniform(0.95, 1.0)))
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    assert ok
    img = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return Photo(img, buf.tobytes(), centres, {i: float(f) for i, f in enumerate(freqs)},
                 row_time, False, radii)
