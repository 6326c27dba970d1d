"""Small, clipped bulbs inside a striped glow (real phone photos of a Luxapose-like rig): the
few-period frequency estimator, the id rule, the core-and-glow line profile, pieces of one bulb,
the lens's PSF, and the Luxapose rig rendered through it."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from benchmark.detect.bulbs import glow_profile
from benchmark.detect.segment import _merge_pieces
from benchmark.world.occ import assign_frequency, decode_frequency_fit, fit_frequency
from benchmark.scene.optics import Optics, Psf
from benchmark.render.optics import apply_to_layers, convolve, psf_kernel

from small_bulb_photos import LUMIA_ROW_S, LUX_HZ, line_weights, small_bulb

LUX = np.asarray(LUX_HZ)


# ------------------------------------------------------------------------ the estimator alone
def _harmonic_profile(g, periods: float, noise: float):
    """A profile the model holds for exactly: level + three harmonics at random phases."""
    f = g.uniform(2000, 4000)
    n = int(round(periods / (f * LUMIA_ROW_S)))
    t = g.uniform(0, 1) + np.arange(n) * LUMIA_ROW_S
    p = g.uniform(0, 2 * np.pi, 3)
    a = g.uniform(0.3, 0.6)
    y = (1.0 + a * np.cos(2 * np.pi * f * t + p[0]) + 0.3 * a * np.cos(4 * np.pi * f * t + p[1])
         + 0.1 * a * np.cos(6 * np.pi * f * t + p[2]))
    return f, y + g.normal(0, noise, n)


@pytest.mark.parametrize("periods", [1.2, 1.5, 2.0])
def test_fit_frequency_is_unbiased_and_its_sigma_is_right(periods):
    """Monte Carlo over frequencies and phases: bias ≤ 0.5 %, and the reported σ is the spread
    of the estimates to 20 % (from 1.5 periods on; at 1.2 the likelihood has tails, so the
    robust spread is held to it and the tail beyond 3σ to a few per cent)."""
    g = np.random.default_rng(int(periods * 10))
    err, z = [], []
    for _ in range(200):
        f, y = _harmonic_profile(g, periods, 0.005)
        r = fit_frequency(y, None, LUMIA_ROW_S, (1500, 5000))
        err.append(r.frequency_hz / f - 1)
        z.append((r.frequency_hz - f) / r.frequency_sigma_hz)
    err, z = np.asarray(err), np.asarray(z)
    assert abs(np.mean(err)) <= 0.005 and abs(np.median(err)) <= 0.001, (np.mean(err), np.median(err))
    robust = 1.4826 * np.median(np.abs(z - np.median(z)))
    assert 0.8 <= robust <= 1.2, robust
    if periods >= 1.5:
        assert 0.8 <= np.std(z) <= 1.2, np.std(z)
    else:
        assert np.mean(np.abs(z) > 3) <= 0.04


def test_fit_frequency_on_exposure_averaged_square_waves():
    """The LED's own waveform (a square wave averaged over 1/20000-1/8000 s exposures, sampled
    finely, not through occ's integral), 1.5-2 periods: unbiased, σ never too small."""
    g = np.random.default_rng(3)
    err, z = [], []
    for _ in range(200):
        f = g.uniform(2000, 4000)
        n = int(round(g.uniform(1.5, 2.0) / (f * LUMIA_ROW_S)))
        y = line_weights(f, g.uniform(0.4, 0.6), g.uniform(0, 1 / f),
                         g.uniform(0, 1) + np.arange(n) * LUMIA_ROW_S, g.uniform(5e-5, 1.25e-4), 3e-6, 0.02)
        y = y + g.normal(0, 0.01, n)
        r = fit_frequency(y, None, LUMIA_ROW_S, (1500, 5000))
        err.append(r.frequency_hz / f - 1)
        z.append((r.frequency_hz - f) / r.frequency_sigma_hz)
    assert abs(np.mean(err)) <= 0.005 and np.percentile(np.abs(err), 99) < 0.05, np.mean(err)
    assert np.std(z) <= 1.2, np.std(z)


def test_assign_frequency_rule():
    c = [2000.0, 2500.0, 3000.0]
    assert assign_frequency(2510.0, 5.0, c) == 1                 # 2σ from 2500, 98σ nearer it
    assert assign_frequency(2520.0, 5.0, c) == -1                # 4σ: no listed frequency
    assert assign_frequency(2250.0, 100.0, c) == -1              # between two: neither
    assert assign_frequency(2300.0, 90.0, c) == -1               # nearer 2500, but not by 3σ
    assert assign_frequency(2450.0, 20.0, c) == 1
    assert assign_frequency(float("nan"), 5.0, c) == -1
    assert assign_frequency(3000.0, float("inf"), c) == -1


