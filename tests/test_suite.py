"""The leaderboard's versioned suite (scenes/suite.yaml): what every table of results/ names."""
import pytest

from benchmark.run import leaderboard as lb
from benchmark.core.exceptions import SceneError
from benchmark.scene import load_scene


def test_every_entry_matches_its_scene_file():
    assert lb.SUITE.label == f"{lb.SUITE.name} {lb.SUITE.version}"
    assert lb.LEADERBOARD_SCENES == lb.SUITE.scenes
    for e in lb.SUITE.entries:
        assert load_scene(e.scene).seed == e.seed, e.scene
        assert e.mode in ("oracle", "decoded")


def test_a_malformed_suite_is_refused_naming_the_entry(tmp_path):
    p = tmp_path / "suite.yaml"
    p.write_text("suite: s\nversion: '1'\nscenes:\n  - {scene: ci-small, seed: 7}\n")
    with pytest.raises(SceneError, match=r"scenes\[0\] needs scene, seed and mode"):
        lb.load_suite(p)
    p.write_text("suite: s\nscenes: []\n")
    with pytest.raises(SceneError, match="suite, version, scenes"):
        lb.load_suite(p)


def test_a_seed_that_disagrees_with_the_scene_file_is_refused(tmp_path, monkeypatch):
    bad = lb.Suite("s", "1", (lb.SuiteEntry("ci-small", 8, "oracle"),))
    monkeypatch.setattr(lb, "SUITE", bad)
    monkeypatch.setattr(lb, "run", lambda *a, **k: pytest.fail("rendered a scene the suite refuses"))
    with pytest.raises(SceneError, match="pins seed 8, the scene file has 7"):
        lb.run_suite_scene("ci-small", tmp_path / "results", tmp_path / "data", progress=False)
