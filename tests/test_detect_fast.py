"""The fast detector (regions of interest from a block-max view, batched Jacobians, sampled
background) against the reference one (:func:`benchmark.detect.detect_reference`): the same blobs
and centroids, on frames of every kind the detector tests use, with the fast path forced on small
frames too (it normally starts at 2 MP)."""
from __future__ import annotations

import numpy as np
import pytest

from benchmark import detect as D
from benchmark import sensor as S
from benchmark.core.camera import Camera
from benchmark.core.frames import LedMap, phone_rotation
from benchmark.world.geometry import led_map, poses
from benchmark.scene import SCENES_DIR, _read_yaml, scene_from_dict
from benchmark.core.seeds import rng

from synthetic import disk_layer, projected_centres, scene_layers


def same(a, b, tol=1e-6, flux_rtol=1e-6):
    assert len(a) == len(b)
    ia, ib = np.lexsort((a.u, a.led_id)), np.lexsort((b.u, b.led_id))
    assert np.array_equal(a.led_id[ia], b.led_id[ib])
    assert np.allclose(a.u[ia], b.u[ib], atol=tol) and np.allclose(a.v[ia], b.v[ib], atol=tol)
    assert np.allclose(a.flux[ia], b.flux[ib], rtol=flux_rtol, atol=1e-6)
    assert np.array_equal(a.saturated[ia], b.saturated[ib])


@pytest.fixture
def rois_everywhere():
    """Parameters that put every mono raw frame on the regions path."""
    return D.DetectParams(roi_min_pixels=0)


def ci_scene(**sensor):
    d = _read_yaml(SCENES_DIR / "ci-small.yaml")
    d["leds"]["shape"]["radius_m"] = 0.08
    d["camera"]["sensor"]["row_time_s"] = 5e-5
    d["camera"]["sensor"].update(sensor)
    return scene_from_dict(d)


@pytest.mark.parametrize("mode", ["oracle", "decoded"])
def test_fast_equals_reference_on_ci_frames(rois_everywhere, mode):
    sc = ci_scene()
    cam = Camera.from_spec(sc.camera)
    sen = S.Sensor.from_spec(sc.camera)
    for p in poses(sc)[:3]:
        lay = scene_layers(sc, p, cam, ss=4)
        exp = projected_centres(sc, p, cam)
        for k in (3, 9):
            rad = S.compose(lay, sc.leds.order[:k], sc, rng=rng(sc.seed, "fast", p.pose_id, k))
            for img in (rad, S.decode(S.encode(sen.capture(rad, rng(sc.seed, "n", p.pose_id, k)),
                                               sc.camera.sensor))):
                kw = dict(black_level=0.0 if img.dtype.kind == "f" else sc.camera.sensor.black_level_dn,
                          saturation_dn=None if img.dtype.kind == "f" else sen.saturation_dn,
                          mode=mode, expected=exp if mode == "oracle" else None,
                          params=rois_everywhere)
                fast = D.detect(img, cam, led_map(sc), **kw)
                ref = D.detect_reference(img, cam, led_map(sc), **kw)
                assert len(ref) >= k - 1
                same(fast, ref)


def test_fast_equals_reference_saturated_and_blooming(rois_everywhere):
    sc = ci_scene(exposure_s=4e-5)
    cam = Camera.from_spec(sc.camera)
    sen = S.Sensor.from_spec(sc.camera)
    p = poses(sc)[1]
    lay = scene_layers(sc, p, cam, ss=4)
    rad = S.compose(lay, range(9), sc, rng=rng(3, "t0")) * 10.0
    img = sen.capture(rad, rng(3, "noise"))
    kw = dict(black_level=sc.camera.sensor.black_level_dn, mode="decoded", params=rois_everywhere)
    fast, ref = D.detect(img, cam, led_map(sc), **kw), D.detect_reference(img, cam, led_map(sc), **kw)
    assert fast.saturated.sum() > 0
    same(fast, ref)


