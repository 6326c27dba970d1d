"""Known answers for the practitioner's baselines: ``pnp_gravity`` (the IMU's gravity as a tilt prior)
and ``pnp_robust`` (LO-RANSAC over the detections, one per id, then a Cauchy LM).

The figures in the comments were measured with these tests' frames; ``python tests/test_baselines.py``
(with the repository on ``PYTHONPATH``) prints the Monte Carlo table the README quotes.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from benchmark.core.camera import Camera, world_to_camera
from benchmark.core.frames import LedMap, imu_from_rotation, rotvec_to_matrix
from benchmark.core.records import Detections, Observation
from benchmark.core.frames import ImuPrior
from solvers import _common as cm
from benchmark.core.exceptions import SolverError
from benchmark.solve.registry import make_solver
from solvers.pnp_gravity import vertical_pnp
from test_solvers import CAMERAS, LEDS, observe, random_pose

BASELINES = ["pnp_gravity", "pnp_robust"]

# The regime where tilt and sideways shift trade off: four LEDs in a 0.3 m patch 3 m up, seen by a
# narrow phone camera (f = 1500 px) from below and to the side.
PATCH_CAM = Camera(np.array([[1500.0, 0.0, 959.5], [0.0, 1500.0, 539.5], [0.0, 0.0, 1.0]]), np.zeros(5), 1920, 1080)
_PXY = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.3], [0.3, 0.32]]) + 1.0
PATCH = LedMap(np.arange(4), np.column_stack([_PXY, np.full(4, 3.0)]), np.full(4, 0.03), np.zeros(4), np.full(4, 500.0))


def patch_pose(g: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A camera 0–0.3 m above the floor within 0.3 m of under the patch, looking at it, any roll."""
    C = np.array([1.15 + g.uniform(-0.3, 0.3), 1.16 + g.uniform(-0.3, 0.3), g.uniform(0.0, 0.3)])
    z = PATCH.positions.mean(0) - C
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z]) @ rotvec_to_matrix([0.0, 0.0, g.uniform(-np.pi, np.pi)])
    return C, R @ rotvec_to_matrix(np.r_[g.normal(0.0, 0.05, 2), 0.0])


def tilted_imu(R: np.ndarray, bias_deg: float, stated_deg: float, g: np.random.Generator) -> ImuPrior:
    """The exact IMU reading of R with gravity turned by ``bias_deg`` about a random axis ⊥ gravity,
    stating a tilt σ of ``stated_deg`` (and a 3° compass, which pnp_gravity leaves out)."""
    grav, yaw = imu_from_rotation(R)
    a = np.cross(grav, g.normal(size=3))
    a /= np.linalg.norm(a)
    return ImuPrior(rotvec_to_matrix(a * math.radians(bias_deg)) @ grav, yaw, math.radians(stated_deg), math.radians(3.0))


def with_detections(o: Observation, ids, uv) -> Observation:
    return Observation(o.frame_id, Detections.from_points(ids, uv), o.camera, o.leds, o.imu, None, o.photometric)


def _rmse(err: dict[str, list[float]]) -> dict[str, tuple[float, int]]:
    """RMSE over the frames with an estimate (NaN where none has one), and the count without."""
    out = {}
    for k, v in err.items():
        a = np.asarray(v)
        ok = a[np.isfinite(a)]
        out[k] = (float(np.sqrt(np.mean(ok ** 2))) if len(ok) else math.nan, int(len(a) - len(ok)))
    return out


def patch_rmse(n: int, sigma_px: float, bias_deg: float, stated_deg: float, seed: int = 7,
               names=("pnp_gravity", "pnp_sqpnp"), **gravity_opts) -> dict[str, tuple[float, int]]:
    """RMSE_3D (m) and failures of each solver over ``n`` noisy patch frames."""
    g = np.random.default_rng(seed)
    solvers = {k: make_solver(k, **(gravity_opts if k == "pnp_gravity" else {})) for k in names}
    err: dict[str, list[float]] = {k: [] for k in names}
    for k in range(n):
        C, R = patch_pose(g)
        o = observe(PATCH_CAM, C, R, PATCH.ids, frame_id=f"p{k}", leds=PATCH,
                    imu=tilted_imu(R, bias_deg, stated_deg, g))
        o = with_detections(o, PATCH.ids, o.detections.uv + g.normal(0.0, sigma_px, (len(PATCH), 2)))
        for name, s in solvers.items():
            e = s.solve(o)
            err[name].append(float(np.linalg.norm(e.position_m - C)) if e.ok else math.nan)
    return _rmse(err)


