"""The detector on fixtures that are not disks (``shape_model == 'any'``: panels, linear fixtures),
on synthetic frames built here in numpy alone, for the camera of ``scenes/office-panels.yaml`` as
it is rendered (306 x 408 px, lines read along the columns, 80 us apart, 50 us exposure) and its
LEDs' frequencies.

Each frame holds yawed square-ish panels (45 to 75 px, as the preset's panels are) and panels cut
by the frame edge: each pixel is the panel's exact covered fraction (supersampled) times the LED's
square wave averaged over that column's exposure, over a background lit by a desk lamp (steady,
or flickering at 100 or 120 Hz at full depth: (1 - cos)/2 of the mains cycle, averaged over the
exposure), with Gaussian noise.  The known answers: which LED each panel is, and each panel's
exact image centroid.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from benchmark import detect as D
from benchmark.core.frames import LedMap
from benchmark.world.geometry import led_map
from benchmark.detect.params import detect_params
from benchmark.run.plan import scene_camera
from benchmark.scene import load_scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = load_scene(os.path.join(ROOT, "scenes", "office-panels.yaml"))
CAM = scene_camera(SCENE)
H, W, LINE = CAM.height, CAM.width, CAM.row_time_s
EXPOSURE = SCENE.camera.sensor.exposure_s
FREQS = np.asarray(led_map(SCENE).frequency_hz, float)
LEDS = LedMap(np.arange(len(FREQS)), np.zeros((len(FREQS), 3)), np.full(len(FREQS), 0.4), FREQS)
PARAMS = detect_params(SCENE)
LEVEL = 60.0          # DN: a panel's lit level (the preset's frames: 45 to 120 DN)
SIGMA = 3.0           # DN: the noise (the preset's dark ceiling: ~3.5 DN)


def coverage(cx, cy, w, h, yaw, ss=6):
    """(box (y0, x0), covered fraction of each pixel of it) of a w x h rectangle turned by yaw."""
    r = int(np.ceil(0.5 * np.hypot(w, h))) + 2
    x0, y0 = int(cx) - r, int(cy) - r
    o = (np.arange(ss) + 0.5) / ss - 0.5
    yy, xx = np.mgrid[y0:y0 + 2 * r, x0:x0 + 2 * r]
    X = xx[..., None, None] + o[None, None, None, :] - cx
    Y = yy[..., None, None] + o[None, None, :, None] - cy
    c, s = np.cos(yaw), np.sin(yaw)
    inside = (np.abs(c * X + s * Y) <= w / 2) & (np.abs(-s * X + c * Y) <= h / 2)
    return (y0, x0), inside.mean((2, 3))


def square_exposed(f, t0, duty=0.5, n=64):
    """A square wave of frequency f (lit the first ``duty`` of each period), averaged over each
    line's exposure [t0, t0 + EXPOSURE]."""
    t = t0[:, None] + (np.arange(n) + 0.5) / n * EXPOSURE
    return ((t * f) % 1.0 < duty).mean(1)


def panel_frame(panels, flicker_hz, rng, lamp=0.2 * LEVEL, bg=5.0):
    """(image DN above black, exact centroid of each panel's visible part).  ``panels``: (cx, cy,
    w, h, yaw, led, phase_s); ``lamp``: the lamp's light on the background at its brightest (its
    mean when steady: half of that, as flickering)."""
    t0 = np.arange(W) * LINE                                  # each column's exposure start
    yy, xx = np.mgrid[0:H, 0:W]
    glow = lamp * np.exp(-((xx - 0.6 * W) ** 2 + (yy - 0.5 * H) ** 2) / (2 * (0.4 * W) ** 2))
    mains = (np.full(W, 0.5) if flicker_hz is None
             else 0.5 - 0.5 * np.sinc(flicker_hz * EXPOSURE)
             * np.cos(2 * np.pi * flicker_hz * (t0 + EXPOSURE / 2)))
    img = bg + glow * mains[None, :]
    centres = []
    for cx, cy, w, h, yaw, led, phase in panels:
        (y0, x0), cov = coverage(cx, cy, w, h, yaw)
        full = np.zeros((H, W))
        ys, xs = slice(max(y0, 0), min(y0 + cov.shape[0], H)), slice(max(x0, 0), min(x0 + cov.shape[1], W))
        full[ys, xs] = cov[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0]
        img = img * (1 - full) + full * LEVEL * square_exposed(FREQS[led], t0 + phase)[None, :]
        centres.append(np.array([(full * xx).sum(), (full * yy).sum()]) / full.sum())
    return img + rng.normal(0.0, SIGMA, img.shape), centres


