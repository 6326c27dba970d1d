"""Scoring, metrics and the Cramér–Rao bound (benchmark/score/metrics.py): known answers.

The bound is checked against a Monte Carlo run of an efficient estimator: the maximum-likelihood
pose (Gauss–Newton over the full 6-DoF pose, from a perturbed start) from noisy projections with
known σ, 2000 trials.  Its Jacobian is taken by central differences of ``Camera.project`` through an
explicit Rodrigues formula, so the check is independent of ``Camera.pose_jacobian``.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from benchmark.score import metrics as ev
from benchmark.core.camera import Camera
from benchmark.core.frames import LedMap, Pose, phone_rotation, quat_from_matrix, rot_z


# ------------------------------------------------------------------------------------- scoring
def _frame(fid, est, truth=(1.0, 1.0, 0.0), ok=True, solver="s", k=4, t=10.0, **kw):
    return dict(frame_id=fid, pose_id=0, led_count=k, captured_leds=k, solver=solver, ok=ok,
                reason="" if ok else "gave up", x_m=est[0], y_m=est[1], z_m=est[2],
                true_x_m=truth[0], true_y_m=truth[1], true_z_m=truth[2], time_ms=t, **kw)


NAN3 = (np.nan, np.nan, np.nan)


def hand_table() -> pd.DataFrame:
    return pd.DataFrame([
        _frame("a", (1.03, 0.96, 0.0), t=1.0),            # PE 0.05
        _frame("b", (1.0, 1.0, 0.12), t=2.0),             # PE 0.12
        _frame("c", (1.3, 1.0, 0.4), t=3.0),              # PE 0.5: a wrong root
        _frame("d", NAN3, ok=False, t=4.0),               # the solver gave up
        _frame("e", NAN3, ok=True, t=np.nan),             # "ok" but no estimate
    ])


def test_score_frames_hand_computed():
    pf = hand_table()
    before = pf.copy()
    s = ev.score_frames(pf)
    pd.testing.assert_frame_equal(pf, before)             # input untouched
    np.testing.assert_allclose(s["ex"][:3], [0.03, 0.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(s["ey"][:3], [-0.04, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s["ez"][:3], [0.0, 0.12, 0.4], atol=1e-12)
    np.testing.assert_allclose(s["pe_m"][:3], [0.05, 0.12, 0.5], atol=1e-12)
    assert s["pe_m"][3:].isna().all()
    assert s["failed"].tolist() == [False, False, True, True, True]
    assert s["failure"].tolist() == ["", "", "wrong_root", "solver", "no_estimate"]
    # A looser threshold accepts the far estimate.
    assert ev.score_frames(pf, fail_threshold_m=0.6)["failed"].tolist() == [False, False, False, True, True]
    with pytest.raises(ValueError, match="missing column"):
        ev.score_frames(pf.drop(columns=["true_z_m"]))


def test_metrics_hand_computed():
    m = ev.metrics(ev.score_frames(hand_table()))
    assert len(m) == 1
    r = m.iloc[0]
    assert (r["solver"], r["led_count"], r["n_frames"], r["n_ok"]) == ("s", 4, 5, 2)
    assert r["fail_rate"] == pytest.approx(3 / 5)
    # eq. 2 over the two good frames
    assert r["rmse_x_m"] == pytest.approx(np.sqrt((0.03 ** 2 + 0) / 2))
    assert r["rmse_y_m"] == pytest.approx(np.sqrt((0.04 ** 2 + 0) / 2))
    assert r["rmse_z_m"] == pytest.approx(np.sqrt((0 + 0.12 ** 2) / 2))
    assert r["rmse_3d_m"] == pytest.approx(np.sqrt((0.05 ** 2 + 0.12 ** 2) / 2))
    assert r["rmse_3d_m"] ** 2 == pytest.approx(r["rmse_x_m"] ** 2 + r["rmse_y_m"] ** 2 + r["rmse_z_m"] ** 2)
    assert r["mean_m"] == pytest.approx(0.085)
    assert r["median_m"] == pytest.approx(0.085)
    assert r["p90_m"] == pytest.approx(0.05 + 0.9 * 0.07)
    assert r["max_m"] == pytest.approx(0.12)
    assert r["median_time_ms"] == pytest.approx(2.5)         # every frame with a time, failed or not
    assert np.isnan(r["crlb_rmse_3d_m"]) and np.isnan(r["efficiency"])


def test_eq2_over_every_estimate_beside_the_success_only_rmse():
    """The study's eq. 2 pools the wrong root (frame c, PE 0.5 m) with the good frames; the
    success-only RMSE leaves it out; neither can hold the two frames with no estimate."""
    r = ev.metrics(ev.score_frames(hand_table())).iloc[0]
    assert (r["n_frames"], r["n_ok"], r["n_no_estimate"], r["fail_threshold_m"]) == (5, 2, 2, 0.25)
    assert r["rmse_eq2_x_m"] == pytest.approx(np.sqrt((0.03 ** 2 + 0 + 0.3 ** 2) / 3), rel=1e-12)
    assert r["rmse_eq2_y_m"] == pytest.approx(np.sqrt((0.04 ** 2 + 0 + 0) / 3), rel=1e-12)
    assert r["rmse_eq2_z_m"] == pytest.approx(np.sqrt((0 + 0.12 ** 2 + 0.4 ** 2) / 3), rel=1e-12)
    assert r["rmse_eq2_3d_m"] == pytest.approx(np.sqrt((0.05 ** 2 + 0.12 ** 2 + 0.5 ** 2) / 3), rel=1e-12)
    assert r["rmse_3d_m"] == pytest.approx(np.sqrt((0.05 ** 2 + 0.12 ** 2) / 2), rel=1e-12)
    # a threshold beyond the far frame: it is a success, and the two RMSEs are one
    w = ev.metrics(ev.score_frames(hand_table(), fail_threshold_m=0.6)).iloc[0]
    assert (w["n_ok"], w["n_no_estimate"], w["fail_threshold_m"]) == (3, 2, 0.6)
    for ax in ("x", "y", "z", "3d"):
        assert w[f"rmse_{ax}_m"] == w[f"rmse_eq2_{ax}_m"] == pytest.approx(r[f"rmse_eq2_{ax}_m"], rel=1e-12)
    # frames scored with different thresholds in one group: the group's threshold is undefined
    mixed = pd.concat([ev.score_frames(hand_table()), ev.score_frames(hand_table(), fail_threshold_m=0.6)])
    assert np.isnan(ev.metrics(mixed).iloc[0]["fail_threshold_m"])


def test_metrics_groups_columns_and_crlb_aggregate():
    rows = []
    for solver, scale in (("b", 2.0), ("a", 1.0)):
        for k in (9, 3):
            for i, (e, bound) in enumerate([(0.01, 0.004), (0.02, 0.003), (0.9, 0.002)]):
                rows.append(_frame(f"f{k}{i}", (1 + e * scale, 1.0, 0.0), solver=solver, k=k,
                                   crlb_rmse_3d_m=bound, crlb_x_m=bound / 2))
        rows[-1]["captured_leds"] = 2
    pf = pd.DataFrame(rows)
    m = ev.metrics(ev.score_frames(pf))
    assert list(m.columns[:2]) == ["solver", "led_count"]
    assert set(ev.METRIC_COLUMNS) <= set(m.columns)
    assert list(zip(m["solver"], m["led_count"])) == [("a", 3), ("a", 9), ("b", 3), ("b", 9)]
    a9 = m[(m.solver == "a") & (m.led_count == 9)].iloc[0]
    assert a9["fail_rate"] == pytest.approx(1 / 3)           # 0.9 m is a wrong root
    assert a9["rmse_3d_m"] == pytest.approx(np.sqrt((0.01 ** 2 + 0.02 ** 2) / 2))
    # The bound over the same (good) frames as the RMSE, and over every frame.
    assert a9["crlb_rmse_3d_m"] == pytest.approx(np.sqrt((0.004 ** 2 + 0.003 ** 2) / 2))
    assert a9["crlb_rmse_3d_all_m"] == pytest.approx(np.sqrt((0.004 ** 2 + 0.003 ** 2 + 0.002 ** 2) / 3))
    assert a9["crlb_rmse_x_m"] == pytest.approx(a9["crlb_rmse_3d_m"] / 2)
    assert a9["efficiency"] == pytest.approx(a9["crlb_rmse_3d_m"] / a9["rmse_3d_m"])
    assert ev.aggregate_crlb([0.004, 0.003]) == pytest.approx(a9["crlb_rmse_3d_m"])

    assert a9["n_bound_frames"] == 2

    # A good frame without a bound (an LED it used has no measured noise: a cut panel) is left out
    # of the bound and of the RMSE the efficiency divides by, and out of n_bound_frames.
    pf2 = pf.copy()
    pf2.loc[(pf2.solver == "a") & (pf2.frame_id == "f91"), "crlb_rmse_3d_m"] = np.nan
    b9 = ev.metrics(ev.score_frames(pf2)).set_index(["solver", "led_count"]).loc[("a", 9)]
    assert b9["rmse_3d_m"] == pytest.approx(a9["rmse_3d_m"])
    assert b9["crlb_rmse_3d_m"] == pytest.approx(0.004)
    assert b9["efficiency"] == pytest.approx(0.004 / 0.01)
    assert b9["n_bound_frames"] == 1

    mc = ev.metrics(ev.score_frames(pf), by=("solver", "captured_leds"))
    assert list(mc.columns[:2]) == ["solver", "captured_leds"]
    assert mc.groupby("solver")["n_frames"].sum().tolist() == [6, 6]
    assert 2 in set(mc["captured_leds"])
    assert len(ev.metrics(ev.score_frames(pf.iloc[:0]))) == 0
    # a solved frame whose camera-only bound is infinite (< 3 LEDs; the solver had other help)
    pf.loc[0, "crlb_rmse_3d_m"] = np.inf
    r = ev.metrics(ev.score_frames(pf)).iloc[3]
    assert (r["solver"], r["led_count"]) == ("b", 9)
    assert np.isinf(r["crlb_rmse_3d_m"]) and np.isnan(r["efficiency"]) and np.isfinite(r["rmse_3d_m"])


# ------------------------------------------------------------------------- the bound: fixtures
def ci_camera(dist=(-0.12, 0.03, 0.001, -0.0008, 0.0)) -> Camera:
    K = np.array([[400.0, 0.0, 322.5], [0.0, 400.0, 237.0], [0.0, 0.0, 1.0]])
    return Camera(K=K, dist=np.asarray(dist, dtype=float), width=640, height=480)


def paper_camera() -> Camera:
    """The study's Table II camera, literally: fx = 500, fy = 1000 px."""
    K = np.array([[500.0, 0.0, 1548.0], [0.0, 1000.0, 2064.0], [0.0, 0.0, 1.0]])
    return Camera(K=K, dist=np.zeros(5), width=3096, height=4128)


