"""The lens's point-spread function: a sharp core and wide tails (veiling glare).

A phone lens does not put all of a point's light in one pixel: most lands in a small core, and a
fraction spreads far (scatter in the glass and the coatings, reflections between the elements).
Around a bright, over-exposed bulb the tails make a wide glow that is far above the background
while the bulb's own disk is clipped: the regime of real photos of LED rigs.

The PSF (radially symmetric, the same over the frame) is, in pixels of the camera file,

    PSF(r) = (1 − a) · N(r; σ) + a · K(r),   K(r) ∝ (1 + (r / r_c)²)^(−n/2) for r ≤ R, 0 beyond,

N a normalised Gaussian core (σ = 0: a delta), K the glare tail normalised to 1 on the disk of
radius R (a power law of exponent n beyond r_c; n ≤ 2 carries most of its light far out, hence
the support R).  Both parts are normalised: the PSF moves light, it neither makes nor loses any
(except what it spreads beyond the frame's edge).

**Where it acts.**  The lens spreads the light of every instant; the rolling shutter then weights
what a pixel receives by its *own* line's exposure window.  So the PSF applies to each emitter's
unmodulated radiance layer (and the ambient one) before the frame is composed, not to the
composed frame: the glow then carries the stripes of the lines it falls on, as in real photos
(convolving the composed, striped frame would give a glow that averages the core's lines and
has no stripes of its own).  :func:`apply_to_layers` does that once per pose (every frame of a
pose shares its layers); it is a no-op without optics, so scenes without ``camera.optics`` render
byte-identically.

The model (:class:`Optics`, ``camera.optics`` in a scene or camera file; off by default)::

    optics:
      psf:
        core_sigma_px: 0.8        # σ of the core (px)
        glare_fraction: 0.1       # a
        glare_scale_px: 3.0       # r_c
        glare_exponent: 3.0       # n
        glare_radius_px: 400      # R"""
from __future__ import annotations

import math

import numpy as np

from benchmark.scene.optics import Optics, Psf


def psf_kernel(psf: Psf, scale: float = 1.0) -> np.ndarray | None:
    """The PSF sampled on the pixel grid of a render at ``scale`` (lengths scale with it: the
    PSF is a property of the image plane), odd-sized, summing to 1; None when it is a delta."""
    s = float(scale)
    sig = psf.core_sigma_px * s
    a = psf.glare_fraction
    if a == 0 and sig < 0.05:
        return None
    R = max(int(math.ceil(psf.glare_radius_px * s)) if a > 0 else 0, int(math.ceil(4 * sig)), 1)
    yy, xx = np.mgrid[-R:R + 1, -R:R + 1].astype(np.float64)
    r2 = xx * xx + yy * yy
    if sig >= 0.05:
        core = np.exp(-0.5 * r2 / (sig * sig))
    else:
        core = (r2 == 0).astype(np.float64)
    ker = (1.0 - a) * core / core.sum()
    if a > 0:
        rc = psf.glare_scale_px * s
        tail = (1.0 + r2 / (rc * rc)) ** (-0.5 * psf.glare_exponent) * (r2 <= R * R)
        ker += a * tail / tail.sum()
    return ker


def convolve(image: np.ndarray, kernel: np.ndarray | None) -> np.ndarray:
    """``image`` ⊛ ``kernel`` (FFT), same size, zero outside the frame; float32, ≥ 0."""
    img = np.asarray(image, dtype=np.float32)
    if kernel is None or not img.any():
        return img.copy()
    from scipy.signal import fftconvolve

    out = fftconvolve(img.astype(np.float64), kernel, mode="same")
    return np.maximum(out, 0.0).astype(np.float32)


def _convolve_sparse(layer, kernel: np.ndarray):
    """A split render's sparse layer through the PSF, kept sparse: the binned bounce light
    convolved at its own resolution (the kernel resampled to it: bounce light is smooth), each
    direct-image window convolved on its own, grown by the kernel's reach (clipped to the frame)."""
    import cv2

    from benchmark.render import SparseLayer

    H, W = layer.shape
    f = layer.f
    if f > 1:
        R = kernel.shape[0] // 2
        rb = max(int(math.ceil(R / f)), 1)
        kb = cv2.resize(kernel, (2 * rb + 1, 2 * rb + 1), interpolation=cv2.INTER_AREA).astype(np.float64)
        kb = np.maximum(kb, 0.0)
        kb /= kb.sum()
        bounce = convolve(layer.bounce, kb)
    else:
        bounce = convolve(layer.bounce, kernel)
    R = kernel.shape[0] // 2
    tiles = []
    from scipy.signal import fftconvolve
    for x0, y0, t in layer.tiles:
        full = np.maximum(fftconvolve(t.astype(np.float64), kernel, mode="full"), 0.0)
        gx0, gy0 = x0 - R, y0 - R
        cx0, cy0 = max(gx0, 0), max(gy0, 0)
        cx1, cy1 = min(gx0 + full.shape[1], W), min(gy0 + full.shape[0], H)
        if cx1 > cx0 and cy1 > cy0:
            tiles.append((cx0, cy0, full[cy0 - gy0:cy1 - gy0, cx0 - gx0:cx1 - gx0].astype(np.float32)))
    return SparseLayer(bounce, f, layer.shape, tiles)


def apply_to_layers(layers, optics: Optics | None, scale: float = 1.0):
    """A pose's layers (:class:`benchmark.render.PoseLayers`) through the lens's PSF: every LED
    layer and the ambient one (see the module docstring).  The same object when there is no PSF."""
    kernel = psf_kernel(optics.psf, scale) if optics is not None else None
    if kernel is None:
        return layers
    from benchmark.render import LedLayers, PoseLayers, SparseLayer

    leds = layers.leds
    raw = getattr(leds, "_layers", None)
    if raw is None:
        raw = {i: leds[i] for i in leds}
    out = {i: (_convolve_sparse(v, kernel) if isinstance(v, SparseLayer) else convolve(v, kernel))
           for i, v in raw.items()}
    ambient = convolve(layers.ambient, kernel) if layers.has_ambient else layers.ambient
    return PoseLayers(pose_id=layers.pose_id, ambient=ambient, leds=LedLayers(out),
                      has_ambient=layers.has_ambient)