# --------------------------------------------------------------------------- exact recovery
# Worst noise-free figure measured (position in m, rotation entries) on the exact-recovery frames:
# pnp_gravity 1.2e-15, pnp_robust 2.2e-14 (5e-15 on the outlier frames below); each held to about
# ten times that.
EXACT = {"pnp_gravity": 1e-14, "pnp_robust": 2e-13}
# LEDs at three heights (a pendant, a ceiling, a soffit): the vertical start's non-coplanar case
STEPPED = LedMap(LEDS.ids, LEDS.positions + np.c_[np.zeros((9, 2)), np.tile([0.0, -0.3, 0.25], 3)],
                 LEDS.radius_m, LEDS.frequency_hz, LEDS.luminous_flux_lm)


@pytest.mark.parametrize("name", BASELINES)
@pytest.mark.parametrize("camname", list(CAMERAS))
def test_noise_free_frames_give_the_exact_pose(name, camname):
    cam = CAMERAS[camname]
    g = np.random.default_rng(31)
    s = make_solver(name)
    worst = 0.0
    for k in range(14):
        leds = STEPPED if k % 2 else LEDS
        n = 3 + k % 7
        C, R, vis = random_pose(g, cam, n)
        ids = g.permutation(vis)[:n]
        e = s.solve(observe(cam, C, R, ids, frame_id=f"x{k}", leds=leds))
        assert e.ok, (name, k, e.info)
        worst = max(worst, float(np.linalg.norm(e.position_m - C)), float(np.abs(e.rotation_wc - R).max()))
    assert worst < EXACT[name], (name, camname, worst)


def test_the_linear_known_vertical_start_is_exact_alone():
    """The derivation in pnp_gravity's docstring, checked without the LM: 3 to 9 LEDs, one height or
    three.  Measured worst: 1.7e-15."""
    cam = CAMERAS["distorted"]
    g = np.random.default_rng(32)
    for k in range(14):
        leds = STEPPED if k % 2 else LEDS
        C, R, vis = random_pose(g, cam, 3 + k % 7, max_tilt_deg=35)
        prep = cm.prepare(observe(cam, C, R, vis[:3 + k % 7], leds=leds), 3, solver="t")
        Cv, Rv = vertical_pnp(prep.bearings, prep.X, R.T @ [0.0, 0.0, -1.0])
        assert np.linalg.norm(Cv - C) < 2e-14 and np.abs(Rv - R).max() < 2e-14, k


# ------------------------------------------------------------------------- pnp_gravity
@pytest.mark.parametrize("bias_deg", [0.5, 1.0, 2.0])
def test_a_tilt_biased_imu_shifts_the_position_by_height_times_the_bias(bias_deg):
    """On the small patch the image cannot tell tilt from shift: with the prior held hard (a stated
    σ of 0 is the 0.01° floor) and noise-free pixels, the camera swings about the patch, by h·tan β.
    Measured: within 1.0 % of h·tan β, the estimate's tilt within 0.0007° of the IMU's."""
    g = np.random.default_rng(int(bias_deg * 10))
    C, R = patch_pose(g)
    o = observe(PATCH_CAM, C, R, PATCH.ids, leds=PATCH, imu=tilted_imu(R, bias_deg, 0.0, g))
    e = make_solver("pnp_gravity").solve(o)
    assert e.ok, e.info
    expected = (PATCH.positions[:, 2].mean() - C[2]) * math.tan(math.radians(bias_deg))
    assert np.linalg.norm(e.position_m - C) == pytest.approx(expected, rel=0.03)
    assert e.info["tilt_residual_deg"] < 0.005 and not e.info["yaw_prior"]


def test_gravity_beats_bearing_only_pnp_on_a_distant_patch_and_loses_with_a_biased_imu():
    """200 frames, 0.3 px centroid noise.  Measured: exact IMU, pnp_gravity 3.7 mm against
    pnp_sqpnp's 103 mm; the IMU 5° off while stating 0.5°, pnp_gravity 214 mm (the h·β swing, about
    240 mm, less what the image pulls back) against the same 103 mm."""
    exact = patch_rmse(200, 0.3, 0.0, 0.0, pixel_sigma_px=0.3)
    assert exact["pnp_gravity"][0] < 0.1 * exact["pnp_sqpnp"][0], exact
    assert exact["pnp_sqpnp"][0] > 0.05 and exact["pnp_gravity"][0] < 0.01, exact
    biased = patch_rmse(200, 0.3, 5.0, 0.5, pixel_sigma_px=0.3)
    assert biased["pnp_gravity"][0] > 1.5 * biased["pnp_sqpnp"][0], biased
    assert 0.15 < biased["pnp_gravity"][0] < 0.3, biased
    assert exact["pnp_gravity"][1] == exact["pnp_sqpnp"][1] == biased["pnp_gravity"][1] == 0