def led_grid(height=2.2) -> np.ndarray:
    xs = np.array([0.5, 1.0, 1.5])
    g = np.array([[x, y, height] for y in xs for x in xs])
    return g[[0, 2, 6, 8, 4, 1, 7, 3, 5]]                    # activation order: corners, centre, edges


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) → matrices, the explicit formula (exact at tiny angles)."""
    th = np.linalg.norm(w, axis=-1, keepdims=True)
    k = w / np.where(th > 0, th, 1.0)
    Kx = np.zeros(w.shape[:-1] + (3, 3))
    Kx[..., 0, 1], Kx[..., 0, 2], Kx[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    Kx[..., 1, 0], Kx[..., 2, 0], Kx[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    return np.eye(3) + np.sin(th)[..., None] * Kx + (1 - np.cos(th))[..., None] * Kx @ Kx


def project_batch(cam: Camera, X: np.ndarray, R: np.ndarray, C: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations and (T, 3) centres → (T, N, 2) pixels, through Camera.project_cam."""
    return cam.project_cam(np.einsum("tnk,tkj->tnj", X[None] - C[:, None], R))


def numeric_pose_jacobian(cam, X, R, C, h=1e-6) -> np.ndarray:
    """d(u, v)/d(δθ, δC) (2N, 6) by central differences, δθ on the right as in pose_jacobian."""
    J = np.empty((2 * len(X), 6))
    for a in range(6):
        d = np.zeros(6)
        d[a] = h
        up = cam.project(X, R @ rodrigues(d[:3]), C + d[3:])
        dn = cam.project(X, R @ rodrigues(-d[:3]), C - d[3:])
        J[:, a] = ((up - dn) / (2 * h)).ravel()
    return J


