"""Property: any scene file either gets one clear line (exit 2, nothing written) or renders into a
dataset that reads back, verifies and scores.

Scene files are mutations of a valid tiny scene (ci-small at 1/4 scale, one pose): values
perturbed, replaced by hostile ones (wrong types, NaN, inf, huge, empty), keys deleted or added.
Bounded: a dozen examples, derandomized (the same ones in every CI run), no example database;
``OCCBENCH_PROPERTY_EXAMPLES=300`` explores further.
"""
import copy
import math
import os
import shutil

import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from benchmark.cli import main  # noqa: E402
from benchmark.dataset import open_dataset  # noqa: E402
from benchmark.scene import SceneError, load_scene  # noqa: E402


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
    import pandas as pd
    m = pd.read_csv(report / "metrics.csv")
    assert len(m) == len(scene.leds.led_counts)
    assert all(0 <= r <= 1 for r in m.fail_rate) and all(math.isnan(x) or x >= 0 for x in m.rmse_3d_m)
    shutil.rmtree(tmp)