def test_fast_equals_reference_on_a_big_frame_with_blobs_of_all_sizes():
    """A 2400 x 1800 frame (the fast path on by default): blobs of 2 to 60 px radius near the
    frame's edges and each other, faint stripes, noise; the same result as the reference."""
    W, H, f = 2400, 1800, 1200.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    cam = Camera(K=K, dist=np.zeros(5), width=W, height=H, row_time_s=2e-5)
    R, C, z = phone_rotation(0.0, 0.0, 0.0), np.zeros(3), 2.0
    g = np.random.default_rng(5)
    img = np.full((H, W), 20.0, np.float32)
    centres, radii = [], []
    for k, (u, v, r) in enumerate([(5, 5, 3), (2390, 900, 8), (1200, 1795, 6), (600, 400, 2),
                                   (640, 400, 25), (1800, 1200, 60), (300, 1500, 12)]):
        xn = np.array([(u - K[0, 2]) / f, (v - K[1, 2]) / f, 1.0]) * z
        centres.append(xn)
        radii.append(r * z / f)
        img += disk_layer(cam, R, C, xn, r * z / f, 400.0, ss=4)
    rows = 0.75 + 0.25 * np.sign(np.sin(np.arange(H) * 2 * np.pi / 40))
    img = img * rows[:, None].astype(np.float32)
    img = np.clip(img + g.normal(0, 2.0, img.shape), 0, 1023).astype(np.uint16)
    leds = LedMap(ids=np.arange(len(centres)), positions=np.array(centres), radius_m=np.array(radii),
                  frequency_hz=np.zeros(len(centres)))
    exp = {i: tuple(uv) for i, uv in enumerate(cam.project(np.array(centres), R, C))}
    fast = D.detect(img, cam, leds, expected=exp)
    ref = D.detect_reference(img, cam, leds, expected=exp)
    # the background and noise come from a sparser sample here (a threshold a hair apart: the
    # flux, summed over the blob's dilated mask, may differ by a few pixels' worth)
    same(fast, ref, tol=1e-3, flux_rtol=1e-3)
    # the 2 px blob next to the 25 px one merges into it (stripe-piece merging), as it always did
    assert set(range(len(centres))) - {3} <= set(fast.led_id.tolist())


def test_fast_equals_reference_on_phone_photos():
    """8-bit photos (the photo path: smoothed, mapped background; edge-band fits with a base per
    line; clipped plateaus found): the batched Jacobian gives scipy's numbers here too."""
    from phone_photos import phone_photo
    from test_phone_photos import camera_for, luxapose_leds

    for seed, kw in ((11, dict(overexpose=10.0, transpose=False)),
                     (12, dict(overexpose=0.4, window=8.0, transpose=False))):
        ph = phone_photo(seed, width=1000, height=750, **kw)
        cam, leds = camera_for(ph), luxapose_leds()
        fast = D.detect(ph.image, cam, leds, mode="decoded")
        ref = D.detect_reference(ph.image, cam, leds, mode="decoded")
        assert (fast.led_id >= 0).sum() >= 4
        same(fast, ref)



@pytest.mark.parametrize("size", [(1024, 768), (1000, 750)])
def test_photo_regions_equal_the_whole_frame(size):
    """A big photo's maps made in regions of interest only (benchmark.detect.photo_rois; forced on
    small photos here): the same detections as the whole-frame maps, to the bit, in every photo
    condition (clipped, dim in the dark, a bright window: there the whole frame is made, as the
    regions would cover most of it), with the quarter-size maps enlarged by exactly 4 or not."""
    from phone_photos import phone_photo
    from test_phone_photos import camera_for, luxapose_leds

    from benchmark.detect.frame import prepare

    rois = D.DetectParams(roi_min_pixels=0)
    took = []
    for seed, kw in ((21, dict(overexpose=3.0)), (22, dict(overexpose=10.0)),
                     (23, dict(overexpose=0.2, room=False)), (24, dict(overexpose=0.6)),
                     (25, dict(overexpose=0.4, window=8.0)), (26, dict(overexpose=3.0, transpose=True))):
        ph = phone_photo(seed, width=size[0], height=size[1], **kw)
        cam = camera_for(ph)
        if ph.transposed:
            cam, _ = D.fit_camera(cam, *ph.image.shape[1::-1], "test")
        whole = D.detect(ph.image, cam, luxapose_leds(), mode="decoded")
        fast = D.detect(ph.image, cam, luxapose_leds(), mode="decoded", params=rois)
        same(whole, fast, tol=0.0, flux_rtol=0.0)
        assert (whole.led_id >= 0).sum() >= 4
        took.append(prepare(ph.image, 0.0, None, True, rois, cam.fy / cam.fx).rois is not None)
    # (the clipped bulbs, the window and, at 1024 x 768, the portrait photo cover too much of the
    # frame for regions to pay: the whole frame is made there)
    assert sum(took) >= 2, took


def test_opening_on_boxes_is_opencvs():
    """The opening made on boxes (running minima and maxima) against OpenCV's erosion and dilation
    of the whole image, boxes at the edges and corners included: the same numbers."""
    import cv2

    from benchmark.detect.opening import opening

    g = np.random.default_rng(3)
    sm = (g.random((240, 330)) * 50).astype(np.float32)
    sm[60:200, 100:300] += 80.0                           # a bright 'window'
    for k in (5, 61, 161):
        row, col = np.ones((1, k), np.uint8), np.ones((k, 1), np.uint8)
        ref = cv2.dilate(cv2.dilate(cv2.erode(cv2.erode(sm, row), col), row), col)
        for y0, y1, x0, x1 in ((0, 240, 0, 330), (0, 7, 0, 9), (233, 240, 320, 330), (50, 120, 90, 200),
                               (100, 101, 0, 330)):
            assert np.array_equal(opening(sm, k, y0, y1, x0, x1), ref[y0:y1, x0:x1]), (k, y0, x0)