def ml_positions(cam, X, R0, C0, obs, iters=10, h=1e-6, seed=5):
    """Maximum-likelihood pose per trial (T trials at once): Gauss–Newton, numeric Jacobian."""
    T = len(obs)
    g = np.random.default_rng(seed)
    R = R0 @ rodrigues(g.normal(0, 0.01, (T, 3)))            # start ~0.6° and ~1 cm away
    C = C0 + g.normal(0, 0.01, (T, 3))
    for _ in range(iters):
        r = (obs - project_batch(cam, X, R, C)).reshape(T, -1)
        J = np.empty(r.shape + (6,))
        for a in range(6):
            d = np.zeros((T, 6))
            d[:, a] = h
            up = project_batch(cam, X, R @ rodrigues(d[:, :3]), C + d[:, 3:])
            dn = project_batch(cam, X, R @ rodrigues(-d[:, :3]), C - d[:, 3:])
            J[..., a] = ((up - dn) / (2 * h)).reshape(T, -1)
        JtJ = np.einsum("tia,tib->tab", J, J)
        step = np.linalg.solve(JtJ, np.einsum("tia,ti->ta", J, r)[..., None])[..., 0]
        R = R @ rodrigues(step[:, :3])
        C = C + step[:, 3:]
    return C, float(np.abs(step).max())


