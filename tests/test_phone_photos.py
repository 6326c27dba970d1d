"""Decoding on phone photographs made without occbench's renderer or sensor (tests/phone_photos.py):
Luxapose's five ids 500 Hz apart, JPEG, sharpening, clipped cores with blooming, uneven bulbs,
either orientation, as few as three stripe periods, heavily clipped colour, very dim photos, a
bright window, and `occbench detect` on the files."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from benchmark import detect as D
from benchmark.core.camera import Camera
from benchmark.core.frames import LedMap

from phone_photos import LUXAPOSE_HZ, phone_photo


def camera_for(photo, f_scale=0.8):
    H, W = photo.image.shape[:2]
    if photo.transposed:          # the calibration is the sensor's (landscape) one
        W, H = H, W
    f = f_scale * max(W, H)
    return Camera(K=np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]]),
                  dist=np.zeros(5), width=W, height=H, row_time_s=photo.row_time_s)


def luxapose_leds():
    n = len(LUXAPOSE_HZ)
    return LedMap(ids=np.arange(n), positions=np.zeros((n, 3)), radius_m=np.full(n, 0.03),
                  frequency_hz=np.asarray(LUXAPOSE_HZ))


def detect_photo(photo):
    """`detect` in decoded mode, a portrait photo against the landscape calibration."""
    cam = camera_for(photo)
    if photo.transposed:
        cam = D.camera_for_image(cam, *photo.image.shape[1::-1], "test")
    return D.detect(photo.image, cam, luxapose_leds(), mode="decoded")


def nearest(photo, det):
    """{led index: (index of the nearest blob, its distance from the bulb's true centre)}."""
    out = {}
    for i, (u, v) in photo.centres.items():
        d = np.hypot(det.u - u, det.v - v)
        out[i] = (int(np.argmin(d)), float(d.min())) if len(det) else (-1, np.inf)
    return out


def score(photo, det):
    """(right ids, total, |frequency error| of the rightly identified blobs)."""
    ok, ferr = 0, []
    for i, (u, v) in photo.centres.items():
        d = np.hypot(det.u - u, det.v - v)
        j = int(np.argmin(d)) if len(det) else -1
        if j >= 0 and d[j] < 0.3 * photo.radii_px[i]:
            if det.led_id[j] == i:
                ok += 1
                ferr.append(abs(det.frequency_hz[j] - photo.frequency_hz[i]))
    return ok, len(photo.centres), ferr


@pytest.mark.parametrize("case", [
    dict(overexpose=3.0),                          # bright stripes clipped
    dict(overexpose=10.0),                         # clipped cores, stripes only narrow dips
    dict(overexpose=0.6),                          # dim, in a visible room
    dict(overexpose=3.0, row_time_s=4e-5),         # a slow readout: three periods on small bulbs
    dict(overexpose=3.0, min_periods=2.5, row_time_s=1e-5),
])
def test_phone_photos_decode(case):
    ok = total = 0
    ferr = []
    for seed in range(6):
        ph = phone_photo(1000 + seed, width=1600, height=1200, **case)
        o, t, fe = score(ph, detect_photo(ph))
        ok, total, ferr = ok + o, total + t, ferr + fe
    assert ok / total >= 0.96, (ok, total)
    # the frequency itself comes out right, not only the nearest id
    assert np.median(ferr) < 15.0 and np.max(ferr) < 150.0, ferr


def test_phone_photo_centroids_are_unbiased():
    errs = []
    for seed in range(4):
        ph = phone_photo(2000 + seed, width=1600, height=1200, overexpose=2.0)
        errs += [d for _, d in nearest(ph, detect_photo(ph)).values()]
    assert np.median(errs) < 0.15, errs


def test_clipped_colour_photo_is_saturated_and_centred():
    """Ten times over-exposed: the disks clipped (white-balanced and JPEG'd, so the clip reads
    some 236–248 in grey, not 255), a glow nearly as bright around them.  Every bulb is flagged
    saturated, its centre is the disk's to < 0.15 px (median; the glow-inflated blob put it
    ~0.9 px off) and its id comes out right (from the glow's stripes where the disk is clipped)."""
    ok = total = 0
    errs, ferr, sat = [], [], []
    for seed in range(2001, 2004):
        ph = phone_photo(seed, width=1600, height=1200, overexpose=10.0)
        det = detect_photo(ph)
        for j, d in nearest(ph, det).values():
            errs.append(d)
            sat.append(bool(det.saturated[j]))
        o, t, fe = score(ph, det)
        ok, total, ferr = ok + o, total + t, ferr + fe
    assert all(sat), sat
    assert np.median(errs) < 0.15, errs
    assert ok / total >= 0.96, (ok, total)
    assert np.median(ferr) < 15.0, ferr


def test_very_dim_photo_in_the_dark():
    """A fifth of a normal exposure in a dark room: the bulbs' stripes peak at some 12 σ of the
    noise that gamma amplifies in the black (a third of them were lost); all found, ids right,
    centred.  And photos of no bulbs at all, dark or in a room, yield no blob."""
    ok = total = 0
    errs, ferr = [], []
    for seed in range(2001, 2004):
        ph = phone_photo(seed, width=1600, height=1200, overexpose=0.2, room=False)
        det = detect_photo(ph)
        errs += [d for _, d in nearest(ph, det).values()]
        o, t, fe = score(ph, det)
        ok, total, ferr = ok + o, total + t, ferr + fe
    assert ok / total >= 0.96, (ok, total)
    assert np.median(errs) < 0.15 and np.median(ferr) < 15.0, (errs, ferr)
    for room in (False, True):
        empty = phone_photo(2010, width=1200, height=900, overexpose=0.0, room=room)
        assert len(detect_photo(empty)) == 0


def test_bright_window_hides_no_bulb_and_is_no_bulb():
    """A window eight times as bright as the bulbs (clipped, four panes) beside dim bulbs in a
    room: every bulb found with its id (the window used to drag the thresholds up and lose 30 % of
    them), and nothing inside the window carries an id."""
    ok = total = 0
    errs = []
    for seed in range(2001, 2004):
        ph = phone_photo(seed, width=1600, height=1200, overexpose=0.4, window=8.0)
        det = detect_photo(ph)
        errs += [d for _, d in nearest(ph, det).values()]
        o, t, _ = score(ph, det)
        ok, total = ok + o, total + t
        x0, y0, x1, y1 = ph.window_px
        inside = (det.u > x0 - 5) & (det.u < x1 + 5) & (det.v > y0 - 5) & (det.v < y1 + 5)
        assert not np.any(det.led_id[inside] >= 0), det.led_id[inside]
    assert ok / total >= 0.96, (ok, total)
    assert np.median(errs) < 0.15, errs


def write_camera(path, cam):
    path.write_text(json.dumps({"K": cam.K.tolist(), "distortion": cam.dist.tolist(),
                                "resolution_px": [cam.width, cam.height],
                                "row_time_s": cam.row_time_s}))


def write_leds(path):
    pd.DataFrame({"led_id": range(5), "x_m": 0.0, "y_m": 0.0, "z_m": 2.5, "radius_m": 0.03,
                  "frequency_hz": LUXAPOSE_HZ}).to_csv(path, index=False)


def test_occbench_detect_on_photo_files(tmp_path, capsys):
    """`occbench detect` on JPEG files: a portrait photo against a landscape calibration, and a
    photo downsized by half (each of its lines then spans two sensor lines)."""
    import cv2

    from benchmark.run.cli import main

    write_leds(tmp_path / "leds.csv")
    ph = phone_photo(3001, width=1600, height=1200, overexpose=3.0, transpose=True)
    cam = camera_for(ph)
    assert (cam.width, cam.height) == (1600, 1200) and ph.image.shape[:2] == (1600, 1200)
    write_camera(tmp_path / "camera.json", cam)
    (tmp_path / "portrait.jpg").write_bytes(ph.jpeg)
    out = tmp_path / "det.csv"
    assert main(["detect", str(tmp_path / "portrait.jpg"), "--camera", str(tmp_path / "camera.json"),
                 "--leds", str(tmp_path / "leds.csv"), "--out", str(out)]) == 0
    assert "turned by 90 degrees" in capsys.readouterr().err
    df = pd.read_csv(out)
    found = df[df.led_id >= 0]
    assert sorted(found.led_id) == [0, 1, 2, 3, 4]
    for _, r in found.iterrows():
        u, v = ph.centres[int(r.led_id)]
        assert np.hypot(r.u_px - u, r.v_px - v) < 0.5
        assert abs(r.frequency_hz - LUXAPOSE_HZ[int(r.led_id)]) < 60

    # the same sensor, a landscape photo at twice the size, saved at half size
    big = phone_photo(3002, width=3200, height=2400, overexpose=3.0, transpose=False,
                      min_periods=6.0, row_time_s=1e-5)
    cam_big = camera_for(big)
    write_camera(tmp_path / "camera_big.json", cam_big)
    half = cv2.resize(cv2.imdecode(np.frombuffer(big.jpeg, np.uint8), cv2.IMREAD_COLOR),
                      (1600, 1200), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(tmp_path / "half.jpg"), half, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert main(["detect", str(tmp_path / "half.jpg"), "--camera", str(tmp_path / "camera_big.json"),
                 "--leds", str(tmp_path / "leds.csv"), "--out", str(out)]) == 0
    assert "scaled by 0.5" in capsys.readouterr().err
    df = pd.read_csv(out)
    assert sorted(df[df.led_id >= 0].led_id) == [0, 1, 2, 3, 4]
    # a camera file for another camera altogether is refused, naming both sizes
    cv2.imwrite(str(tmp_path / "other.jpg"), half[:700, :1000])
    assert main(["detect", str(tmp_path / "other.jpg"), "--camera", str(tmp_path / "camera.json"),
                 "--leds", str(tmp_path / "leds.csv")]) == 2
    err = capsys.readouterr().err
    assert "1000x700" in err and "1600x1200" in err