def test_stripe_merging_is_the_greedy_rule():
    """The merge of stripe pieces (kept pair matrix, updated a row at a time) against the rule done
    the plain way, every pair looked at again after each merge: the same groups, ties included."""
    from benchmark.detect.segment import _gaps, _merge_pieces

    def plain(stats, aspect, gap):
        box, area = stats[:, :4].astype(float), stats[:, 4].astype(float)
        groups = [[i] for i in range(len(stats))]
        lim = np.inf if gap is None else gap + 1
        while True:
            alive = np.array([i for i, gr in enumerate(groups) if gr])
            if len(alive) < 2:
                break
            G = _gaps(box, area, alive[:, None], alive[None, :], aspect, lim)
            np.fill_diagonal(G, np.inf)
            i, j = np.unravel_index(int(np.argmin(G)), G.shape)
            if not np.isfinite(G[i, j]):
                break
            a, c = alive[i], alive[j]
            x0, y0 = min(box[a, 0], box[c, 0]), min(box[a, 1], box[c, 1])
            x1 = max(box[a, 0] + box[a, 2], box[c, 0] + box[c, 2])
            y1 = max(box[a, 1] + box[a, 3], box[c, 1] + box[c, 3])
            box[a] = (x0, y0, x1 - x0, y1 - y0)
            area[a] += area[c]
            groups[a] += groups[c]
            groups[c] = []
        return [gr for gr in groups if gr]

    g = np.random.default_rng(5)
    for t in range(60):
        n = int(g.integers(0, 80))
        if t % 2:      # stripes of one disk on a grid: many equal gaps
            x, y = g.integers(0, 5, n) * 40, g.integers(0, 30, n) * 6
            w, h = np.full(n, 20), np.full(n, 3)
        else:
            x, y = g.integers(0, 300, n), g.integers(0, 300, n)
            w, h = g.integers(1, 30, n), g.integers(1, 12, n)
        stats = np.stack([x, y, w, h, w * h], 1)
        for aspect, gap in ((1.0, None), (0.9, 12.0), (1.3, 5.0)):
            assert _merge_pieces(stats, aspect, gap) == plain(stats, aspect, gap), (t, aspect)


def test_median_is_numpys():
    """background.median (one partition) gives np.median's numbers, shapes and types: odd and
    even counts, ties, every axis, keepdims, NaN."""
    from benchmark.detect.background import median
    g = np.random.default_rng(5)
    for t in range(600):
        a = g.normal(size=tuple(g.integers(1, 8, size=g.integers(1, 4)))) * 10
        a = [a.astype(np.float32), a, np.round(a), np.round(a).astype(np.int64)][t % 4]
        if t % 9 == 0 and a.dtype.kind == "f":
            a.flat[g.integers(a.size)] = np.nan
        for axis in [None, -1] + list(range(a.ndim)):
            for keep in (False, True):
                got, want = median(a, axis, keep), np.median(a, axis=axis, keepdims=keep)
                assert type(got) is type(want) and np.shape(got) == np.shape(want)
                assert np.asarray(got).dtype == np.asarray(want).dtype
                assert np.array_equal(got, want, equal_nan=True), (a, axis, keep)


def test_block_extremes_are_the_blocks():
    """opening.block_extreme: each f x f block's min / max, partial blocks at the frame's end."""
    from benchmark.detect.opening import block_extreme
    g = np.random.default_rng(6)
    for H, W, f in [(16, 24, 8), (17, 23, 8), (5, 3, 8), (9, 16, 2), (12, 12, 1), (7, 10, 3)]:
        a = g.normal(size=(H, W)).astype(np.float32)
        for op, fn in (("min", np.min), ("max", np.max)):
            want = np.array([[fn(a[y:y + f, x:x + f]) for x in range(0, W, f)] for y in range(0, H, f)])
            assert np.array_equal(block_extreme(a, f, op), want), (H, W, f, op)


def test_gray_smoothed_is_the_whole_frames_blur():
    """background.gray_smoothed (converted and blurred in bands of rows) gives to_gray and
    OpenCV's blur of the whole grey frame, bit for bit, at band edges and the frame's."""
    import cv2
    from benchmark.detect.background import gray_smoothed, to_gray
    g = np.random.default_rng(7)
    for (H, W), sigma in [((300, 257), 1.0), ((64, 50), 1.0), ((65, 40), 2.5), ((7, 9), 1.0), ((200, 130), 0.6)]:
        img = g.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
        img[H // 3:H // 2] = 255                       # a clipped band across a band edge
        gray, sm = gray_smoothed(img, sigma)
        want = to_gray(img)
        assert np.array_equal(gray, want)
        assert np.array_equal(sm, cv2.GaussianBlur(want, (0, 0), sigma)), (H, W, sigma)