MC_CASES = {
    # name: (camera, R_wc, C, number of LEDs, σ px)
    "ci-small lens, tilted and yawed, 4 LEDs": (ci_camera(), phone_rotation(np.radians(25), np.radians(6), np.radians(40)),
                                                np.array([1.15, 0.85, 0.1]), 4, 0.5),
    "strong barrel distortion, 9 LEDs": (ci_camera((-0.35, 0.12, 0.0, 0.0, -0.02)),
                                         phone_rotation(np.radians(-70), np.radians(8), np.radians(200)),
                                         np.array([0.9, 1.2, 0.3]), 9, 0.8),
    "the study's camera, flat (R = I), 3 LEDs": (paper_camera(), np.eye(3), np.array([1.25, 0.75, 0.0]), 3, 0.5),
}


@pytest.mark.parametrize("case", list(MC_CASES))
def test_crlb_matches_monte_carlo(case):
    cam, R0, C0, n, sigma = MC_CASES[case]
    X = led_grid(2.2 if cam.width == 640 else 2.0)[:n]
    uv0 = cam.project(X, R0, C0)
    assert cam.in_image(uv0).all()
    T = 2000
    obs = uv0 + np.random.default_rng(3).normal(0, sigma, (T,) + uv0.shape)
    C_hat, last_step = ml_positions(cam, X, R0, C0, obs)
    assert last_step < 1e-7, "Gauss–Newton did not converge"
    e = C_hat - C0
    cov = ev.crlb_position_cov(cam, Pose(0, C0, R0), X, sigma)
    bound = np.sqrt(np.trace(cov))
    mc = np.sqrt(np.mean(np.sum(e ** 2, axis=1)))
    assert bound == pytest.approx(ev.crlb_rmse_3d(cam, (R0, C0), X, sigma))
    # Monte Carlo error at the bound: |e|² has mean tr B and variance 2 tr(B²), so the mean of T
    # draws has relative s.e. sqrt(2 tr(B²) / T) / tr B and its root half that (1.1 % here); an
    # axis's mean square has relative s.e. sqrt(2 / T), its RMS 1 / sqrt(2 T) (1.6 %)
    se = math.sqrt(2 * np.trace(cov @ cov) / T) / np.trace(cov) / 2
    assert abs(mc / bound - 1) <= 3 * se, f"MC RMSE {mc * 1e3:.3f} mm vs CRLB {bound * 1e3:.3f} mm (s.e. {se:.3%})"
    per_axis = np.sqrt(np.mean(e ** 2, axis=0) / np.diag(cov))
    np.testing.assert_allclose(per_axis, 1.0, atol=3 / math.sqrt(2 * T))


