"""The sensor stage: EMVA 1288 photon transfer, fixed patterns, saturation/blooming, rolling-shutter
composition, ISP, encoding and determinism (known answers)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from benchmark import sensor as S
from benchmark.sensor import kernel as K
from benchmark.scene import CameraSpec, SensorSpec, camera_preset, scene_from_dict, _read_yaml, SCENES_DIR
from benchmark.core.seeds import rng
from benchmark.core.photometry import PHOTON_ENERGY_J
from benchmark.core.camera import Camera
from benchmark.world.geometry import poses

from synthetic import scene_layers


def small_spec(**sensor) -> CameraSpec:
    base = dict(exposure_s=1e-4, f_number=2.0, quantum_efficiency=0.6, full_well_e=1800,
                read_noise_e=3.0, dark_current_e_per_s=50.0, gain_dn_per_e=0.5, bit_depth=10,
                black_level_dn=32, prnu=0.02, dsnu_e=2.0, blooming=False)
    base.update(sensor)
    return CameraSpec(name="ptc-test", resolution_px=(192, 160), pixel_size_mm=(0.0014, 0.0014),
                      focal_length_mm=4.0, sensor=SensorSpec(**base))


@pytest.fixture(params=["jit", "numpy"])
def kernel(request, monkeypatch):
    """Run a test on the fused Dr.Jit kernel and on the numpy fallback (same physics)."""
    if request.param == "numpy":
        monkeypatch.setenv("OCCBENCH_SENSOR_KERNEL", "numpy")
    elif not K.available():
        pytest.skip("Dr.Jit's LLVM backend is unavailable: the numpy chain serves")
    return request.param


def flat(sensor: S.Sensor, electrons: float) -> np.ndarray:
    """Radiance that gives ``electrons`` mean e⁻ in every pixel (irradiance made uniform)."""
    return np.full(sensor.shape, electrons / sensor.electrons_per_radiance) / sensor.falloff


# ------------------------------------------------------------------------------ photon transfer
def test_photon_transfer_emva1288(kernel):
    """EMVA 1288: flat-field pairs at 14 levels → conversion gain (2 %), read noise (5 %), saturation."""
    spec = small_spec()
    sen = S.Sensor.from_spec(spec)
    s = spec.sensor
    g = rng(1, "ptc")
    levels = np.linspace(0, 1.3, 14) * s.full_well_e
    mu, var = [], []
    for e in levels:
        a = sen.capture(flat(sen, e), g).astype(float)
        b = sen.capture(flat(sen, e), g).astype(float)
        mu.append(0.5 * (a.mean() + b.mean()))
        var.append(np.var(a - b) / 2)
    mu, var = np.array(mu), np.array(var)
    mu_d, var_d = mu[0], var[0]
    # EMVA: fit σ²_y − σ²_y.dark = K (μ_y − μ_y.dark) from 0 to 70 % of saturation
    sat_dn = s.full_well_e * s.gain_dn_per_e + s.black_level_dn
    use = (levels > 0) & (mu - mu_d < 0.7 * (sat_dn - mu_d))
    x, y = mu[use] - mu_d, var[use] - var_d
    K = float(np.sum(x * y) / np.sum(x * x))
    assert abs(K / s.gain_dn_per_e - 1) < 0.02, K
    # dark temporal noise (quantisation noise removed) → read noise in e⁻
    dark_e = s.dark_current_e_per_s * s.exposure_s
    read = math.sqrt(var_d - 1 / 12) / K
    assert abs(math.sqrt(read ** 2 - dark_e) / s.read_noise_e - 1) < 0.05, read
    # saturation: the mean levels off at the full well, where the temporal variance collapses
    assert abs(mu[-1] - sat_dn) < 1.0
    assert var[-1] < 0.1 * var[use].max()
    assert sen.saturation_dn == round(sat_dn)


def test_prnu_dsnu_from_stacks(kernel):
    """Fixed-pattern noise from frame stacks (temporal part removed): PRNU and DSNU within 10 %."""
    spec = small_spec()
    sen = S.Sensor.from_spec(spec)
    s = spec.sensor
    g = rng(2, "stacks")
    N = 24
    dark = np.stack([sen.capture(flat(sen, 0.0), g).astype(float) for _ in range(N)])
    bright = np.stack([sen.capture(flat(sen, 0.5 * s.full_well_e), g).astype(float) for _ in range(N)])

    def spatial_var(stack):
        m = stack.mean(0)
        temporal = stack.var(0, ddof=1).mean()
        return m.var() - temporal / N, m.mean()

    sd2, mud = spatial_var(dark)
    sb2, mub = spatial_var(bright)
    dsnu_e = math.sqrt(sd2) / s.gain_dn_per_e
    prnu = math.sqrt(sb2 - sd2) / (mub - mud)
    assert abs(dsnu_e / s.dsnu_e - 1) < 0.10, dsnu_e
    assert abs(prnu / s.prnu - 1) < 0.10, prnu


def test_patterns_fixed_per_camera():
    spec = small_spec()
    a, b = S.Sensor.from_spec(spec), S.Sensor.from_spec(spec)
    assert np.array_equal(a.prnu_map, b.prnu_map) and np.array_equal(a.dsnu_map, b.dsnu_map)
    other = S.Sensor.from_spec(spec.model_copy(update={"name": "another phone"}))
    assert not np.array_equal(a.prnu_map, other.prnu_map)


def test_radiometric_chain_on_axis(kernel):
    """Mean DN of an on-axis pixel = black + K·QE·L·π/(4N²)·A·t/(hc/λ)."""
    spec = small_spec(read_noise_e=0.0, dark_current_e_per_s=0.0, prnu=0.0, dsnu_e=0.0)
    sen = S.Sensor.from_spec(spec)
    s = spec.sensor
    L = 2.0
    A = (0.0014e-3) ** 2
    e = L * math.pi / (4 * s.f_number ** 2) * A * s.exposure_s / PHOTON_ENERGY_J * s.quantum_efficiency
    img = sen.capture(np.full(sen.shape, L), rng(3)).astype(float)
    cam = sen.camera
    c = img[int(round(cam.cy)) - 2:int(round(cam.cy)) + 3, int(round(cam.cx)) - 2:int(round(cam.cx)) + 3]
    expect = s.black_level_dn + s.gain_dn_per_e * e
    assert abs(c.mean() - expect) < 3 * math.sqrt(s.gain_dn_per_e * (expect - s.black_level_dn) / 25) + 0.2
    cal = S.photometric_calibration(spec)
    assert cal["dn_per_radiance"] == pytest.approx(s.gain_dn_per_e * e / L, rel=1e-12)
    # cos⁴ fall-off, with a wide-angle lens: a corner patch reads cos⁴θ of the centre, θ the
    # angle of each pixel's ray off the axis from the pinhole geometry alone (f = 0.3 mm / 1.4 µm)
    wide = S.Sensor.from_spec(spec.model_copy(update={"focal_length_mm": 0.3}))
    img = wide.capture(np.full(wide.shape, L), rng(3)).astype(float) - s.black_level_dn
    f_px = 0.3 / 0.0014
    v, u = np.mgrid[0:5, 0:5].astype(float)
    theta = np.arctan(np.hypot(u - wide.camera.cx, v - wide.camera.cy) / f_px)
    cos4 = float(np.mean(np.cos(theta) ** 4))
    assert cos4 < 0.7
    assert img[:5, :5].mean() / (expect - s.black_level_dn) == pytest.approx(cos4, rel=0.03)


def test_falloff_map_is_cos4_of_the_undistorted_ray():
    """The sensor's fall-off map against cos⁴θ computed independently: each pixel undistorted by
    OpenCV (cv2.undistortPoints), θ the angle of its ray off the optical axis."""
    import cv2

    spec = CameraSpec.model_validate({**small_spec().model_dump(), "focal_length_mm": 0.5,
                                      "distortion": {"k1": -0.05, "k2": 0.004, "p1": 1e-4, "p2": -2e-4, "k3": 0.0}})
    sen = S.Sensor.from_spec(spec)
    cam = sen.camera
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    pts = np.stack([u, v], -1).reshape(-1, 1, 2)
    xn = cv2.undistortPoints(pts, cam.K, cam.dist5,
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
    expect = (1.0 / (1.0 + (xn.reshape(cam.height, cam.width, 2) ** 2).sum(-1))) ** 2
    assert expect.min() < 0.8                                  # a wide lens: the test has teeth
    np.testing.assert_allclose(sen.falloff, expect, rtol=2e-5)


def test_full_well_clip_and_blooming_along_readout(kernel):
    spec = small_spec(blooming=True, read_noise_e=0.0, dsnu_e=0.0, prnu=0.0, dark_current_e_per_s=0.0)
    sen = S.Sensor.from_spec(spec)
    L = np.zeros(sen.shape)
    L[80, 96] = 20 * spec.sensor.full_well_e / sen.electrons_per_radiance / sen.falloff[80, 96]
    img = sen.capture(L, rng(4)).astype(float) - spec.sensor.black_level_dn
    sat = sen.saturation_dn - spec.sensor.black_level_dn
    assert img[80, 96] == sat
    # readout rows → the excess spills up and down the column, not along the row
    assert img[79, 96] == sat and img[81, 96] == sat and img[83, 96] > 0
    assert img[80, 95] == 0 and img[80, 97] == 0
    cols = S.Sensor.from_spec(spec.model_copy(update={"sensor": spec.sensor.model_copy(update={"readout": "columns"})}))
    img2 = cols.capture(L, rng(4)).astype(float) - spec.sensor.black_level_dn
    assert img2[80, 95] == sat and img2[79, 96] == 0


@pytest.mark.parametrize("mu", [0.05, 0.7, 3.0, 7.5, 9.99, 10.0, 23.0, 140.0, 499.0])
def test_shot_noise_is_poisson(kernel, mu):
    """No read noise, DSNU or PRNU, gain 1: a flat field's DN are Poisson(μ) counts, in every
    regime of the sampler (inversion, PTRS), by a chi-square test of the histogram."""
    from scipy import stats
    spec = small_spec(read_noise_e=0.0, dark_current_e_per_s=0.0, prnu=0.0, dsnu_e=0.0,
                      gain_dn_per_e=1.0, black_level_dn=0, bit_depth=16, full_well_e=60000)
    sen = S.Sensor.from_spec(spec)
    g = rng(12, "poisson", mu)
    x = np.concatenate([sen.capture(flat(sen, mu), g).ravel() for _ in range(4)]).astype(int)
    n = x.size
    assert abs(x.mean() - mu) < 5 * math.sqrt(mu / n)
    assert abs(x.var() / mu - 1) < 6 * math.sqrt(2 / n)
    # bins of at least 20 expected counts, the tails pooled
    lo, hi = int(stats.poisson.ppf(1e-4, mu)), int(stats.poisson.isf(1e-4, mu))
    k = np.arange(lo, hi + 1)
    expect = n * stats.poisson.pmf(k, mu)
    expect[0] += n * stats.poisson.cdf(lo - 1, mu)
    expect[-1] += n * stats.poisson.sf(hi, mu)
    seen = np.bincount(np.clip(x, lo, hi) - lo, minlength=k.size)
    edges, acc = [], 0.0                                  # merge bins to >= 20 expected
    for j, e in enumerate(expect):
        acc += e
        if acc >= 20:
            edges.append(j + 1)
            acc = 0.0
    edges[-1] = k.size
    cuts = [0] + edges
    E = np.array([expect[a:b].sum() for a, b in zip(cuts[:-1], cuts[1:])])
    O = np.array([seen[a:b].sum() for a, b in zip(cuts[:-1], cuts[1:])])
    if E.size > 1:
        p = stats.chi2.sf(((O - E) ** 2 / E).sum(), E.size - 1)
        assert p > 1e-4, (mu, p)


def test_capture_deterministic_and_independent_of_threads():
    """The same generator gives the same frame, whatever Dr.Jit's thread count (its draws are
    keyed by pixel); another generator another frame."""
    if not K.available():
        pytest.skip("Dr.Jit's LLVM backend is unavailable")
    import drjit as dr
    sen = S.Sensor.from_spec(small_spec(blooming=True))
    L = flat(sen, 300.0)
    L[40:44, 50:60] *= 30                                 # saturated: the bloom lines, too
    a = sen.capture(L, rng(5))
    n = dr.thread_count()
    try:
        dr.set_thread_count(1)
        b = sen.capture(L, rng(5))
    finally:
        dr.set_thread_count(n)
    assert np.array_equal(a, b) and not np.array_equal(a, sen.capture(L, rng(6)))


def test_capture_windows_are_the_frames_pixels(kernel):
    """Windows of a frame exposed alone: with the fused kernel exactly the pixels that the whole
    frame's capture gives there (fixed patterns, draws, a bloom inside the window); with the numpy
    chain other draws of the same statistics.  A window outside the frame is refused."""
    sen = S.Sensor.from_spec(small_spec(blooming=True))
    L = flat(sen, 300.0) * rng(1, "w").uniform(0.5, 1.5, sen.shape)
    L[40:44, 50:60] *= 30                                 # saturated and blooming
    full = sen.capture(L, rng(5))
    wins = [(8, 40, 60, 40), (100, 5, 20, 40), (0, 0, 10, 192), (150, 180, 10, 12)]
    crops = sen.capture_windows([L[y:y + h, x:x + w] for y, x, h, w in wins], [(y, x) for y, x, _, _ in wins],
                                rng(5))
    assert [c.shape for c in crops] == [(h, w) for _, _, h, w in wins]
    if kernel == "jit":
        for (y, x, h, w), c in zip(wins, crops):
            assert np.array_equal(c, full[y:y + h, x:x + w])
    else:
        a = np.concatenate([c[4:].ravel() for c in crops[1:]]).astype(float)
        b = np.concatenate([full[y + 4:y + h, x:x + w].ravel() for y, x, h, w in wins[1:]]).astype(float)
        assert not np.array_equal(a, b)
        assert abs(a.mean() - b.mean()) < 5 * b.std() / math.sqrt(a.size)
        assert a.std() / b.std() == pytest.approx(1, abs=5 / math.sqrt(a.size))
    with pytest.raises(ValueError, match="leaves"):
        sen.capture_windows([L[:10, :10]], [(155, 0)], rng(5))


def test_capture_rejects_bad_radiance(kernel):
    sen = S.Sensor.from_spec(small_spec())
    for bad in (np.nan, -1.0, np.inf):
        L = flat(sen, 10.0)
        L[3, 4] = bad
        with pytest.raises(ValueError, match="finite and non-negative"):
            sen.capture(L, rng(0))


# --------------------------------------------------------------------------- rolling shutter
def ci_scene(**sensor):
    d = _read_yaml(SCENES_DIR / "ci-small.yaml")
    d["camera"]["sensor"].update(sensor)
    return scene_from_dict(d)


@pytest.mark.parametrize("readout", ["rows", "columns"])
def test_stripe_period_is_one_over_f_row_time(readout):
    """The stripe period on a composed LED equals 1 / (f · row_time) lines within 1 %."""
    sc = ci_scene(readout=readout, row_time_s=2e-5, exposure_s=1e-5)
    cam = Camera.from_spec(sc.camera)
    H, W = cam.height, cam.width
    layer = np.zeros((H, W), np.float32)
    layer[40:440, 100:540] = 1.0                      # a big lit area (a large LED)
    lay = {"ambient": np.zeros((H, W), np.float32), "leds": {3: layer}}
    f = sc.leds.modulation.frequencies_hz[3]
    img = S.compose(lay, [3], sc, rng=rng(5))
    prof = img[40:440, 300] if readout == "rows" else img[240, 100:540]
    x = prof - 0.5
    rise = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    pos = rise + (-x[rise]) / (x[rise + 1] - x[rise])      # sub-line crossing positions
    period = np.polyfit(np.arange(len(pos)), pos, 1)[0]
    expect = 1.0 / (f * cam.row_time_s)
    assert len(pos) >= 8
    assert abs(period / expect - 1) < 0.01, (period, expect)


def test_line_weight_is_exposure_mean():
    sc = ci_scene(exposure_s=3.3e-5)
    cam = Camera.from_spec(sc.camera)
    H, W = cam.height, cam.width
    lay = {"ambient": np.zeros((H, W), np.float32), "leds": {0: np.ones((H, W), np.float32)}}
    img, w, t0 = S.compose(lay, [0], sc, rng=rng(6), return_weights=True)
    from benchmark.world.occ import led_waveforms
    wave = led_waveforms(sc.leds.modulation, [0], sc.seed)[0]
    for r in (0, 17, 233, H - 1):
        ts = t0 + r * cam.row_time_s + np.linspace(0, 3.3e-5, 200001)
        assert w[0][r] == pytest.approx(wave.value(ts).mean(), abs=2e-4)
        assert img[r, 5] == pytest.approx(w[0][r], abs=1e-6)


def test_compose_only_active_leds_and_ambient():
    sc = ci_scene()
    cam = Camera.from_spec(sc.camera)
    H, W = cam.height, cam.width
    lay = {"ambient": np.full((H, W), 0.25, np.float32),
           "leds": {i: np.full((H, W), 10.0 ** i, np.float32) for i in range(3)}}
    d = _read_yaml(SCENES_DIR / "ci-small.yaml")
    d["leds"]["modulation"] = {"type": "none"}
    plain = scene_from_dict(d)
    img = S.compose(lay, [0, 2], plain, rng=rng(7))
    assert np.allclose(img, 0.25 + 1 + 100)


@pytest.mark.parametrize("readout", ["rows", "columns"])
@pytest.mark.parametrize("has_ambient", [True, False])
def test_compose_of_sparse_layers_equals_dense(readout, has_ambient):
    """Split-render layers (binned bounce + direct tiles) compose to the frame of their dense
    layers, per-line weights and all, without being made dense."""
    from benchmark.render import LedLayers, PoseLayers, SparseLayer
    sc = ci_scene(readout=readout, row_time_s=2e-5, exposure_s=1e-5)
    cam = Camera.from_spec(sc.camera)
    H, W, f = cam.height, cam.width, 8
    g = np.random.default_rng(3)
    sparse = {i: SparseLayer(g.random((-(-H // f), -(-W // f)), dtype=np.float32), f, (H, W),
                             [(5 + 40 * i, 7 + 30 * i, g.random((12, 9), dtype=np.float32))])
              for i in range(sc.leds.n)}
    ambient = (g.random((H, W), dtype=np.float32) if has_ambient
               else np.zeros((H, W), np.float32))
    lay = PoseLayers(0, ambient, LedLayers(sparse), has_ambient=has_ambient)
    dense = {"ambient": ambient, "leds": {i: v.dense() for i, v in sparse.items()}}
    active = sc.leds.order[:5]
    a = S.compose(lay, active, sc, rng=rng(8))
    b = S.compose(dense, active, sc, rng=rng(8))
    assert a.dtype == np.float32 and a.shape == (H, W)
    assert np.allclose(a, b, rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------------- ISP, files, seeds
def test_encode_decode_roundtrip_and_determinism():
    sc = ci_scene()
    cam = Camera.from_spec(sc.camera)
    p = poses(sc)[1]
    lay = scene_layers(sc, p, cam, ss=4)
    sen = S.Sensor.from_spec(sc.camera)

    def frame(seed):
        rad = S.compose(lay, sc.leds.order[:4], sc, rng=rng(sc.seed, "t0", seed))
        return S.encode(sen.capture(rad, rng(sc.seed, "noise", seed)), sc.camera.sensor)

    a, b, c = frame(1), frame(1), frame(2)
    assert a == b and a != c
    img = sen.capture(S.compose(lay, [0], sc, rng=rng(9)), rng(10))
    assert img.dtype == np.uint16 and img.max() <= 1023
    assert np.array_equal(S.decode(S.encode(img, sc.camera.sensor)), img)


def test_phone_isp_jpeg_bayer_gamma():
    spec = CameraSpec.model_validate(camera_preset("sm-j730gm-front"))
    spec = spec.model_copy(update={"resolution_px": (160, 120), "principal_point_px": None})
    sen = S.Sensor.from_spec(spec)
    L = np.zeros(sen.shape)
    white_e = (sen.saturation_dn - spec.sensor.black_level_dn) / spec.sensor.gain_dn_per_e
    L[40:80, 60:100] = 0.3 * white_e / sen.electrons_per_radiance
    img = sen.capture(L, rng(11))
    assert img.dtype == np.uint8 and img.shape == (120, 160, 3)
    data = S.encode(img, spec.sensor)
    assert data[:2] == b"\xff\xd8"
    back = S.decode(data)
    assert back.shape == (120, 160, 3)
    assert np.abs(back.astype(int) - img.astype(int))[45:75, 65:95].mean() < 3
    # gamma 2.2: 30 % of full scale reads about 0.3^(1/2.2) of 255
    assert np.median(img[50:70, 70:90, 1]) == pytest.approx(255 * 0.3 ** (1 / 2.2), abs=8)
    assert S.encode(img, spec.sensor) == data
    cal = S.photometric_calibration(spec)
    assert cal["linear"] is False and cal["gamma"] == 2.2


def test_decode_errors_name_the_file(tmp_path):
    bad = tmp_path / "x.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(ValueError, match="x.png"):
        S.decode(bad)
    with pytest.raises(ValueError, match="missing.png"):
        S.decode(tmp_path / "missing.png")


def test_capture_rejects_wrong_shape():
    sen = S.Sensor.from_spec(small_spec())
    with pytest.raises(ValueError, match="shape"):
        sen.capture(np.zeros((10, 10)), rng(0))


def test_camera_files_load():
    for name in ("sm-j730gm-table", "sm-j730gm-front", "pixel-3-rear", "iphone-8-rear",
                 "pixel-3-front-wide", "lumia-1020-rear"):
        spec = CameraSpec.model_validate(camera_preset(name))
        cal = S.photometric_calibration(spec, scale=0.1)
        assert cal["dn_per_radiance"] > 0
    front = CameraSpec.model_validate(camera_preset("sm-j730gm-front"))
    w, h = front.resolution_px
    assert w * h == pytest.approx(13e6, rel=0.03) and front.pixel_size_mm == (0.00112, 0.00112)