def test_pnp_gravity_refuses_a_frame_without_imu_or_with_a_mislabel():
    cam = CAMERAS["distorted"]
    C, R, vis = random_pose(np.random.default_rng(33), cam, 7)
    o = observe(cam, C, R, vis[:7])
    e = make_solver("pnp_gravity").solve(Observation("n", o.detections, cam, LEDS))
    assert not e.ok and "no IMU" in e.info["reason"]
    wrong = o.detections.led_id.copy()
    wrong[2] = [i for i in range(9) if i not in wrong][0] if len(vis) < 9 else wrong[3]
    e = make_solver("pnp_gravity").solve(with_detections(o, wrong, o.detections.uv))
    assert not e.ok and "max_rms_px" in e.info["reason"], e.info


# -------------------------------------------------------------------------- pnp_robust
def _mislabel(o: Observation, g: np.random.Generator, visible: bool) -> tuple[Observation, int]:
    """One blob given another LED's id: one in the frame (two blobs then share it) or not."""
    ids = o.detections.led_id.copy()
    j = int(g.integers(len(ids)))
    others = [i for i in (ids if visible else range(9)) if i != ids[j] and (visible or i not in ids)]
    ids[j] = int(g.choice(others))
    return with_detections(o, ids, o.detections.uv), j


def _reflection(o: Observation, R, C, g: np.random.Generator, offset_px: float | None = None):
    """A second blob with an LED's id: its mirror image in a glass wall at x = 1.9 m, or (with
    ``offset_px``) a ghost that far from the LED's own blob.  None where the mirror image is out of view."""
    ids, uv = o.detections.led_id, o.detections.uv
    j = int(g.integers(len(ids)))
    if offset_px is None:
        X = LEDS.lookup(ids[j:j + 1]) * [-1.0, 1.0, 1.0] + [3.8, 0.0, 0.0]
        Xc = world_to_camera(X, R, C)
        if not o.camera.sees(Xc, 2.0)[0]:
            return None
        extra = o.camera.project_cam(Xc)[0]
    else:
        a = g.uniform(0, 2 * np.pi)
        extra = uv[j] + offset_px * np.array([math.cos(a), math.sin(a)])
    return with_detections(o, np.r_[ids, ids[j]], np.vstack([uv, extra])), len(ids)


def _wrong(name: str, o: Observation, C, off_m: float = 0.01) -> bool:
    """The solver refuses the frame or lands more than ``off_m`` from the truth."""
    e = make_solver(name).solve(o)
    return not e.ok or float(np.linalg.norm(e.position_m - C)) > off_m


@pytest.mark.parametrize("visible", [False, True])
def test_pnp_robust_survives_a_wrong_id_among_six_to_nine(visible):
    """Measured: every frame to 5e-15 m (the noise-free figure), the wrong blob the only outlier;
    pnp_sqpnp refuses each or lands centimetres off."""
    cam = CAMERAS["distorted"]
    g = np.random.default_rng(34 + visible)
    for k in range(6):
        n = 6 + k % (4 if visible else 3)        # an id not in the frame needs an LED left out
        C, R, vis = random_pose(g, cam, n)
        o = observe(cam, C, R, g.permutation(vis)[:n], frame_id=f"w{k}")
        bad, j = _mislabel(o, g, visible)
        e = make_solver("pnp_robust").solve(bad)
        assert e.ok and np.linalg.norm(e.position_m - C) < EXACT["pnp_robust"], (k, e.info)
        assert e.info["outlier_detections"] == [j] and e.info["outlier_ids"] == [int(bad.detections.led_id[j])]
        assert _wrong("pnp_sqpnp", bad, C), k