def test_crlb_includes_the_distortion_jacobian():
    """With strong distortion, a bound that ignored d(distort)/d(x) would miss the Monte Carlo."""
    cam, R0, C0, n, sigma = MC_CASES["strong barrel distortion, 9 LEDs"]

    class NoDistortionJacobian(Camera):
        def _distort_jacobian(self, xn):
            return np.broadcast_to(np.eye(2), xn.shape[:-1] + (2, 2))

    naive = NoDistortionJacobian(K=cam.K, dist=cam.dist, width=cam.width, height=cam.height)
    X = led_grid()[:n]
    full = ev.crlb_rmse_3d(cam, (R0, C0), X, sigma)
    wrong = ev.crlb_rmse_3d(naive, (R0, C0), X, sigma)
    assert abs(wrong / full - 1) > 0.10


def test_fisher_information_matches_numeric_jacobian_at_identity():
    """R = I exactly (a phone flat on the floor, yaw 0): where cv2.Rodrigues-based numeric
    Jacobians silently lose the rotation columns."""
    cam = ci_camera()
    X = led_grid()[:6]
    for R, C in [(np.eye(3), np.array([1.0, 1.0, 0.0])),
                 (phone_rotation(0.3, 0.1, 1.0), np.array([0.8, 1.3, 0.5]))]:
        Jn = numeric_pose_jacobian(cam, X, R, C)
        F = ev.fisher_information(cam, (R, C), X, 0.7)
        np.testing.assert_allclose(F, Jn.T @ Jn / 0.7 ** 2, rtol=1e-6, atol=1e-6 * np.abs(F).max())


def test_crlb_scales_linearly_with_sigma():
    cam = ci_camera()
    R, C = phone_rotation(0.4, 0.05, 0.3), np.array([1.1, 0.9, 0.0])
    X = led_grid()[:5]
    base = ev.crlb_rmse_3d(cam, (R, C), X, 1.0)
    assert np.isfinite(base) and base > 0
    for s in (0.05, 0.3, 2.0, 7.5):
        assert ev.crlb_rmse_3d(cam, (R, C), X, s) == pytest.approx(s * base, rel=1e-9)
        np.testing.assert_allclose(ev.crlb_position_cov(cam, (R, C), X, s),
                                   s ** 2 * ev.crlb_position_cov(cam, (R, C), X, 1.0), rtol=1e-9, atol=0)
    # The general (per-axis, per-LED) σ paths agree with the scalar one.
    assert ev.crlb_rmse_3d(cam, (R, C), X, np.array([2.0, 2.0])) == pytest.approx(2 * base, rel=1e-9)
    assert ev.crlb_rmse_3d(cam, (R, C), X, np.full(5, 3.0)) == pytest.approx(3 * base, rel=1e-9)
    aniso = ev.crlb_rmse_3d(cam, (R, C), X, np.array([1.0, 2.0]))
    assert base < aniso < 2 * base
    assert ev.crlb_rmse_3d(cam, (R, C), X, 0.0) == 0.0
    assert np.isnan(ev.crlb_rmse_3d(cam, (R, C), X, np.nan))
    with pytest.raises(ValueError):
        ev.crlb_position_cov(cam, (R, C), X, -1.0)


