"""The detector's tuning constants, as one frozen record (:class:`DetectParams`).

Each field is documented where it is used; the defaults are the values every figure in
``results/`` was made with.  Pass ``detect(..., params=DetectParams(roi_min_pixels=0))`` to try
another value without editing the code.
"""
from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class DetectParams:
    # thresholds (background.py, segment.py)
    k_sigma: float = 6.0               # a pixel is lit above background + k_sigma noise σ ...
    rel_threshold: float = 0.08        # ... or this fraction of (peak − background), whichever is more
    peak_factor: float = 1.5           # a blob's peak must rise this many times the threshold above background
    min_area: int = 3                  # px: smaller components are specks of noise
    max_components: int = 4000         # a frame's components beyond these (the largest kept) are dropped
    # the disk fit (diskfit.py, measure.py)
    fit_max_pixels: int = 6000         # larger blobs are fitted on a band around the edge only
    stripe_min_variation: float = 0.05  # line-gain variation (relative) above which a blob counts as striped
    edge_min_radius: float = 10.0      # blobs this big (px, smaller semi-axis) are fitted on edge bands
    edge_bands: tuple[float, ...] = (8.0, 3.0)   # half-widths (px) of the bands around the ellipse, pass by pass
    disk_level: float = 0.6            # a line's disk: its pixels above this fraction of its brightest
    halo: tuple[float, float] = (1.5, 6.0)   # px outside a clipped bulb's edge: the glow its profile comes from
    halo_lines: float = 0.7            # ... when this fraction of its lines or more are clipped
    halo_min: float = 0.1              # a blob lit this much (fraction) beyond its disk has a glow
    # the regions-of-interest path for big raw frames (segment.py)
    roi_min_pixels: int = 2_000_000    # mono frames this big are segmented in regions of interest only
    roi_factor: int = 8                # block size of the candidate search (block-max view)
    max_roi_components: int = 1500     # a busier block view: the whole frame is segmented instead
    bg_samples: float = 2.5e5          # background and noise from about this many pixels (regions path)
    # saturation (background.py)
    clip_min_pixels: int = 30          # an 8-bit photo's clipped plateau: at least this many pixels in its bin
    clip_spike: float = 5.0            # ... and this many times the pixels of the bins a little below it
    sat_margin: float = 0.06           # within this fraction of the clipped level (above black): clipped
    # photos (background.py)
    photo_blur: float = 1.0            # σ (px) of the smoothing a photo is segmented on
    bg_block: int = 64                 # px: a photo's background map, block by block (a 20th of the
                                       # photo's smaller side where that is more)
    bg_span: int = 5                   # blocks: a bulb narrower than half of this many is not background
    noise_lag: int = 4                 # px between the pixels whose differences give a photo's noise
    # the fixtures' shape (shapes.py): 'disk' (the disk fit) or 'any' (panels, linear fixtures,
    # rings: each line's coverage, no shape model)
    shape_model: str = "disk"


DEFAULT_PARAMS = DetectParams()


def detect_params(scene) -> DetectParams:
    """The detector's settings for a scene: the disk fit for disks and rings (a ring's outer rim
    is an ellipse's, and the fit finds its centre, the hole's, to ~0.06 px rms on striped synthetic
    rings, where the line coverage errs by ~0.8 px along the stripes), no shape model for panels
    and linear fixtures (:mod:`benchmark.detect.shapes`; ``tests/test_led_shapes.py``)."""
    if scene.leds.shape.type in ("disk", "ring"):
        return DEFAULT_PARAMS
    return replace(DEFAULT_PARAMS, shape_model="any")