@pytest.mark.parametrize("offset_px", [None, 2.0])
def test_pnp_robust_drops_a_reflection_that_carries_its_leds_id(offset_px):
    """A mirror image in a glass wall, and a ghost 2 px from its LED (within the 4 px threshold: only
    the one-blob-per-id rule removes it).  Measured: pnp_robust to 4e-15 m with the extra blob the
    only outlier; pnp_sqpnp refuses every mirror frame and is 5–44 mm off on the ghost frames, as is
    p3p_lambdatwist (whose consensus takes both blobs)."""
    cam = CAMERAS["distorted"]
    g = np.random.default_rng(36)
    seen = 0
    for k in range(40):
        C, R, vis = random_pose(g, cam, 6)
        o = observe(cam, C, R, vis, frame_id=f"r{k}")
        made = _reflection(o, R, C, g, offset_px)
        if made is None:
            continue
        bad, j = made
        e = make_solver("pnp_robust").solve(bad)
        assert e.ok and np.linalg.norm(e.position_m - C) < EXACT["pnp_robust"], (k, e.info)
        assert e.info["outlier_detections"] == [j] and bad.detections.led_id[j] in e.info["inlier_ids"]
        if offset_px is None:
            assert _wrong("pnp_sqpnp", bad, C), k
        else:
            assert _wrong("pnp_sqpnp", bad, C, 2e-3) and _wrong("p3p_lambdatwist", bad, C, 2e-3), k
        seen += 1
        if seen == 5:
            break
    assert seen == 5


def test_pnp_robust_with_three_leds_is_p3p_and_says_it_checked_nothing():
    cam = CAMERAS["paper"]
    C, R, vis = random_pose(np.random.default_rng(37), cam, 3)
    o = observe(cam, C, R, vis[:3])
    e = make_solver("pnp_robust").solve(o)
    # measured 4.5e-12 m (p3p_lambdatwist's squared-loss LM)
    assert e.ok and np.linalg.norm(e.position_m - C) < 5e-11 and e.info["outlier_check"] is False
    # three LEDs and a reflection: two sets of three explain themselves exactly; nothing to vote with
    bad = with_detections(o, np.r_[o.detections.led_id, o.detections.led_id[0]],
                          np.vstack([o.detections.uv, o.detections.uv[0] + [30.0, 0.0]]))
    e = make_solver("pnp_robust").solve(bad)
    assert not e.ok and "no consensus" in e.info["reason"], e.info


def test_pnp_robust_needs_four_consistent_leds():
    """One wrong id among 4 leaves 3, which any pose explains: refused; among 5 it is voted out."""
    cam = CAMERAS["distorted"]
    g = np.random.default_rng(39)
    C, R, vis = random_pose(g, cam, 5)
    bad, _ = _mislabel(observe(cam, C, R, vis[:4]), g, visible=False)
    e = make_solver("pnp_robust").solve(bad)
    assert not e.ok and "no consensus" in e.info["reason"], e.info
    bad, j = _mislabel(observe(cam, C, R, vis[:5]), g, visible=False)
    e = make_solver("pnp_robust").solve(bad)
    assert e.ok and np.linalg.norm(e.position_m - C) < EXACT["pnp_robust"] and e.info["outlier_detections"] == [j]


# -------------------------------------------------------------------------------- both
@pytest.mark.parametrize("name", BASELINES)
def test_fewer_leds_than_the_minimum_fail_with_a_reason(name):
    cam = CAMERAS["paper"]
    C, R, vis = random_pose(np.random.default_rng(38), cam, 3)
    for n in (0, 1, 2):
        o = observe(cam, C, R, vis[:n]) if n else Observation("e", Detections.empty(), cam, LEDS)
        e = make_solver(name).solve(o)
        assert not e.ok and np.all(np.isnan(e.position_m)), (name, n)
        assert ("needs at least 3" if n else "no LEDs detected") in e.info["reason"], e.info


def test_bad_options_are_one_line_solver_errors():
    for spec in ("pnp_gravity:pixel_sigma_px=0", "pnp_gravity:min_sigma_deg=-1", "pnp_robust:threshold_px=0"):
        # zero: the solver's own check; below zero: already the registry's declared range
        with pytest.raises(SolverError, match="must be positive|is outside its range"):
            make_solver(spec)


# ------------------------------------------------------------------ the README's figures
def outlier_rmse(n: int, sigma_px: float, corrupt: str, seed: int = 8,
                 names=("pnp_robust", "p3p_lambdatwist", "pnp_sqpnp")) -> dict[str, tuple[float, int]]:
    """RMSE_3D (m) and failures over ``n`` frames of 6–9 LEDs (the distorted camera), with centroid
    noise and ``corrupt``: 'none', 'wrong id' (one blob, another LED's id) or 'ghost' (a second blob
    2 px from one LED's, with its id)."""
    cam, g = CAMERAS["distorted"], np.random.default_rng(seed)
    solvers = {k: make_solver(k) for k in names}
    err: dict[str, list[float]] = {k: [] for k in names}
    for k in range(n):
        C, R, vis = random_pose(g, cam, 6)
        o = observe(cam, C, R, vis, frame_id=f"o{k}")
        if corrupt == "wrong id":
            o = _mislabel(o, g, visible=len(vis) == 9)[0]
        elif corrupt == "ghost":
            o = _reflection(o, R, C, g, 2.0)[0]
        o = with_detections(o, o.detections.led_id, o.detections.uv + g.normal(0.0, sigma_px, (len(o.detections), 2)))
        for name, s in solvers.items():
            e = s.solve(o)
            err[name].append(float(np.linalg.norm(e.position_m - C)) if e.ok else math.nan)
    return _rmse(err)


