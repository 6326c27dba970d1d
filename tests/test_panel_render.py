"""Panel rooms render finite radiance from any pose, and non-finite radiance never becomes an
image: it is an internal error naming the pose and the stage."""
from __future__ import annotations

import numpy as np
import pytest

from benchmark.core.frames import Pose, phone_rotation
from benchmark.render import PoseLayers, render_pose, setup_variant
from benchmark.run import rendering
from benchmark.run.plan import plan, scene_camera
from benchmark.scene import scene_from_dict
from scene_edits import base

PANEL_ROOM = {"room": {"size_m": [3.0, 3.0, 2.6], "ambient": {"type": "none"}},
              "leds": {"layout": {"type": "grid", "rows": 2, "cols": 2, "pitch_m": [1.2, 1.2]},
                       "height_m": 2.6, "shape": {"type": "rectangle", "size_m": [0.6, 0.6]},
                       "luminous_flux_lm": 3600, "counts": [4], "activation_order": [0, 1, 2, 3],
                       "modulation": {"type": "frequency", "start_hz": 1000, "step_hz": 300, "duty": 0.5}},
              "render": {"scale": 0.0625, "spp": 2}}


def panel_scene():
    d = base()
    for k, v in PANEL_ROOM.items():
        d[k] = {**d.get(k, {}), **v} if k == "render" else v
    d["camera"] = "pixel-3-front-wide"
    d["poses"] = {"type": "random", "count": 4}
    return scene_from_dict(d, "panel room")


def test_a_panel_room_renders_finite_radiance_from_random_poses():
    """Cameras anywhere below the panels, tilted up to 70 degrees (a panel's edge plane through
    the lens, a panel half behind the camera): every layer finite."""
    sc = panel_scene()
    setup_variant(sc.render.variant)
    cam = scene_camera(sc)
    g = np.random.default_rng(26)
    for i in range(24):
        C = np.array([g.uniform(0.05, 2.95), g.uniform(0.05, 2.95), g.uniform(0.0, 2.0)])
        R = phone_rotation(g.uniform(0, 2 * np.pi), np.radians(g.uniform(0, 70)), g.uniform(0, 2 * np.pi))
        layers = render_pose(sc, cam, Pose(i, C, R))
        assert layers.nonfinite() == {}, (i, C, layers.nonfinite())


def test_non_finite_radiance_is_an_internal_error_naming_pose_and_stage(monkeypatch, tmp_path):
    import benchmark.render as R
    sc = panel_scene()
    frames = [f for f in plan(sc) if f.pose.pose_id == 0]
    real = R.render_pose

    def poisoned(scene, cam, pose, **kw):
        layers = real(scene, cam, pose, **kw)
        amb = layers.ambient.copy()
        amb[3, 5] = np.nan
        return PoseLayers(layers.pose_id, amb, layers.leds, layers.has_ambient, layers.lamps)

    monkeypatch.setattr(R, "render_pose", poisoned)      # looked up when a pose renders
    with pytest.raises(RuntimeError, match=r"pose 0 .*non-finite radiance after the render stage "
                                           r"in ambient \(1 values\)"):
        rendering.render_pose_frames(sc, frames[0].pose, frames)
    out = tmp_path / "ds"
    from benchmark.run.cli import main
    monkeypatch.setattr("benchmark.run.rendering.cores", lambda: 1)
    assert main(["--quiet", "render", "--executor", "local", "--workers", "1", *_scene_file(tmp_path),
                 "--out", str(out)]) == 1
    assert not list(out.glob("images/*"))          # no image was written of it


def _scene_file(tmp_path) -> list[str]:
    import yaml
    p = tmp_path / "panels.yaml"
    p.write_text(yaml.safe_dump(panel_scene().to_dict()))
    return [str(p)]