def random_panels(rng):
    """Four whole panels (one per quadrant, four different LEDs) and two cut by the frame edge."""
    leds = rng.choice(len(FREQS), 6, replace=False)
    out = []
    spots = ((0.27, 0.22), (0.72, 0.25), (0.28, 0.74), (0.73, 0.76), (0.0, 0.5), (0.5, 1.0))
    for k, (cx, cy) in enumerate(spots):
        s = rng.uniform(45, 75)
        out.append((cx * W + rng.uniform(-12, 12), cy * H + rng.uniform(-12, 12), s,
                    s * rng.uniform(0.8, 1.0), rng.uniform(0, np.pi / 2), int(leds[k]), rng.uniform(0, 1e-3)))
    return out


def inside(p, u, v):
    """Whether (u, v) lies inside panel ``p``'s rectangle."""
    cx, cy, w, h, yaw = p[:5]
    c, s = np.cos(yaw), np.sin(yaw)
    return abs(c * (u - cx) + s * (v - cy)) <= w / 2 and abs(-s * (u - cx) + c * (v - cy)) <= h / 2


def decode_counts(flicker_hz, frames=25):
    """(whole panels, right ids among them, wrong ids on any blob, panels without exactly one
    blob): ``frames`` frames of :func:`random_panels`, the same panels and noise whatever the
    flicker."""
    whole = right = wrong = split = 0
    for k in range(frames):
        rng = np.random.default_rng([20261218, k])
        panels = random_panels(rng)
        img, _ = panel_frame(panels, flicker_hz, rng)
        d = D.detect(64.0 + img, CAM, LEDS, black_level=64.0, mode="decoded", params=PARAMS)
        for i, p in enumerate(panels):
            mine = [j for j in range(len(d)) if inside(p, d.u[j], d.v[j])]
            split += len(mine) != 1
            wrong += sum(1 for j in mine if d.led_id[j] >= 0 and d.led_id[j] != p[5])
            if i < 4:
                whole += 1
                right += len(mine) == 1 and d.led_id[mine[0]] == p[5]
        # a blob in no panel (the lamp's light) has no id
        wrong += sum(1 for j in range(len(d))
                     if d.led_id[j] >= 0 and not any(inside(p, d.u[j], d.v[j]) for p in panels))
    return whole, right, wrong, split


def test_the_office_panels_detector_has_no_shape_model():
    assert PARAMS.shape_model == "any" and LINE == pytest.approx(8e-5) and EXPOSURE == pytest.approx(5e-5)
    # the preset's frequency plan: stripes of 4 to 12.5 lines, all below half the line rate
    periods = 1.0 / (FREQS * LINE)
    assert periods.min() >= 3.9 and periods.max() <= 12.5


def check_decoding(frames):
    """≥ 99 % right ids on whole panels, no wrong id on any blob (a cut panel's id is right or
    −1), one blob per panel, steady or flickering, and at least as many right ids with the
    flicker as without."""
    got = {f: decode_counts(f, frames) for f in (None, 100.0, 120.0)}
    for f, (whole, right, wrong, split) in got.items():
        assert whole == 4 * frames and right >= 0.99 * whole, (f, got[f])
        assert wrong == 0 and split == 0, (f, got[f])
    assert got[100.0][1] >= got[None][1] and got[120.0][1] >= got[None][1]


def test_panels_decode_with_and_without_mains_flicker():
    """:func:`check_decoding` on 10 frames (40 whole panels and 20 cut ones each way; measured:
    every whole panel right, no wrong id); the lamp flickers at 100 or 120 Hz at full depth, its
    light on the background a fifth of the panels' at its brightest (about three times the
    preset's)."""
    check_decoding(10)


@pytest.mark.slow
def test_panels_decode_with_and_without_mains_flicker_many():
    """:func:`check_decoding` on 50 frames (200 whole panels each way)."""
    check_decoding(50)