def grid_rmse(n: int, n_leds: int, sigma_px: float, seed: int = 9,
              names=("pnp_gravity", "pnp_sqpnp")) -> dict[str, tuple[float, int]]:
    """RMSE_3D (m) and failures over ``n`` frames of a flat phone on the floor under ``n_leds`` of the
    3 × 3 grid (the study's camera at 1/4 scale), the IMU's tilt off by N(0, 0.5°) per axis as stated."""
    cam, g = CAMERAS["paper"], np.random.default_rng(seed)
    solvers = {k: make_solver(k) for k in names}
    err: dict[str, list[float]] = {k: [] for k in names}
    for k in range(n):
        C, R = np.array([g.uniform(0.3, 1.7), g.uniform(0.3, 1.7), 0.0]), rotvec_to_matrix([0, 0, g.uniform(-3, 3)])
        ids = g.choice(9, n_leds, replace=False)
        imu = tilted_imu(R, float(np.hypot(*g.normal(0.0, 0.5, 2))), 0.5, g)
        o = observe(cam, C, R, ids, imu=imu, frame_id=f"g{k}")
        o = with_detections(o, ids, o.detections.uv + g.normal(0.0, sigma_px, (n_leds, 2)))
        for name, s in solvers.items():
            e = s.solve(o)
            err[name].append(float(np.linalg.norm(e.position_m - C)) if e.ok else math.nan)
    return _rmse(err)


def figures(n: int = 300) -> str:
    """The tables the README quotes: RMSE_3D (mm) [failures] over ``n`` frames each."""
    cell = lambda r: f"{1e3 * r[0]:.1f} [{r[1]}]" if math.isfinite(r[0]) else f"— [{r[1]}]"  # noqa: E731
    out = [f"Distant patch (4 LEDs, 0.3 m, 3 m up, f = 1500 px), 0.3 px centroid noise, {n} frames:", "",
           "| IMU (true tilt error / stated σ) | pnp_gravity (σ_px = 0.3) | pnp_gravity (default) | pnp_sqpnp |",
           "| :--- | ---: | ---: | ---: |"]
    for bias, stated, label in ((0.0, 0.0, "exact / 0°"), (0.0, 0.5, "exact / 0.5°"), (5.0, 0.5, "5° bias / 0.5°")):
        r = patch_rmse(n, 0.3, bias, stated, pixel_sigma_px=0.3)
        d = patch_rmse(n, 0.3, bias, stated, names=("pnp_gravity",))
        out.append(f"| {label} | {cell(r['pnp_gravity'])} | {cell(d['pnp_gravity'])} | {cell(r['pnp_sqpnp'])} |")
    out += ["", f"Flat phone under the 3 × 3 grid (f = 125 / 250 px), IMU tilt N(0, 0.5°) per axis, {n} frames:", "",
            "| LEDs, centroid noise | pnp_gravity (default) | pnp_sqpnp |", "| :--- | ---: | ---: |"]
    for sigma in (0.02, 0.3):
        for k in (3, 4, 9):
            r = grid_rmse(n, k, sigma)
            out.append(f"| {k}, {sigma} px | {cell(r['pnp_gravity'])} | {cell(r['pnp_sqpnp'])} |")
    out += ["", f"6–9 LEDs, f = 400 px, {n} frames:", "",
            "| frames | pnp_robust | p3p_lambdatwist | pnp_sqpnp |", "| :--- | ---: | ---: | ---: |"]
    for sigma, corrupt in ((0.3, "none"), (1.0, "none"), (0.3, "wrong id"), (0.3, "ghost")):
        r = outlier_rmse(n, sigma, corrupt)
        out.append(f"| {corrupt}, {sigma} px noise | {cell(r['pnp_robust'])} | {cell(r['p3p_lambdatwist'])} | "
                   f"{cell(r['pnp_sqpnp'])} |")
    return "\n".join(out)


if __name__ == "__main__":
    print(figures())