def test_crlb_more_leds_never_worse_and_unobservable_cases():
    cam = ci_camera()
    R, C = rot_z(0.2), np.array([1.0, 1.0, 0.0])
    X = led_grid()
    b = [ev.crlb_rmse_3d(cam, (R, C), X[:k], 0.5) for k in range(3, 10)]
    assert all(np.isfinite(b))
    assert all(later <= earlier * (1 + 1e-12) for earlier, later in zip(b, b[1:]))
    assert np.isinf(ev.crlb_rmse_3d(cam, (R, C), X[:2], 0.5))                 # 2 LEDs
    line = np.array([[0.5, 1.0, 2.2], [1.0, 1.0, 2.2], [1.5, 1.0, 2.2]])
    assert np.isinf(ev.crlb_rmse_3d(cam, (R, C), line, 0.5))                  # 3 LEDs on a line


def test_frame_crlb_per_frame():
    cam = ci_camera()
    X = led_grid()
    leds = LedMap(ids=np.arange(9) + 100, positions=X, radius_m=np.full(9, 0.04), frequency_hz=np.zeros(9))
    poses = [(phone_rotation(0.4, 0.0), np.array([1.0, 1.0, 0.0])),
             (phone_rotation(-0.2, 0.1, 2.0), np.array([0.8, 1.2, 0.0])),
             (np.eye(3), np.array([1.0, 1.0, 0.0]))]
    truth = pd.DataFrame([dict(frame_id=f"frame_{i}", x_m=C[0], y_m=C[1], z_m=C[2],
                               **dict(zip(("qw", "qx", "qy", "qz"), quat_from_matrix(R))))
                          for i, (R, C) in enumerate(poses)])
    used = pd.DataFrame([dict(frame_id="frame_0", led_id=100 + i) for i in range(5)]
                        + [dict(frame_id="frame_1", led_id=100 + i) for i in range(9)]
                        + [dict(frame_id="frame_1", led_id=-1), dict(frame_id="frame_1", led_id=555)]
                        + [dict(frame_id="frame_2", led_id=100), dict(frame_id="frame_2", led_id=101)])
    out = ev.frame_crlb(cam, truth, used, leds, {"frame_0": 0.5, "frame_1": 0.25, "frame_2": 0.5})
    assert out["frame_id"].tolist() == ["frame_0", "frame_1", "frame_2"]
    assert out["n_leds_bound"].tolist() == [5, 9, 2]
    for i, (k, s) in enumerate([(5, 0.5), (9, 0.25)]):
        R, C = poses[i]
        cov = ev.crlb_position_cov(cam, (R, C), X[:k], s)
        assert out["crlb_rmse_3d_m"][i] == pytest.approx(np.sqrt(np.trace(cov)), rel=1e-6)
        assert out["crlb_x_m"][i] == pytest.approx(np.sqrt(cov[0, 0]), rel=1e-6)
    assert np.isinf(out["crlb_rmse_3d_m"][2])
    # the LED map as leds.csv, and one σ for all
    leds_df = pd.DataFrame({"led_id": leds.ids, "x_m": X[:, 0], "y_m": X[:, 1], "z_m": X[:, 2]})
    one = ev.frame_crlb(cam, truth, used, leds_df, 0.5)
    assert one["crlb_rmse_3d_m"][0] == pytest.approx(out["crlb_rmse_3d_m"][0])
    assert one["crlb_rmse_3d_m"][1] == pytest.approx(2 * out["crlb_rmse_3d_m"][1])
    # integer frame ids (as the dataset reader gives them) with σ per frame as a Series
    t_int = truth.assign(frame_id=[0, 1, 2])
    u_int = used.assign(frame_id=used.frame_id.str.removeprefix("frame_").astype(int))
    num = ev.frame_crlb(cam, t_int, u_int, leds, pd.Series({0: 0.5, 1: 0.25, 2: 0.5}))
    assert num["frame_id"].tolist() == [0, 1, 2]
    np.testing.assert_allclose(num["crlb_rmse_3d_m"], out["crlb_rmse_3d_m"])