# ------------------------------------------------------------------------------- the centre
def falloff():
    """The lens' cos^4 of each pixel's field angle (no distortion: 1 / (1 + r^2)^2)."""
    yy, xx = np.mgrid[0:H, 0:W]
    r2 = ((xx - CAM.K[0, 2]) / CAM.fx) ** 2 + ((yy - CAM.K[1, 2]) / CAM.fy) ** 2
    return 1.0 / (1.0 + r2) ** 2


def test_panel_centre_is_its_image_centroid_through_the_lens_falloff():
    """A 60 x 55 px panel near a corner and near the centre of the frame, dimmed by the lens'
    cos^4 falloff (1.6 to 1 across the corner panel), over 8 phases of the stripes of the
    lowest and the highest frequency: the detector's centre against the panel's exact image
    centroid (its covered area's; the renderer's, issue 18's check) is unbiased, mean within
    0.1 px per axis (measured: 0.011 px across the stripes, 0.034 px along), and within 0.3 px
    rms across the stripes (0.20: the outermost lines' coverage is not seen when they fall in a
    dark stripe) and 0.2 px along (0.13).  The intensity-weighted centroid, which the falloff
    pulls towards the frame's centre, is off by up to 2.4 px (more than 1 px asserted)."""
    F = falloff()
    yy, xx = np.mgrid[0:H, 0:W]
    err, pulled = [], []
    for k, (cx, cy) in enumerate(((60.3, 70.6), (150.5, 203.2))):
        for led in (0, len(FREQS) - 1):
            for phase in np.arange(8) * 1.25e-4:
                rng = np.random.default_rng([20261218, k, led, int(phase * 1e6)])
                (y0, x0), cov = coverage(cx, cy, 60.0, 55.0, 0.4)
                full = np.zeros((H, W))
                full[y0:y0 + cov.shape[0], x0:x0 + cov.shape[1]] = cov
                want = np.array([(full * xx).sum(), (full * yy).sum()]) / full.sum()
                wave = square_exposed(FREQS[led], np.arange(W) * LINE + phase)
                img = 5.0 + 2 * LEVEL * full * F * wave[None, :] + rng.normal(0.0, SIGMA, (H, W))
                d = D.detect(64.0 + img, CAM, LEDS, black_level=64.0, mode="decoded", params=PARAMS)
                assert len(d) == 1 and d.led_id[0] == led
                err.append((d.u[0] - want[0], d.v[0] - want[1]))
                lit = full * F
                pulled.append(np.hypot(*(np.array([(lit * xx).sum(), (lit * yy).sum()]) / lit.sum() - want)))
    e = np.array(err)
    assert np.all(np.abs(e.mean(0)) < 0.1), e.mean(0)
    rms = np.sqrt((e ** 2).mean(0))
    assert rms[0] < 0.3 and rms[1] < 0.2, rms
    assert max(pulled) > 1.0


# ---------------------------------------------------------------------------- linear fixtures
@pytest.mark.parametrize("period", [6.0, 12.5])
def test_a_linear_fixture_is_one_blob_at_any_yaw(period):
    """An 80 x 5 px linear fixture at yaws 0..165 degrees, its stripes 6 or 12.5 lines apart
    (across the rows here): one blob each way, its centre within 3 px of its exact centroid
    (the fixture's ends fall in dark stripes); the disk model's merging splits it at most yaws."""
    from benchmark.detect import DetectParams
    split_disk = 0
    for yaw in np.radians(np.arange(0, 180, 15)):
        (y0, x0), cov = coverage(150.3, 200.6, 80.0, 5.0, yaw)
        full = np.zeros((H, W))
        full[y0:y0 + cov.shape[0], x0:x0 + cov.shape[1]] = cov
        yy, xx = np.mgrid[0:H, 0:W]
        want = np.array([(full * xx).sum(), (full * yy).sum()]) / full.sum()
        gain = np.where(((np.arange(H) + 0.3) % period) < period / 2, 1.0, 0.03)
        img = 20.0 + 800.0 * full * gain[:, None]
        for model in ("any", "disk"):
            d = D.detect(img, CAM, LEDS, black_level=20.0, mode="oracle", expected={0: tuple(want)},
                         gate_px=30, params=DetectParams(shape_model=model))
            if model == "any":
                assert len(d) == 1 and np.hypot(d.u[0] - want[0], d.v[0] - want[1]) < 3.0, (yaw, len(d))
            else:
                split_disk += len(d) > 1
    assert split_disk >= 6


