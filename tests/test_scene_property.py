"""Property: any scene file either gets one clear line (exit 2, nothing written) or renders into a
dataset that reads back, verifies and scores, each estimate within what its centroid errors allow
and the scores recomputed from the estimates.

Scene files are mutations of a valid tiny scene (ci-small at 1/4 scale, one pose): values
perturbed, replaced by hostile ones (wrong types, NaN, inf, huge, empty), keys deleted or added.
Bounded: a dozen examples, derandomized (the same ones in every CI run), no example database;
``OCCBENCH_PROPERTY_EXAMPLES=300`` explores further.
"""
import copy
import math
import os
import shutil

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from benchmark.run.cli import main  # noqa: E402
from benchmark.data.reader import open_dataset  # noqa: E402
from benchmark.core.exceptions import SceneError  # noqa: E402
from benchmark.scene import load_scene


def _base() -> dict:
    with open("scenes/ci-small.yaml") as f:
        d = yaml.safe_load(f)
    d["render"].update(scale=0.25, spp=4)
    d["poses"]["x_m"]["num"] = 1
    d["poses"]["y_m"]["num"] = 1
    return d


BASE = _base()


def _paths(node, prefix=()):
    """Every key path of the document, leaves and containers."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


PATHS = _paths(BASE)

HOSTILE = st.sampled_from([None, True, False, "abc", "", -1, 0, 1, 2, 8, 1e9, 10 ** 30, -0.5,
                           float("nan"), float("inf"), float("-inf"), [], {}, [1, 2, 3], "1e-4",
                           {"type": "grid"}, 2 ** 63])


def _get(d, path):
    for p in path:
        d = d[p]
    return d


@st.composite
def mutation(draw):
    path = draw(st.sampled_from(PATHS))
    kind = draw(st.sampled_from(["perturb", "perturb", "perturb", "hostile", "delete", "add"]))
    old = _get(BASE, path)
    if kind == "perturb":
        if isinstance(old, bool) or not isinstance(old, (int, float)):
            kind = "hostile"
        else:
            f = draw(st.floats(0.5, 1.5))
            new = type(old)(round(old * f)) if isinstance(old, int) else old * f
            return ("set", path, new)
    if kind == "hostile":
        return ("set", path, draw(HOSTILE))
    if kind == "delete":
        return ("delete", path, None)
    return ("add", path, draw(st.sampled_from(["extra", "colour", "size_mm"])))


def _apply(d, m):
    op, path, value = m
    key = path[-1]
    try:
        parent = _get(d, path[:-1])
        if op == "set":
            parent[key] = value
        elif op == "delete":
            del parent[key]
        elif isinstance(_get(d, path), dict):
            _get(d, path)[value] = 1
    except (KeyError, IndexError, TypeError):
        pass                                # an earlier mutation moved this key away


def _cheap(scene) -> bool:
    w, h = (round(v * scene.render.scale) for v in scene.camera.resolution_px)
    return scene.leds.n <= 12 and w * h <= 200_000 and len(scene.leds.led_counts) <= 4


# OCCBENCH_PROPERTY_EXAMPLES=300 explores more (and randomly): for bug hunts, not for CI.
EXAMPLES = int(os.environ.get("OCCBENCH_PROPERTY_EXAMPLES", "0")) or None


@settings(max_examples=EXAMPLES or 12, deadline=None, derandomize=EXAMPLES is None, database=None,
          suppress_health_check=list(HealthCheck))
@given(st.lists(mutation(), min_size=1, max_size=3))
def test_any_scene_file_errors_clearly_or_renders_reads_back_and_scores(tmp_path_factory, capsys, muts):
    tmp = tmp_path_factory.mktemp("prop")
    d = copy.deepcopy(BASE)
    for m in muts:
        _apply(d, m)
    path = tmp / "scene.yaml"
    path.write_text(yaml.safe_dump(d, allow_unicode=True))
    try:
        scene = load_scene(path)
    except SceneError:
        scene = None
    if scene is not None and not _cheap(scene):
        event("valid, too costly to render here")
        return
    out = tmp / "ds"
    capsys.readouterr()
    code = main(["--quiet", "render", str(path), "--out", str(out), "--poses", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    errors = [e for e in err if "error" in e]
    if code != 0:
        event("clear error")
        assert code == 2, err
        assert len(errors) == 1 and len(err) <= 2, err
        assert str(path) in errors[0] and "internal error" not in errors[0], err
        assert scene is None, f"load_scene accepted what render refused: {err}"
        assert not out.exists()
        return
    event("rendered")
    assert scene is not None
    ds = open_dataset(out)                       # reads back and verifies every hash
    assert len(ds.frames) == len(scene.leds.led_counts)
    report = tmp / "report"
    assert main(["--quiet", "evaluate", str(out), "--out", str(report), "--solver", "pnp_sqpnp"]) == 0
    m = pd.read_csv(report / "metrics.csv")
    assert len(m) == len(scene.leds.led_counts)
    assert all(0 <= r <= 1 for r in m.fail_rate) and all(math.isnan(x) or x >= 0 for x in m.rmse_3d_m)
    pf = pd.read_csv(report / "per_frame.csv", keep_default_na=False)
    checked = _estimates_as_good_as_their_inputs(ds, pd.read_csv(report / "detections.csv"), pf)
    event(f"rendered, {checked} frame(s) held to the first-order bound")
    _scores_are_those_of_the_estimates(ds, pf, m)
    shutil.rmtree(tmp)


def _estimates_as_good_as_their_inputs(ds, det, pf) -> int:
    """Each estimate from 4 or more identified LEDs is the least-squares pose of its detections,
    and is off the truth by what its centroid errors explain.

    - OpenCV's iterative PnP (LM on the reprojection error, the dataset's K and distortion), from
      the true pose, must reach the same pose (to 0.1 mm): the solver found the optimum, through
      the same camera model, with every id where it belongs.
    - The centroid errors δuv, measured against the truth's projections, move a least-squares
      pose by J⁺ δuv to first order (J the projection's Jacobian at the true pose); the estimate's
      error must be at most twice that shift's, plus 0.2 mm (measured: 0.98 to 1.14 times; a
      shift of several centimetres is no longer linear).  A mislabelled LED or a frame convention
      lost between the writer and the solver lands far outside.
    Returns how many frames were checked.
    """
    from benchmark.core.frames import matrix_from_quat

    gt, lp = ds.truth()
    pos = dict(zip(ds.leds.ids.tolist(), ds.leds.positions))
    checked = 0
    for r in pf[pf.ok.astype(str) == "True"].itertuples():
        d = det[(det.frame_id == r.frame_id) & (det.led_id >= 0)].merge(
            lp[lp.frame_id == r.frame_id], on=["frame_id", "led_id"], suffixes=("", "_true"))
        if len(d) < 4:
            continue
        t = gt[gt.frame_id == r.frame_id].iloc[0]
        C, R_wc = np.array([t.x_m, t.y_m, t.z_m]), matrix_from_quat([t.qw, t.qx, t.qy, t.qz])
        X = np.array([pos[i] for i in d.led_id])
        uv = d[["u_px", "v_px"]].to_numpy(float)
        est = np.array([r.x_m, r.y_m, r.z_m], dtype=float)
        rvec, tvec = cv2.Rodrigues(R_wc.T)[0], -R_wc.T @ C
        ok, rvec, tvec = cv2.solvePnP(X, uv, ds.camera.K, ds.camera.dist, rvec, tvec.reshape(3, 1),
                                      useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        C_cv = -cv2.Rodrigues(rvec)[0].T @ tvec.ravel()
        assert ok and np.linalg.norm(est - C_cv) <= 1e-4, (r.frame_id, est.tolist(), C_cv.tolist())
        J = ds.camera.pose_jacobian(X, R_wc, C).reshape(-1, 6)
        duv = (uv - d[["u_px_true", "v_px_true"]].to_numpy(float)).reshape(-1)
        shift = np.linalg.lstsq(J, duv, rcond=None)[0][3:]
        assert np.linalg.norm(est - C) <= 2 * np.linalg.norm(shift) + 2e-4, (r.frame_id, est - C, shift)
        checked += 1
    return checked


def _scores_are_those_of_the_estimates(ds, pf, m) -> None:
    """metrics.csv recomputed from per_frame.csv and the truth: counts, failure rate and RMSE."""
    gt, _ = ds.truth()
    t = pf.merge(gt, on="frame_id", suffixes=("", "_gt"))
    for n, g in t.groupby("led_count"):
        row = m[m.led_count == n].iloc[0]
        ok = g[g.failure == ""]
        assert row.n_frames == len(g) and row.fail_rate == pytest.approx(1 - len(ok) / len(g))
        e2 = sum((ok[a].astype(float) - ok[f"{a}_gt"]) ** 2 for a in ("x_m", "y_m", "z_m"))
        if len(ok):
            assert row.rmse_3d_m == pytest.approx(float(np.sqrt(e2.mean())), rel=1e-6)
        else:
            assert math.isnan(row.rmse_3d_m)