# ----------------------------------------------------------------------------- centroid noise
def _centroid_tables(g, sigma, n_frames, n_leds=9, outlier_frac=0.0, prefix="f"):
    truth, det = [], []
    for f in range(n_frames):
        for i in range(n_leds):
            u, v = g.uniform(0, 640), g.uniform(0, 480)
            fid = f"{prefix}{f}"
            truth.append(dict(frame_id=fid, led_id=i, u_px=u, v_px=v, visible=1))
            du, dv = g.normal(0, sigma, 2)
            if g.random() < outlier_frac:
                du, dv = g.uniform(5, 40, 2) * g.choice([-1, 1], 2)
            det.append(dict(frame_id=fid, led_id=i, u_px=u + du, v_px=v + dv))
        det.append(dict(frame_id=fid, led_id=-1, u_px=1.0, v_px=1.0))                  # unknown id
        truth.append(dict(frame_id=fid, led_id=99, u_px=5.0, v_px=5.0, visible=0))     # not visible
    return pd.DataFrame(det), pd.DataFrame(truth)


def test_centroid_sigma_robust_to_gross_outliers():
    g = np.random.default_rng(11)
    det, truth = _centroid_tables(g, 0.3, 300, outlier_frac=0.04)
    s = ev.centroid_sigma(det, truth)
    assert s == pytest.approx(0.3, rel=0.03)
    # a plain RMS would be ruined by the outliers
    r = ev.centroid_residuals(det, truth)
    assert np.sqrt(np.mean(r[["du", "dv"]].to_numpy() ** 2)) > 1.0
    # real but heavy-tailed errors (a blob cut by rolling-shutter stripes: ~2 px along v) are kept
    det2, truth2 = _centroid_tables(g, 0.1, 200)
    biased = det2.index[det2.led_id.eq(3)]
    det2.loc[biased, "v_px"] += 2.0
    r2 = ev.centroid_residuals(det2, truth2)[["du", "dv"]].to_numpy()
    assert ev.centroid_sigma(det2, truth2) == pytest.approx(np.sqrt(np.mean(r2 ** 2)), rel=1e-12)
    assert ev.centroid_sigma(det2, truth2) == pytest.approx(np.sqrt((0.01 + 0.01 + 4 / 9) / 2), rel=0.05)
    # noise-free detections: exactly zero
    det0, truth0 = _centroid_tables(g, 0.0, 5)
    assert ev.centroid_sigma(det0, truth0) == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(ev.centroid_sigma(det.iloc[:0], truth))


def test_centroid_sigma_by_led_count():
    g = np.random.default_rng(12)
    d1, t1 = _centroid_tables(g, 0.2, 150, n_leds=3, prefix="a")
    d2, t2 = _centroid_tables(g, 0.6, 150, n_leds=9, prefix="b")
    frames = pd.DataFrame({"frame_id": [f"a{i}" for i in range(150)] + [f"b{i}" for i in range(150)],
                           "led_count": [3] * 150 + [9] * 150})
    by = ev.centroid_sigma_by(pd.concat([d1, d2]), pd.concat([t1, t2]), frames)
    assert set(by) == {3, 9}
    assert by[3] == pytest.approx(0.2, rel=0.06)
    assert by[9] == pytest.approx(0.6, rel=0.04)
