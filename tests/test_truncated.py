"""LEDs cut by the frame edge: the detector flags their blobs (``Detections.truncated``), the
solvers' input preparation skips them when it can spare them, and the evaluator reports frames
with and without one."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from benchmark import detect as D
from benchmark.core.camera import Camera
from benchmark.core.frames import LedMap
from benchmark.core.records import Observation
from benchmark.scene import load_scene

from synthetic import disk_layer
from test_solvers import CAMERAS, _solver, observe, random_pose

from solvers import _common as cm


def test_a_blob_touching_the_border_is_flagged_truncated():
    cam = Camera.from_spec(load_scene("ci-small").camera, 0.5)
    R, C = np.eye(3), np.array([1.0, 1.0, 0.0])
    # three disks: one inside, one cut by the left edge, one just inside the bottom edge
    xn_left = cam.undistort_normalized(np.array([[0.0, cam.height / 2]]))[0]
    xn_in = cam.undistort_normalized(np.array([[cam.width / 2, cam.height / 2]]))[0]
    xn_low = cam.undistort_normalized(np.array([[cam.width / 2, cam.height - 1 - 9.0]]))[0]
    h = 2.2
    centres = [C + h * np.array([*xn, 1.0]) for xn in (xn_in, xn_left, xn_low)]
    img = np.full((cam.height, cam.width), 20.0)
    for c in centres:
        img += 3000.0 * disk_layer(cam, R, C, c, 0.03, 1.0)     # ~7 px radius
    uv = cam.project(np.array(centres), R, C)
    leds = LedMap(np.arange(3), np.array(centres), np.full(3, 0.03), np.zeros(3))
    det = D.detect(img, cam, leds, black_level=20.0, mode="oracle",
                   expected={i: tuple(uv[i]) for i in range(3)}, gate_px=12.0)
    order = np.argsort(det.led_id)
    assert det.led_id[order].tolist() == [0, 1, 2]
    assert det.truncated[order].tolist() == [False, True, False]
    df = D.detections_frame(det)
    assert df["truncated"].dtype == bool and int(df["truncated"].sum()) == 1


def _cut(obs: Observation, which: list[int], shift_px: float = 3.0) -> Observation:
    """``obs`` with the detections ``which`` flagged truncated and their centroids pulled by
    ``shift_px`` (what a cut blob's centroid does)."""
    d = obs.detections
    cut = np.zeros(len(d), dtype=bool)
    cut[which] = True
    u = d.u + np.where(cut, shift_px, 0.0)
    return replace(obs, detections=replace(d, u=u, truncated=cut))


@pytest.mark.parametrize("name", ["pnp_sqpnp", "p3p_lambdatwist", "va_lm"])
def test_solvers_skip_cut_leds_they_can_spare(name):
    cam = CAMERAS["distorted"]
    C, R, vis = random_pose(np.random.default_rng(3), cam, 6)
    o = _cut(observe(cam, C, R, vis), [0])
    e = _solver(name).solve(o)
    assert e.ok and np.linalg.norm(e.position_m - C) < 1e-6       # exact: the cut LED was skipped
    assert e.info["dropped"]["cut by the frame edge"] == [int(vis[0])]
    # told to keep it, prepare hands it on, biased centroid and all
    prep = cm.prepare(o, 3, solver=name, truncated="keep")
    assert len(prep) == len(vis) and prep.uv[0, 0] == o.detections.u[0]


def test_a_cut_led_is_used_when_the_frame_needs_it_and_skip_refuses():
    cam = CAMERAS["distorted"]
    C, R, vis = random_pose(np.random.default_rng(4), cam, 3)
    o = _cut(observe(cam, C, R, vis[:3]), [1])
    prep = cm.prepare(o, 3, solver="x")                          # spare: it cannot, so it keeps all
    assert len(prep) == 3 and "dropped" not in prep.info
    with pytest.raises(cm.Degenerate, match="2 usable LEDs of 2 detected; x needs at least 3; "
                                            "1 cut by the frame edge skipped"):
        cm.prepare(o, 3, solver="x", truncated="skip")
    # rows of the original detections: the solvers index flux and saturation with them
    o5 = _cut(observe(cam, *random_pose(np.random.default_rng(5), cam, 5)[:2],
                      random_pose(np.random.default_rng(5), cam, 5)[2]), [0, 2])
    p5 = cm.prepare(o5, 3, solver="x")
    assert p5.index.tolist() == [i for i in range(len(o5.detections)) if i not in (0, 2)]
    assert np.array_equal(p5.uv, o5.detections.uv[p5.index])


def test_metrics_report_the_frames_without_a_cut_led_beside_all():
    import pandas as pd

    from benchmark.score import metrics as scoring
    dets = pd.DataFrame({"frame_id": [0, 0, 1, 1, 2, 3], "led_id": [0, 1, 0, -1, 2, 1],
                         "truncated": [False, True, False, True, False, False]})
    cut = scoring.cut_leds(dets, [0, 1, 2, 3, 4])
    # frame 1's cut blob has no id: the solvers never saw it
    assert cut.cut_leds.tolist() == [1, 0, 0, 0, 0]
    pe = np.array([0.10, 0.01, 0.02, 0.5, 0.03])
    scored = pd.DataFrame({"solver": "s", "led_count": 4, "frame_id": range(5), "pe_m": pe,
                           "ex": pe, "ey": 0.0, "ez": 0.0, "failed": pe > 0.25,
                           "failure": np.where(pe > 0.25, "wrong_root", ""), "time_ms": 1.0,
                           "cut_leds": cut.cut_leds})
    m = scoring.metrics(scored).iloc[0]
    assert m.n_cut_frames == 1 and m.fail_rate_uncut == pytest.approx(0.25)
    assert m.rmse_3d_uncut_m == pytest.approx(np.sqrt(np.mean(pe[[1, 2, 4]] ** 2)))
    assert m.rmse_3d_m == pytest.approx(np.sqrt(np.mean(pe[[0, 1, 2, 4]] ** 2)))
    assert "n_cut_frames" not in scoring.metrics(scored.drop(columns="cut_leds")).columns
