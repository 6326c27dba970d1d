"""Known answers for the core formulas (issue 31): each test computes its answer independently of
the code it checks, so that a one-line slip in a formula (a sign, a factor, a missing root, a
rescaling) fails it.  Fast: no render, numpy only (the sensor's JIT kernel where it runs)."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pandas as pd
import pytest

import test_sensor as TS
from benchmark import sensor as S
from benchmark.core.camera import Camera
from benchmark.core.frames import phone_rotation, rotvec_to_matrix
from benchmark.core.seeds import rng
from benchmark.scene import load_scene
from benchmark.score import bound as B
from benchmark.score.metrics import metrics, score_frames
from benchmark.sensor import kernel as SK
from benchmark.world.motion import Readout
from benchmark.world.occ import led_waveforms

kernel = TS.kernel     # the sensor tests' fixture: each sensor test on the JIT kernel and on numpy


# ================================================================ 1. the bound vs Monte Carlo
def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for a batch of rotation vectors (M, 3) → (M, 3, 3)."""
    th = np.linalg.norm(w, axis=-1)[:, None, None]
    Kx = np.zeros((len(w), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    Kx = Kx - Kx.transpose(0, 2, 1)
    t = np.where(th < 1e-8, 1.0, th)            # (the series' limits below 1e-8 rad)
    a = np.where(th < 1e-8, 1.0, np.sin(t) / t)
    b = np.where(th < 1e-8, 0.5, (1 - np.cos(t)) / t ** 2)
    return np.eye(3) + a * Kx + b * (Kx @ Kx)


def whitened_residuals(cam, X, R0, C0, p, obs, Linv):
    """(M, 2N) whitened residuals L⁻¹(project(pose) − obs) of poses R0·exp(p[:3]), C0 + p[3:]."""
    R, C = R0 @ so3_exp(p[:, :3]), C0 + p[:, 3:]
    Xc = np.einsum("mnk,mkj->mnj", X[None] - C[:, None, :], R)
    d = cam.project_cam(Xc) - obs
    return np.einsum("nij,mnj->mni", Linv, d).reshape(len(p), -1)


def gauss_newton_positions(cam, X, R0, C0, obs, Linv, iters=8, h=1e-6):
    """The ML camera centres of the (M, N, 2) observations: Gauss–Newton over the full 6-DoF pose,
    central-difference Jacobians (not the camera's own), started at the truth."""
    p = np.zeros((len(obs), 6))
    for _ in range(iters):
        r = whitened_residuals(cam, X, R0, C0, p, obs, Linv)
        J = np.stack([whitened_residuals(cam, X, R0, C0, p + h * e, obs, Linv)
                      - whitened_residuals(cam, X, R0, C0, p - h * e, obs, Linv)
                      for e in np.eye(6)], axis=-1) / (2 * h)
        JtJ, Jtr = np.einsum("mra,mrb->mab", J, J), np.einsum("mra,mr->ma", J, r)
        p -= np.linalg.solve(JtJ, Jtr[..., None])[..., 0]
    return C0 + p[:, 3:]


def radial_ellipses(uv, centre, s_major=0.6, s_minor=0.2):
    """Per-blob (σ_u, σ_v, ρ) and their 2×2 Σ built by hand: each noise ellipse 3:1 along its
    blob's radius from the principal point (|ρ| up to 0.8, σ_u ≠ σ_v)."""
    phi = np.arctan2(uv[:, 1] - centre[1], uv[:, 0] - centre[0])
    c, s = np.cos(phi), np.sin(phi)
    Q = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)            # (N, 2, 2)
    Sig = Q @ np.diag([s_major ** 2, s_minor ** 2]) @ Q.transpose(0, 2, 1)
    su, sv = np.sqrt(Sig[:, 0, 0]), np.sqrt(Sig[:, 1, 1])
    return su, sv, Sig[:, 0, 1] / (su * sv), Sig


def bound_rmse(cam, pose, X, su, sv, rho):
    """The bound through its public path from the noise table's columns."""
    return math.sqrt(np.trace(B.crlb_position_cov(cam, pose, X, cov_px=B.covariances(su, sv, rho))))


def test_bound_equals_monte_carlo_of_efficient_estimator():
    """ci-small's camera and 3×3 grid, a tilted pose; correlated anisotropic centroid noise.
    4000 draws solved by Gauss–Newton: efficiency = CRLB / RMSE_3D in [0.95, 1.05] (neither
    beaten nor loose).  The RMSE's relative standard error is s.d.(|e|²) / mean(|e|²) / (2√4000)
    = 0.8 % here (that ratio is ≈ 1.0), so ±5 % is 6 s.e.; the estimator's O(σ²) bias is 1–2 % of
    its RMSE (seeds 1–3 and 31 gave efficiencies 0.993–1.013)."""
    sc = load_scene("ci-small")
    cam, X = Camera.from_spec(sc.camera), sc.led_positions()
    R, C = phone_rotation(math.radians(25), math.radians(8), 0.7), np.array([0.9, 1.15, 0.4])
    uv = cam.project(X, R, C)
    assert np.all(cam.in_image(uv, 20))
    su, sv, rho, Sig = radial_ellipses(uv, (cam.cx, cam.cy))
    crlb = bound_rmse(cam, (R, C), X, su, sv, rho)
    # the frame is one where ρ's sign matters (radial vs tangential ellipses): flipped, the bound is
    # a third lower, so a sign slip in covariances() lands far outside the band
    assert abs(bound_rmse(cam, (R, C), X, su, sv, -rho) / crlb - 1) > 0.3
    A = np.linalg.cholesky(Sig)                                  # Σ = A Aᵀ, draws A z
    g = np.random.default_rng(31)
    obs = uv + np.einsum("nij,mnj->mni", A, g.standard_normal((4000, 9, 2)))
    C_hat = gauss_newton_positions(cam, X, R, C, obs, np.linalg.inv(A))
    rmse = math.sqrt(np.mean(np.sum((C_hat - C) ** 2, axis=1)))
    assert 0.95 <= crlb / rmse <= 1.05, (crlb, rmse)


# ============================================================ 2. projection and its Jacobians
COEFFS = {"k1": -0.25, "k2": 0.08, "p1": 2e-3, "p2": -1.5e-3, "k3": -0.03}
LENSES = [*COEFFS, "all"]


def lens_camera(which: str) -> Camera:
    """fx ≠ fy, off-centre principal point, one distortion coefficient non-zero (or all)."""
    dist = np.array([v if which in (k, "all") else 0.0 for k, v in COEFFS.items()])
    K = np.array([[410.0, 0.0, 322.5], [0.0, 395.0, 237.0], [0.0, 0.0, 1.0]])
    return Camera(K, dist, 640, 480)


def camera_points() -> np.ndarray:
    """Camera-frame points out to r = 0.85 (where k3·r⁶ is 1e-2 of r), depths 1.5–3 m."""
    x, y = np.meshgrid(np.linspace(-0.6, 0.6, 7), np.linspace(-0.6, 0.6, 7))
    z = np.linspace(1.5, 3.0, x.size)
    return np.column_stack([x.ravel() * z, y.ravel() * z, z])


@pytest.mark.parametrize("which", LENSES)
def test_project_equals_opencv_per_coefficient(which):
    """Camera.project = cv2.projectPoints to 1e-6 px (both are the same float64 polynomial: they
    agree to ~1e-12; 1e-6 is far below a coefficient's smallest effect here, ~1e-1 px)."""
    cam = lens_camera(which)
    R_wc, C = rotvec_to_matrix([0.2, -0.1, 0.4]), np.array([0.3, -0.2, 0.1])
    Xw = camera_points() @ R_wc.T + C
    rvec, _ = cv2.Rodrigues(R_wc.T)
    ref, _ = cv2.projectPoints(Xw, rvec, -R_wc.T @ C, cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(Xw, R_wc, C), ref[:, 0], atol=1e-6, rtol=0)


def central_difference(f, x: np.ndarray, h: float) -> np.ndarray:
    """d f / d x of f: (N, k) → (N, 2) at each row of x, (N, 2, k)."""
    cols = []
    for k in range(x.shape[1]):
        d = np.zeros(x.shape[1])
        d[k] = h
        cols.append((f(x + d) - f(x - d)) / (2 * h))
    return np.stack(cols, axis=-1)


# central differences with h = 3e-6 (m, rad) on pixel values ~500: truncation ~h² f‴ and round-off
# ~1e-16·500/h, together ≤ 4e-8 px per unit (worst seen, rotation columns) against entries up to
# 430; 2e-7 is 5 times that (a term of the distortion wrong by a factor moves entries by 1e-2+)
FD_H, FD_ATOL = 3e-6, 2e-7


@pytest.mark.parametrize("which", LENSES)
def test_projection_jacobian_cam_equals_finite_differences(which):
    cam = lens_camera(which)
    Xc = camera_points()
    J = cam.projection_jacobian_cam(Xc)
    num = central_difference(lambda P: cam.project_cam(P), Xc, FD_H)
    np.testing.assert_allclose(J, num, atol=FD_ATOL, rtol=0)


@pytest.mark.parametrize("which", LENSES)
def test_pose_jacobian_equals_finite_differences(which):
    """d(u, v)/d(δθ, δC) with the rotation perturbed on the right, R·exp([δθ]×)."""
    cam = lens_camera(which)
    R_wc, C = rotvec_to_matrix([0.2, -0.1, 0.4]), np.array([0.3, -0.2, 0.1])
    Xw = camera_points() @ R_wc.T + C
    J = cam.pose_jacobian(Xw, R_wc, C)
    for k in range(6):
        d = np.zeros(6)
        d[k] = FD_H
        up = cam.project(Xw, R_wc @ rotvec_to_matrix(d[:3]), C + d[3:])
        down = cam.project(Xw, R_wc @ rotvec_to_matrix(-d[:3]), C - d[3:])
        np.testing.assert_allclose(J[:, :, k], (up - down) / (2 * FD_H), atol=FD_ATOL, rtol=0)


# ====================================================================== 3. the sensor's noise
# Read noise large enough to be 6 % of the bright regime's variance (so a kernel that dropped it
# there is 10+ standard errors off), PRNU off (a flat field's spread is then temporal noise +
# DSNU), 12 bits (no ADC clip below the full well)
PTC_SENSOR = dict(read_noise_e=8.0, dsnu_e=2.0, prnu=0.0, gain_dn_per_e=0.5, bit_depth=12,
                  full_well_e=6000, black_level_dn=64, dark_current_e_per_s=50.0)
REGIMES = {"dark": 0.0, "mid": 100.0, "bright": 1500.0}     # mean e⁻ (inversion, PTRS, normal)


def ptc_sensor() -> S.Sensor:
    spec = TS.small_spec(**PTC_SENSOR).model_copy(update={"resolution_px": (512, 384)})
    return S.Sensor.from_spec(spec)


def flat_stats(sen: S.Sensor, electrons: float, seed: int):
    """(mean, variance, s.e. of each) of the DN of one flat-field frame's 196 608 pixels."""
    x = sen.capture(TS.flat(sen, electrons), rng(seed, "known-ptc", electrons)).astype(float).ravel()
    m, v = x.mean(), x.var()
    m4 = np.mean((x - m) ** 4)
    return m, v, math.sqrt(v / x.size), math.sqrt((m4 - v * v) / x.size)


def expected_dn(s, electrons: float) -> tuple[float, float]:
    """EMVA 1288: mean = black + K μ_e; variance = K² (μ_e + σ_read² + σ_DSNU²) + 1/12."""
    mu = electrons + s.dark_current_e_per_s * s.exposure_s
    K = s.gain_dn_per_e
    return s.black_level_dn + K * mu, K * K * (mu + s.read_noise_e ** 2 + s.dsnu_e ** 2) + 1 / 12


@pytest.mark.parametrize("regime", list(REGIMES))
def test_flat_field_mean_and_variance(kernel, regime):
    """Each regime's mean and variance against the configured gain, read noise and DSNU, within
    5 standard errors (the DSNU map's own sample variance adds 0.3 % of σ_DSNU², below 0.1 s.e.)."""
    sen = ptc_sensor()
    m, v, se_m, se_v = flat_stats(sen, REGIMES[regime], 1)
    em, ev = expected_dn(sen.spec, REGIMES[regime])
    assert abs(m - em) < 5 * se_m, (m, em)
    assert abs(v - ev) < 5 * se_v, (v, ev)


def test_photon_transfer_gain_and_read_noise(kernel):
    """Dark and bright frames → K = Δvariance / Δmean and σ_read = √((σ²_dark − 1/12)/K² − σ²_DSNU
    − dark e⁻): K within 1.5 % (its s.e. is 0.35 %), σ_read within 1 % (s.e. 0.2 %)."""
    sen = ptc_sensor()
    s = sen.spec
    md, vd, _, _ = flat_stats(sen, REGIMES["dark"], 2)
    mb, vb, _, _ = flat_stats(sen, REGIMES["bright"], 2)
    K = (vb - vd) / (mb - md)
    read = math.sqrt((vd - 1 / 12) / K ** 2 - s.dsnu_e ** 2 - s.dark_current_e_per_s * s.exposure_s)
    assert abs(K / s.gain_dn_per_e - 1) < 0.015, K
    assert abs(read / s.read_noise_e - 1) < 0.01, read


@pytest.mark.parametrize("regime", list(REGIMES))
def test_jit_kernel_matches_numpy_chain(monkeypatch, regime):
    """The fused kernel and the numpy chain draw other numbers from the same distribution: mean
    and variance per regime agree within 4 combined standard errors."""
    if not SK.available():
        pytest.skip("Dr.Jit's LLVM backend is unavailable: there is no kernel to compare")
    sen = ptc_sensor()
    jm, jv, jsm, jsv = flat_stats(sen, REGIMES[regime], 3)
    monkeypatch.setenv("OCCBENCH_SENSOR_KERNEL", "numpy")
    nm, nv, nsm, nsv = flat_stats(sen, REGIMES[regime], 3)
    assert abs(jm - nm) < 4 * math.hypot(jsm, nsm), (jm, nm)
    assert abs(jv - nv) < 4 * math.hypot(jsv, nsv), (jv, nv)


# ===================================================================== 4. the rolling shutter
def independent_weights(wave, n_lines, t0, line_time, exposure, lines, n=20000):
    """Each line's weight by brute force: the waveform's value at n midpoints of its window."""
    tau = (np.arange(n) + 0.5) / n * exposure
    return np.array([wave.value(t0 + s * line_time + tau).mean() for s in lines])


def sample_lines(n_lines: int) -> np.ndarray:
    return np.unique(np.r_[np.arange(0, n_lines, 7), n_lines - 1])


@pytest.mark.parametrize("readout", ["rows", "columns"])
@pytest.mark.parametrize("scale", [1.0, 0.5, 0.25])
@pytest.mark.parametrize("exposure", [2e-5, 1.3e-4])
def test_compose_line_weights_are_window_means(readout, scale, exposure):
    """compose's weight of line s = the mean of value(t) over [t0 + s·lt, … + exposure], with
    lt = row_time · (lines at full resolution) / (lines rendered).  The midpoint rule errs by at
    most half a sample per edge in a window (≤ 2 edges here): 5e-5; tolerance 1e-4."""
    sc = TS.ci_scene(readout=readout, row_time_s=5e-5, exposure_s=exposure)
    w0, h0 = sc.camera.resolution_px
    H, W = round(h0 * scale), round(w0 * scale)
    full, n_lines = (h0, H) if readout == "rows" else (w0, W)
    leds = [0, 8]                                                   # 2 kHz and 6 kHz
    lay = {"ambient": np.zeros((H, W), np.float32),
           "leds": {i: np.ones((H, W), np.float32) for i in leds}}
    img, w, t0 = S.compose(lay, leds, sc, t0=0.123456, return_weights=True)
    line_time = sc.camera.sensor.row_time_s * full / n_lines
    lines = sample_lines(n_lines)
    waves = led_waveforms(sc.leds.modulation, leds, sc.seed)
    total = 0.0
    for i in leds:
        ref = independent_weights(waves[i], n_lines, t0, line_time, exposure, lines)
        np.testing.assert_allclose(w[i][lines], ref, atol=1e-4, rtol=0)
        total = total + ref
    profile = img[lines, W // 2] if readout == "rows" else img[H // 2, lines]
    np.testing.assert_allclose(profile, total, atol=2e-4, rtol=0)   # along the readout axis


@pytest.mark.parametrize("readout", ["rows", "columns"])
@pytest.mark.parametrize("scale", [0.5, 0.25, 0.33])
def test_line_time_at_scale(readout, scale):
    """Camera.from_spec(spec, scale).row_time_s and Readout.of(...).line_time_s are
    row_time · lines_full / lines_rendered (rounding only: 1e-12).  At 0.33 the two axes round
    differently (211/640 ≠ 158/480), which tells the rows' factor from the columns'."""
    sc = TS.ci_scene(readout=readout, row_time_s=5e-5)
    w0, h0 = sc.camera.resolution_px
    full = h0 if readout == "rows" else w0
    expect = 5e-5 * full / round(full * scale)
    cam = Camera.from_spec(sc.camera, scale)
    assert cam.row_time_s == pytest.approx(expect, rel=1e-12)
    ro = Readout.of(sc, cam)
    assert ro.line_time_s == pytest.approx(expect, rel=1e-12)
    assert ro.n_lines == round(full * scale)


# ================================================================================ 5. scoring
def hand_table() -> pd.DataFrame:
    """Solver a: three good frames (errors (3,4,0), (0,−6,8), (12,0,−16) cm: PE 5, 10, 20 cm),
    a wrong root (PE 30 cm > 25), a solver failure with a good estimate, and no estimate; solver
    b: one good frame (PE 5 cm)."""
    err = [(0.03, 0.04, 0.0), (0.0, -0.06, 0.08), (0.12, 0.0, -0.16), (0.1, 0.2, 0.2),
           (0.01, 0.0, 0.0), (np.nan, np.nan, np.nan), (0.0, 0.03, -0.04)]
    true = np.array([[1.0, 2.0, 0.5]] * len(err))
    est = true + np.array(err)
    return pd.DataFrame({"frame_id": range(7), "solver": ["a"] * 6 + ["b"], "led_count": 9,
                         "ok": [True, True, True, True, False, True, True],
                         "x_m": est[:, 0], "y_m": est[:, 1], "z_m": est[:, 2],
                         "true_x_m": true[:, 0], "true_y_m": true[:, 1], "true_z_m": true[:, 2]})


# by hand, over a's good frames (PE 0.05, 0.1, 0.2); eq. 2 adds the wrong root (0.3)
EXPECT_A = {"n_frames": 6, "n_ok": 3, "n_no_estimate": 2, "fail_rate": 0.5,
            "rmse_x_m": math.sqrt((0.03 ** 2 + 0.12 ** 2) / 3),
            "rmse_y_m": math.sqrt((0.04 ** 2 + 0.06 ** 2) / 3),
            "rmse_z_m": math.sqrt((0.08 ** 2 + 0.16 ** 2) / 3),
            "rmse_3d_m": math.sqrt((0.0025 + 0.01 + 0.04) / 3),
            "rmse_eq2_3d_m": math.sqrt((0.0025 + 0.01 + 0.04 + 0.09) / 4),
            "mean_m": 0.35 / 3, "median_m": 0.1,
            "p90_m": 0.1 + 0.8 * (0.2 - 0.1),            # numpy's linear rule: rank 0.9·2 = 1.8
            "max_m": 0.2}


def test_score_frames_failures_and_errors():
    sf = score_frames(hand_table(), fail_threshold_m=0.25)
    assert list(sf["failure"]) == ["", "", "", "wrong_root", "solver", "no_estimate", ""]
    np.testing.assert_allclose(sf["pe_m"][:5], [0.05, 0.1, 0.2, 0.3, 0.01], rtol=1e-12)
    np.testing.assert_allclose(sf["ez"][:4], [0.0, 0.08, -0.16, 0.2], atol=1e-12)


def test_metrics_against_hand_computed_numbers():
    """Every figure to 1e-12 (float64 sums of a few terms: ~1e-16)."""
    m = metrics(score_frames(hand_table(), fail_threshold_m=0.25)).set_index("solver")
    for col, want in EXPECT_A.items():
        assert m.loc["a", col] == pytest.approx(want, rel=1e-12, abs=1e-15), col
    assert m.loc["b", "rmse_3d_m"] == pytest.approx(0.05, rel=1e-12)
    assert m.loc["b", "fail_rate"] == 0.0 and m.loc["b", "n_frames"] == 1


def test_failure_rate_over_the_solvable_frames():
    """Solver a's six frames with 5, 3, 2, 4, 1, 3 LEDs whole in view: four solvable (≥ 3); of
    them the wrong root (frame 3) and the missing estimate (frame 5) failed: 2 of 4."""
    t = hand_table()
    t["captured_leds"] = [5, 3, 2, 4, 1, 3, 6]
    m = metrics(score_frames(t, fail_threshold_m=0.25)).set_index("solver")
    assert m.loc["a", "n_solvable"] == 4 and m.loc["a", "fail_rate_solvable"] == pytest.approx(0.5)
    assert m.loc["a", "fail_rate"] == pytest.approx(0.5)          # over all six: 3 of 6
    assert m.loc["b", "n_solvable"] == 1 and m.loc["b", "fail_rate_solvable"] == 0.0
    no_truth = metrics(score_frames(hand_table(), fail_threshold_m=0.25))
    assert no_truth["fail_rate_solvable"].isna().all()             # unknown, not zero