def test_unmodulated_panels_a_side_apart_stay_two_blobs():
    """Two steady 50 px panels, 50 px apart (a 1.2 m grid of 0.6 m panels), on a map without
    frequencies: the longest dark stripe is unknown, and the merging reaches half a piece's side
    (with the stripes' reach unbounded, 1.2 sides + 2 px, they merged into one; now half a side)."""
    from benchmark.detect import DetectParams
    full = np.zeros((H, W))
    for cx in (100.0, 200.0):
        (y0, x0), cov = coverage(cx, 200.0, 50.0, 50.0, np.radians(10.0))
        full[y0:y0 + cov.shape[0], x0:x0 + cov.shape[1]] += cov
    img = 20.0 + 600.0 * full + np.random.default_rng(3).normal(0.0, 2.0, full.shape)
    steady = LedMap(np.arange(2), np.zeros((2, 3)), np.full(2, 0.4), np.zeros(2))
    d = D.detect(img, CAM, steady, black_level=20.0, mode="oracle",
                 expected={0: (100.0, 200.0), 1: (200.0, 200.0)}, params=DetectParams(shape_model="any"))
    assert len(d) == 2 and sorted(d.led_id.tolist()) == [0, 1], len(d)


# ------------------------------------------------------------------- the preset, rendered
def footprint(scene, cam, pose, i, n=60):
    """LED i's outline in the image (4n points through the lens)."""
    from benchmark.core.camera import world_to_camera
    from benchmark.render import builder
    e = builder.emitters(scene)[i]
    hu, hv = scene.leds.shape.half_m
    u, nrm = np.asarray(e.u, float), np.asarray(e.normal, float)
    v = np.cross(nrm, u)
    t = np.linspace(-1, 1, n, endpoint=False)
    a = np.concatenate([t * hu, np.full(n, hu), -t * hu, np.full(n, -hu)])
    b = np.concatenate([np.full(n, -hv), t * hv, np.full(n, hv), -t * hv])
    return cam.project_cam(world_to_camera(np.asarray(e.center) + a[:, None] * u + b[:, None] * v,
                                           pose.R_wc, pose.C))


def in_polygon(P, x, y):
    """Even-odd rule."""
    px, py, qx, qy = P[:, 0], P[:, 1], np.roll(P[:, 0], -1), np.roll(P[:, 1], -1)
    return bool((((py > y) != (qy > y)) & (x < (qx - px) * (y - py) / (qy - py + 1e-300) + px)).sum() % 2)


@pytest.mark.slow
def test_rendered_office_panels_ids(tmp_path):
    """The preset's first three poses rendered (10 whole panels): each whole panel one blob with
    its own id; every id given (cut panels' too) on a blob whose centre is inside that LED's
    outline and nearest its projected centre; no blob in two outlines.  (Measured over all 20
    poses: 55 of 55 whole panels, 125 ids, none wrong.)"""
    pytest.importorskip("mitsuba")
    from benchmark.data.reader import open_dataset
    from benchmark.run import observe, rendering
    from benchmark.world import geometry as G
    rendering.render_dataset(SCENE, tmp_path / "op", progress=False, max_poses=3)
    ds = open_dataset(tmp_path / "op")
    det = observe.detect_frames(ds, mode="decoded", progress=False)
    _, lp = ds.truth()
    poses = {p.pose_id: p for p in G.poses(SCENE)}
    whole = 0
    for f in ds.frames.itertuples():
        pose, d, t = poses[f.pose_id], det[det.frame_id == f.frame_id], lp[lp.frame_id == f.frame_id]
        outl = {i: footprint(SCENE, CAM, pose, i) for i in range(len(FREQS))}
        for r in d.itertuples():
            home = [i for i, Pg in outl.items() if in_polygon(Pg, r.u_px, r.v_px)]
            assert len(home) <= 1
            if r.led_id >= 0:
                near = t.led_id.to_numpy()[np.argmin(np.hypot(t.u_px - r.u_px, t.v_px - r.v_px))]
                assert home == [r.led_id] and near == r.led_id, (f.frame_id, r)
        for i in t.led_id[t.visible == 1]:
            whole += 1
            assert (d.led_id == i).sum() == 1, (f.frame_id, i)
    assert whole == 10