# ---------------------------------------------------------------- independent synthetic photos
def _decode_bulb(b, g, centre_px: float = 0.3):
    """The decoder as the detector runs it: the bulb's disk from a fit (here the truth, off by
    ``centre_px`` in each coordinate and 20 % in size: twice the detector's measured error),
    its region the filled hull of the lightly blurred crop above its background."""
    G = b.gray
    sat = G >= 0.94 * b.clip
    bg = float(np.median(np.r_[G[:4].ravel(), G[-4:].ravel(), G[:, :4].ravel(), G[:, -4:].ravel()]))
    m = (cv2.GaussianBlur(G - bg, (0, 0), 3.0) >= 1.5).astype(np.uint8)
    region = np.zeros(G.shape, np.uint8)
    cv2.fillConvexPoly(region, cv2.convexHull(cv2.findNonZero(m)), 1)
    c = np.asarray(b.centre) + g.normal(0, centre_px, 2)
    r = b.radius_px * (1 + g.normal(0, 0.2))
    gp = glow_profile(G, sat, (c[0], c[1], r, r, 0.0), b.axis, region=region.astype(bool),
                      tone=None)            # (as the detector calls it: no assumed tone curve)
    return decode_frequency_fit(gp.profile, gp.weights, b.line_time_s, LUX)


@pytest.mark.slow   # 22 s: renders; the synthetic bulb tests stay
def test_small_clipped_bulbs_decode():
    """Phone photos (sRGB, JPEG 90) of bulbs whose disk holds 1.2-2 stripe periods, clipped,
    in a wide striped glow, random frequency, phase, duty, exposure, PSF, over-exposure,
    position and orientation: ≥ 99 % right ids, none wrong, frequency bias ≤ 0.5 %."""
    g = np.random.default_rng(2014)
    right = wrong = 0
    err = []
    n = 200
    for _ in range(n):
        i = int(g.integers(len(LUX)))
        b = small_bulb(g, LUX[i], periods=g.uniform(1.2, 2.0), size=128, srgb=True)
        res = _decode_bulb(b, g)
        right += res.index == i
        wrong += res.index >= 0 and res.index != i
        if res.index == i:
            err.append(res.frequency_hz / LUX[i] - 1)
    assert wrong == 0
    assert right >= 0.99 * n, right
    assert abs(np.mean(err)) <= 0.005 and np.max(np.abs(err)) < 0.02, (np.mean(err), np.max(np.abs(err)))


def test_linear_photos_without_glow_never_get_a_wrong_id():
    """No tone curve: the glow sinks into the 8-bit black, and 1.2-2 periods are all there is;
    most bulbs still get their id (span of 2 periods or more), none a wrong one."""
    g = np.random.default_rng(7)
    right = wrong = 0
    for _ in range(100):
        i = int(g.integers(len(LUX)))
        b = small_bulb(g, LUX[i], periods=g.uniform(1.2, 2.0), size=128, srgb=False)
        res = _decode_bulb(b, g)
        right += res.index == i
        wrong += res.index >= 0 and res.index != i
    assert wrong == 0 and right >= 85, (right, wrong)


def test_glow_profile_is_the_line_weights():
    """The profile, in light, is the waveform's exposure mean per line (up to scale) well beyond
    the clipped core: correlation (weighted by the profile's own weights) > 0.99 over more than
    three times the core's lines."""
    g = np.random.default_rng(11)
    b = small_bulb(g, 3000.0, periods=1.5, size=128, srgb=True, overexpose=10.0, axis=0)
    gp = glow_profile(b.gray, b.gray >= 0.94 * b.clip, (*b.centre, b.radius_px, b.radius_px, 0.0), 0,
                      tone="srgb")
    ok = gp.weights > 0
    assert ok.sum() > 3 * 2 * b.radius_px
    c = np.cov(gp.profile[ok], b.line_weights[ok], aweights=gp.weights[ok])
    assert c[0, 1] / math.sqrt(c[0, 0] * c[1, 1]) > 0.99


