"""Detection: centroids against projected centres (noise-free, noisy, striped), decoded ids, blob
sizes from 2 px to hundreds of px, association, and the file-level entry point."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from benchmark import detect as D
from benchmark import sensor as S
from benchmark.core.camera import Camera
from benchmark.core.frames import LedMap, phone_rotation
from benchmark.world.geometry import led_map, poses
from benchmark.scene import SCENES_DIR, _read_yaml, scene_from_dict
from benchmark.core.seeds import rng

from synthetic import disk_layer, projected_centres, scene_layers

# ci-small with blobs that span >= 3 stripe periods of its lowest frequency (2 kHz): a 16 cm
# downlight and a 50 µs line time (480 lines in 24 ms).  With the preset's own 8 cm LEDs and
# 20 µs lines a blob spans 0.6 periods at 2 kHz, and no decoder can tell 2 kHz from 2.5 kHz.
CI_DECODABLE = {"radius_m": 0.08, "row_time_s": 5e-5}


def ci_scene(decodable: bool = False, modulation: bool = True, **sensor):
    d = _read_yaml(SCENES_DIR / "ci-small.yaml")
    if decodable:
        d["leds"]["shape"]["radius_m"] = CI_DECODABLE["radius_m"]
        d["camera"]["sensor"]["row_time_s"] = CI_DECODABLE["row_time_s"]
    if not modulation:
        d["leds"]["modulation"] = {"type": "none"}
    d["camera"]["sensor"].update(sensor)
    return scene_from_dict(d)


@pytest.fixture(scope="module")
def ci():
    sc = ci_scene(decodable=True)
    cam = Camera.from_spec(sc.camera)
    ps = poses(sc)
    layers = [scene_layers(sc, p, cam, ss=6) for p in ps]
    return sc, cam, ps, layers


def errors(det, exp):
    e = []
    for i, u, v in zip(det.led_id, det.u, det.v):
        if i >= 0:
            e.append((u - exp[i][0], v - exp[i][1]))
    return np.array(e)


def test_noise_free_centroids_match_projection(ci):
    sc, cam, ps, layers = ci
    errs = []
    for p, lay in zip(ps, layers):
        exp = projected_centres(sc, p, cam)
        img = lay.ambient + sum(lay.leds.values())
        det = D.detect(img, cam, led_map(sc), mode="oracle", expected=exp)
        assert sorted(det.led_id[det.led_id >= 0].tolist()) == sorted(exp)
        errs.append(errors(det, exp))
    r = np.hypot(*np.concatenate(errs).T)
    # the area centroid of a 14 px disk seen obliquely sits ~0.06 px from the projected centre
    # (perspective); for small LEDs it is within 0.02 px (test_small_and_large_blobs)
    assert np.median(r) < 0.08 and r.max() < 0.12


def test_stripes_do_not_bias_centroids(ci):
    """Centroid bias from stripes ≤ 0.1 px (median) against projected centres, noise-free and noisy;
    and the striped centroid equals the unstriped one to 0.03 px (median)."""
    sc, cam, ps, layers = ci
    sen = S.Sensor.from_spec(sc.camera)
    r_mod, r_noisy, shift = [], [], []
    for p, lay in zip(ps, layers):
        exp = projected_centres(sc, p, cam)
        plain = D.detect(lay.ambient + sum(lay.leds.values()), cam, led_map(sc), expected=exp)
        for f in range(3):
            rad = S.compose(lay, range(9), sc, rng=rng(sc.seed, "t0", p.pose_id, f))
            det = D.detect(rad, cam, led_map(sc), expected=exp)
            e = errors(det, exp)
            r_mod.append(np.hypot(*e.T))
            for i, u, v in zip(det.led_id, det.u, det.v):
                k = int(np.nonzero(plain.led_id == i)[0][0])
                shift.append(np.hypot(u - plain.u[k], v - plain.v[k]))
            img = sen.capture(rad, rng(sc.seed, "noise", p.pose_id, f))
            det = D.detect(img, cam, led_map(sc), expected=exp, saturation_dn=sen.saturation_dn)
            assert (det.led_id >= 0).sum() == len(exp)
            r_noisy.append(np.hypot(*errors(det, exp).T))
    assert np.median(np.concatenate(r_mod)) <= 0.1
    assert np.median(np.concatenate(r_noisy)) <= 0.1
    assert np.median(shift) <= 0.03


def test_decoded_ids_on_ci_small_frames(ci):
    """≥ 99 % of LEDs decoded correctly on ci-small frames with frequency ids (noise, PNG)."""
    sc, cam, ps, layers = ci
    sen = S.Sensor.from_spec(sc.camera)
    ok = total = wrong = 0
    for p, lay in zip(ps, layers):
        exp = projected_centres(sc, p, cam)
        for f in range(4):
            for k in sc.leds.led_counts:
                active = sc.leds.order[:k]
                rad = S.compose(lay, active, sc, rng=rng(sc.seed, "t0", p.pose_id, f, k))
                img = S.decode(S.encode(sen.capture(rad, rng(sc.seed, "noise", p.pose_id, f, k)),
                                        sc.camera.sensor))
                det = D.detect(img, cam, led_map(sc), mode="decoded",
                               black_level=sc.camera.sensor.black_level_dn,
                               saturation_dn=sen.saturation_dn)
                assert det.frequency_hz is not None
                for i in active:
                    if i not in exp:
                        continue
                    total += 1
                    d = np.hypot(det.u - exp[i][0], det.v - exp[i][1])
                    j = int(np.argmin(d))
                    ok += d[j] < 1.0 and det.led_id[j] == i
                wrong += int(np.sum([(lid >= 0 and lid not in active) for lid in det.led_id]))
    assert ok / total >= 0.99, (ok, total)
    assert wrong == 0


def test_decoding_real_phone_conditions():
    """Stripes along columns, saturated cores with blooming, Bayer + gamma + JPEG, unknown phase."""
    sc = ci_scene(decodable=True, readout="columns", exposure_s=4e-5, output="jpeg", bayer=True,
                  gamma=2.2, jpeg_quality=85)
    cam = Camera.from_spec(sc.camera)
    sen = S.Sensor.from_spec(sc.camera)
    ok = total = 0
    saturated = 0
    # 2 poses x 6 frames x 9 LEDs = 108 decodes: enough for a 99 % rate to mean something
    for p in poses(sc)[:2]:
        lay = scene_layers(sc, p, cam, ss=4)
        exp = projected_centres(sc, p, cam)
        for f in range(6):
            rad = S.compose(lay, range(9), sc, rng=rng(1, "t0", p.pose_id, f)) * 10.0  # over-exposed
            img = S.decode(S.encode(sen.capture(rad, rng(2, p.pose_id, f)), sc.camera.sensor))
            assert img.ndim == 3 and img.dtype == np.uint8
            det = D.detect(img, cam, led_map(sc), mode="decoded")
            saturated += int(det.saturated.sum())
            for i in exp:
                total += 1
                d = np.hypot(det.u - exp[i][0], det.v - exp[i][1])
                j = int(np.argmin(d))
                ok += d[j] < 1.0 and det.led_id[j] == i
    assert saturated >= total // 2
    assert ok / total >= 0.99, (ok, total)


def one_led_camera(width=400, height=300, f_px=300.0):
    K = np.array([[f_px, 0, (width - 1) / 2 + 0.3], [0, f_px, (height - 1) / 2 - 0.2], [0, 0, 1]])
    return Camera(K=K, dist=np.array([-0.05, 0.01, 0, 0, 0]), width=width, height=height,
                  row_time_s=2e-5)


@pytest.mark.parametrize("radius_px", [2.0, 6.0, 180.0])
def test_small_and_large_blobs(radius_px):
    cam = one_led_camera(800 if radius_px > 100 else 400, 600 if radius_px > 100 else 300)
    g = np.random.default_rng(int(radius_px))
    R = phone_rotation(0.3, 0.05, 1.0)
    C = np.array([0.0, 0.0, 0.0])
    z = 2.0
    rad_m = radius_px * z / cam.fx
    centres = [np.array([g.uniform(-0.3, 0.3) * z * cam.width / cam.fx / 2 * (radius_px < 100),
                         g.uniform(-0.3, 0.3) * z * cam.height / cam.fy / 2 * (radius_px < 100), z])]
    lay = disk_layer(cam, R, C, centres[0], rad_m, 50.0, ss=8 if radius_px < 100 else 2)
    uv = cam.project(np.array(centres), R, C)[0]
    leds = LedMap(ids=np.array([4]), positions=np.array(centres), radius_m=np.array([rad_m]),
                  frequency_hz=np.zeros(1))
    det = D.detect(lay, cam, leds, expected={4: tuple(uv)})
    assert len(det) == 1 and det.led_id[0] == 4
    if radius_px > 100:
        # a disk 70 degrees across is no ellipse, and its area centroid is pixels away from the
        # projected centre (perspective, distortion): compare with the layer's own centroid
        yy, xx = np.mgrid[0:cam.height, 0:cam.width]
        uv = np.array([(lay * xx).sum(), (lay * yy).sum()]) / lay.sum()
    tol = 0.03 if radius_px < 10 else 0.05
    assert np.hypot(det.u[0] - uv[0], det.v[0] - uv[1]) < tol
    assert det.area[0] == pytest.approx(np.pi * radius_px ** 2, rel=0.25)
    # with noise (σ = 1 % of the disk level)
    noisy = lay + g.normal(0, 0.5, lay.shape).astype(np.float32)
    det = D.detect(noisy, cam, leds, expected={4: tuple(uv)})
    assert len(det) == 1 and np.hypot(det.u[0] - uv[0], det.v[0] - uv[1]) < max(tol, 0.15)


def test_flux_of_a_tone_mapped_image_is_summed_in_linear_dn():
    """A gamma-encoded frame (a phone's JPEG tone curve) told its curve gives the linear frame's
    flux back; summed encoded values are not proportional to the light (twice the light gives
    1.5 times their background-subtracted sum here)."""
    from benchmark.core.photometry import ToneCurve
    cam = one_led_camera()
    R, C, centre = phone_rotation(0.1, 0.05, 0.4), np.zeros(3), np.array([0.1, -0.05, 2.0])
    disk = disk_layer(cam, R, C, centre, 6.0 * 2.0 / cam.fx, 1.0, ss=8)
    tone = ToneCurve(gamma=2.2, out_max=255.0, white_dn=1000.0)
    leds = LedMap(ids=np.array([4]), positions=centre[None], radius_m=np.array([0.04]),
                  frequency_hz=np.zeros(1))
    exp = {4: tuple(cam.project(centre[None], R, C)[0])}
    told, untold = [], []
    for level in (300.0, 600.0):
        lin = level * disk + 20.0                                       # + a background
        encoded = 255.0 * (lin / 1000.0) ** (1 / 2.2)
        truth = D.detect(lin, cam, leds, expected=exp).flux[0]
        told.append(D.detect(encoded, cam, leds, expected=exp, tone=tone).flux[0])
        assert told[-1] == pytest.approx(truth, rel=1e-3)
        untold.append(D.detect(encoded, cam, leds, expected=exp).flux[0])
    assert told[1] / told[0] == pytest.approx(2.0, rel=1e-3)
    assert untold[1] / untold[0] < 1.6
    assert ToneCurve.from_photometric({"linear": True}) is None


def test_oracle_association_gates_and_one_blob_per_led():
    cam = one_led_camera()
    img = np.zeros((cam.height, cam.width), np.float32)
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    for (u, v) in [(100.2, 100.7), (250.0, 80.0), (300.0, 200.0)]:
        img += 100.0 * (np.hypot(xx - u, yy - v) <= 5)
    leds = LedMap(ids=np.array([0, 1]), positions=np.zeros((2, 3)), radius_m=np.ones(2),
                  frequency_hz=np.zeros(2))
    det = D.detect(img, cam, leds, expected={0: (100.0, 101.0), 1: (251.0, 80.0)})
    assert len(det) == 3
    got = {int(i): (u, v) for i, u, v in zip(det.led_id, det.u, det.v)}
    assert set(got) == {0, 1, -1}
    assert got[-1][0] == pytest.approx(300.0, abs=0.01)
    # nothing within the gate: -1
    det = D.detect(img, cam, leds, expected={0: (130.0, 130.0)})
    assert set(det.led_id.tolist()) == {-1}


def test_empty_image():
    cam = one_led_camera()
    det = D.detect(np.zeros((cam.height, cam.width)), cam, led_map_dummy(), expected={})
    assert len(det) == 0


def led_map_dummy():
    return LedMap(ids=np.array([0]), positions=np.zeros((1, 3)), radius_m=np.ones(1),
                  frequency_hz=np.array([2000.0]))


# ---------------------------------------------------------------------------------------- files
def write_inputs(tmp_path, sc, cam):
    (tmp_path / "camera.json").write_text(json.dumps(
        {"K": cam.K.tolist(), "distortion": cam.dist.tolist(),
         "resolution_px": [cam.width, cam.height], "row_time_s": cam.row_time_s}))
    lm = led_map(sc)
    pd.DataFrame({"led_id": lm.ids, "x_m": lm.positions[:, 0], "y_m": lm.positions[:, 1],
                  "z_m": lm.positions[:, 2], "radius_m": lm.radius_m,
                  "frequency_hz": lm.frequency_hz}).to_csv(tmp_path / "leds.csv", index=False)


def test_detect_file(tmp_path, ci):
    sc, cam, ps, layers = ci
    sen = S.Sensor.from_spec(sc.camera)
    rad = S.compose(layers[0], range(9), sc, rng=rng(3))
    (tmp_path / "img.png").write_bytes(S.encode(sen.capture(rad, rng(4)), sc.camera.sensor))
    write_inputs(tmp_path, sc, cam)
    df = D.detect_file(tmp_path / "img.png", tmp_path / "camera.json", tmp_path / "leds.csv")
    assert list(df.columns) == ["led_id", "u_px", "v_px", "area_px", "flux", "saturated",
                                "confidence", "frequency_hz", "frequency_sigma_hz", "truncated"]
    exp = projected_centres(sc, ps[0], cam)
    assert sorted(df.led_id.tolist()) == sorted(exp)
    for _, row in df.iterrows():
        assert np.hypot(row.u_px - exp[row.led_id][0], row.v_px - exp[row.led_id][1]) < 0.3
        assert abs(row.frequency_hz - sc.leds.modulation.frequencies_hz[row.led_id]) < 150


def test_direct_call_decodes_ids_like_occbench_detect(tmp_path, ci):
    """`detect(img, camera, leds)` with nothing more decodes ids from what the camera (its row
    time) and the LED map (its frequencies) carry: the ids and centroids `occbench detect` finds
    in the same frame, each LED at its projected centre."""
    sc, cam, ps, layers = ci
    sen = S.Sensor.from_spec(sc.camera)
    rad = S.compose(layers[0], range(9), sc, rng=rng(3))
    png = S.encode(sen.capture(rad, rng(4)), sc.camera.sensor)
    (tmp_path / "img.png").write_bytes(png)
    write_inputs(tmp_path, sc, cam)
    det = D.detect(S.decode(png), cam, led_map(sc))
    exp = projected_centres(sc, ps[0], cam)
    assert det.frequency_hz is not None
    assert sorted(det.led_id.tolist()) == sorted(exp)
    for i, u, v in zip(det.led_id, det.u, det.v):
        assert np.hypot(u - exp[i][0], v - exp[i][1]) < 0.3
    df = D.detect_file(tmp_path / "img.png", tmp_path / "camera.json", tmp_path / "leds.csv")
    o = np.lexsort((det.u, det.led_id))
    assert np.array_equal(df.led_id.to_numpy(), det.led_id[o])
    assert np.array_equal(df.u_px.to_numpy(), det.u[o]) and np.array_equal(df.v_px.to_numpy(), det.v[o])
    # expected centres given: oracle ids, as before
    assert sorted(D.detect(S.decode(png), cam, led_map(sc), expected=exp).led_id.tolist()) == sorted(exp)


def test_detect_file_errors(tmp_path, ci):
    sc, cam, ps, layers = ci
    write_inputs(tmp_path, sc, cam)
    img = tmp_path / "img.png"
    img.write_bytes(S.encode(np.zeros((cam.height, cam.width), np.uint16), sc.camera.sensor))
    cj, lc = tmp_path / "camera.json", tmp_path / "leds.csv"

    def fails(match, *paths):
        with pytest.raises(ValueError, match=match) as ei:
            D.detect_file(*paths)
        assert "\n" not in str(ei.value)

    fails("nope.png", tmp_path / "nope.png", cj, lc)
    (tmp_path / "bad.json").write_text("{not json")
    fails("bad.json.*JSON", img, tmp_path / "bad.json", lc)
    (tmp_path / "nok.json").write_text(json.dumps({"distortion": [0] * 5}))
    fails("nok.json.*'K'", img, tmp_path / "nok.json", lc)
    (tmp_path / "bad.csv").write_text("led_id,x_m\n0,1\n")
    fails("bad.csv.*y_m", img, cj, tmp_path / "bad.csv")
    (tmp_path / "junk.png").write_bytes(b"\x89PNG garbage")
    fails("junk.png", tmp_path / "junk.png", cj, lc)
    small = tmp_path / "small.png"
    small.write_bytes(S.encode(np.zeros((10, 12), np.uint16), sc.camera.sensor))
    fails("small.png.*12x10", small, cj, lc)


def test_decoded_ook_packets():
    """OOK ids through the whole detector: a blob spanning more than one packet."""
    from benchmark.world.occ import ChipSequence, line_weights, ook_packet
    from benchmark.scene import ModOok

    cam = one_led_camera(400, 300)
    mod = ModOok(type="ook", symbol_rate_hz=16000.0, id_bits=6)
    g = np.random.default_rng(5)
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    ok = 0
    ids = [3, 17, 42, 63, 0]
    for led in ids:
        u0, v0 = g.uniform(190, 210), g.uniform(140, 160)
        ss = 4
        off = (np.arange(ss) + 0.5) / ss - 0.5
        disk = np.zeros(xx.shape)
        for a in off:
            for b in off:
                disk += (np.hypot(xx + a - u0, yy + b - v0) <= 80.0)
        disk /= ss * ss
        wave = ChipSequence(ook_packet(led, 6), 1 / mod.symbol_rate_hz, g.uniform(0, 1e-3))
        w = line_weights(wave, cam.height, g.uniform(0, 1), cam.row_time_s, 1e-5)
        img = 800.0 * disk * w[:, None] + g.normal(0, 2.0, disk.shape)
        leds = LedMap(ids=np.arange(64), positions=np.zeros((64, 3)), radius_m=np.ones(64),
                      frequency_hz=np.zeros(64))
        det = D.detect(img, cam, leds, mode="decoded", modulation=mod)
        assert len(det) == 1
        assert np.hypot(det.u[0] - u0, det.v[0] - v0) < 0.2
        ok += det.led_id[0] == led
    assert ok == len(ids)