def test_unmodulated_bulbs_and_windows_get_no_id():
    """A steady lamp (the same small clipped bulb and glow, its light constant) and a window's
    pane with a frame bar across it (about one period of 3 kHz): no id."""
    g = np.random.default_rng(5)
    for _ in range(20):
        b = small_bulb(g, 3000.0, periods=1.5, size=128, srgb=True, modulated=False)
        assert _decode_bulb(b, g).index == -1
    win = np.full((128, 128), 3.0)
    win[20:108, 20:108] = 200.0
    win[58:74, 20:108] = 20.0
    win = np.round(cv2.GaussianBlur(win, (0, 0), 1.5) + g.normal(0, 0.7, win.shape))
    gp = glow_profile(win, win >= 240, (64, 64, 44, 44, 0.0), 0, tone="srgb")
    assert decode_frequency_fit(gp.profile, gp.weights, LUMIA_ROW_S, LUX).index == -1


# ------------------------------------------------------------------------- pieces of one bulb
def _striped_ellipse(shape, cu, cv, a, b, period, floor=0.0):
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    inside = ((xx - cu) / a) ** 2 + ((yy - cv) / b) ** 2 <= 1.0
    w = np.where((yy % period) < period / 2, 1.0, floor)
    return inside * w * 200.0


def _groups(img, threshold, max_gap):
    mask = (img > threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    return _merge_pieces(stats[1:], 1.0, max_gap, img, threshold), n - 1


def test_an_elongated_striped_bulb_is_one_blob():
    """A bulb three times as long across its stripes as wide (seen obliquely, a tube), cut into
    bands by dark stripes: one group (the disk-sized rule alone leaves it in pieces)."""
    img = _striped_ellipse((400, 200), 100, 200, 30, 90, period=24)
    groups, n = _groups(img, 20, 24)
    assert n >= 6 and len(groups) == 1


def test_a_bulb_and_its_glow_bands_are_one_blob():
    """A clipped disk with glow bands beyond its dark stripes, above and below (dimmer, wider):
    one group."""
    img = _striped_ellipse((300, 300), 150, 150, 40, 40, period=20)
    yy, xx = np.mgrid[0:300, 0:300]
    glow = 60.0 * np.exp(-np.maximum(np.hypot(xx - 150, yy - 150) - 40, 0) / 15.0)
    img = np.maximum(img, glow * ((yy % 20) < 10) * (np.hypot(xx - 150, yy - 150) > 40))
    groups, n = _groups(img, 20, 20)
    assert n >= 3 and len(groups) == 1


def test_two_bulbs_facing_with_their_caps_stay_two():
    """Two equal disks stacked across the stripes, a dark stripe's width apart: two groups."""
    img = _striped_ellipse((300, 200), 100, 80, 40, 40, period=20) + \
        _striped_ellipse((300, 200), 100, 80 + 80 + 8, 40, 40, period=20)
    groups, _ = _groups(img, 20, 20)
    assert len(groups) == 2


# ------------------------------------------------------------------------------------ optics
def test_psf_kernel_is_normalised_and_scales():
    p = Psf(core_sigma_px=0.8, glare_fraction=0.3, glare_scale_px=5.0, glare_exponent=3.0,
            glare_radius_px=100)
    k1, k2 = psf_kernel(p, 1.0), psf_kernel(p, 0.5)
    assert k1.sum() == pytest.approx(1.0, abs=1e-12) and k2.sum() == pytest.approx(1.0, abs=1e-12)
    assert k1.shape == (201, 201) and k2.shape == (101, 101)
    assert psf_kernel(Psf(), 1.0) is None                       # a delta: nothing to do
    # the light beyond 4 px: the glare's, as the exact radial integral of K puts it,
    # ∫ 2πr (1 + r²/c²)^(−3/2) dr = 2πc² (1 − (1 + r²/c²)^(−1/2))
    yy, xx = np.mgrid[-100:101, -100:101]
    q = lambda r: 1 - (1 + r * r / 25.0) ** -0.5         # noqa: E731
    assert k1[np.hypot(xx, yy) > 4].sum() == pytest.approx(0.3 * (q(100) - q(4)) / q(100), abs=0.005)


def test_glow_carries_the_stripes_of_its_own_lines():
    """The PSF applies to each layer before the rolling shutter weights the lines: a glow pixel
    far above a one-line-tall source is modulated by its own line's weight; convolving the
    composed (striped) frame instead would weight it by the source's line."""
    from benchmark.render import PoseLayers
    H = W = 64
    src = np.zeros((H, W), np.float32)
    src[32, 32] = 1000.0
    layers = PoseLayers(0, np.zeros((H, W), np.float32), {0: src}, has_ambient=False)
    opt = Optics(psf=Psf(glare_fraction=0.5, glare_scale_px=4.0, glare_exponent=3.0, glare_radius_px=30))
    out = apply_to_layers(layers, opt, 1.0)
    w = np.where(np.arange(H) % 2 == 0, 1.0, 0.0)             # even lines lit, odd dark
    frame = out.leds[0] * w[:, None]
    assert frame[21, 32] == 0.0 and frame[20, 32] > 0
    wrong = convolve(src * w[:, None], psf_kernel(opt.psf))
    assert wrong[21, 32] > 0.1 * wrong[20, 32]                  # the stripes washed out
    assert apply_to_layers(layers, None, 1.0) is layers
    assert math.isclose(float(out.leds[0].sum()), 1000.0, rel_tol=1e-3)


def test_scenes_without_optics_dump_as_before():
    from benchmark.scene import load_scene
    for name in ("ci-small", "paper-exp"):
        assert "optics" not in load_scene(f"scenes/{name}.yaml").to_dict()["camera"]


def test_lumia_camera_and_luxapose_rig():
    from benchmark.run.plan import scene_camera
    from benchmark.scene import camera_preset, load_scene
    cam = camera_preset("lumia-1020-rear")
    assert cam["focal_length_mm"] / cam["pixel_size_mm"][0] == pytest.approx(5620, abs=0.5)
    assert 1.0 / cam["sensor"]["row_time_s"] == pytest.approx(47540, rel=1e-4)
    assert cam["sensor"]["exposure_s"] < 1 / 8000
    s = load_scene("scenes/luxapose-rig.yaml")
    w, l = 28 * 0.0254, 29 * 0.0254
    xy = s.led_positions()[:, :2] - 1.5
    expect = {2000: (-w / 2, l / 2), 2500: (w / 2, l / 2), 3000: (w / 2, -l / 2),
              3500: (-w / 2, -l / 2), 4000: (0.0, 0.0)}
    for f, p in zip(s.leds.modulation.frequencies_hz, xy):
        assert p == pytest.approx(expect[int(f)], abs=2e-4)
    assert s.leds.height_m == 2.46 and scene_camera(s).fx == pytest.approx(5620)


@pytest.mark.slow   # 15 s: a render
def test_rendered_rig_is_in_the_regime_and_decodes():
    """One photo of the rig (full resolution, through the PSF): every bulb a clipped core of
    50-300 px inside a glow above 5 % of the peak 60 px across or more; `detect` gives every bulb
    its id (from its core and glow: the disk alone spans under a period), frequency within 0.5 %."""
    from benchmark import detect as D
    from benchmark.core.frames import LedMap
    from benchmark.run.plan import plan, scene_camera
    from benchmark.run.rendering import render_pose_frames
    from benchmark.scene import load_scene
    from benchmark.sensor import decode
    s = load_scene("scenes/luxapose-rig.yaml")
    fr = [f for f in plan(s) if f.pose.pose_id == 0][:1]
    img = decode(next(iter(render_pose_frames(s, fr[0].pose, fr).values())))
    cam = scene_camera(s)
    P = s.led_positions()
    uv = cam.project(P, fr[0].pose.R_wc, fr[0].pose.C)
    freqs = np.asarray(s.leds.modulation.frequencies_hz)
    gray = D.to_gray(img).astype(float)
    det = D.detect(img, cam, LedMap(ids=np.arange(5), positions=P, radius_m=np.full(5, 0.003),
                                    frequency_hz=freqs), mode="decoded")
    assert len(det) == 5
    for j in range(5):
        i = int(np.argmin(np.hypot(uv[:, 0] - det.u[j], uv[:, 1] - det.v[j])))
        x0, y0 = int(det.u[j]) - 110, int(det.v[j]) - 110
        crop = gray[y0:y0 + 220, x0:x0 + 220]
        assert 50 <= (crop >= 0.94 * crop.max()).sum() <= 300
        bright = cv2.GaussianBlur(crop, (0, 0), 1.5) >= 0.05 * crop.max()
        assert np.ptp(np.nonzero(bright)[1]) >= 60
        assert det.led_id[j] == i and abs(det.frequency_hz[j] / freqs[i] - 1) <= 0.005, (i, det.led_id[j], det.frequency_hz[j])
