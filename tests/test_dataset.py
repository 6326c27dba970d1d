"""The dataset format: atomic writes, resume bookkeeping, verified reads, path safety."""
import json
import os

import pytest

from benchmark.core.exceptions import DatasetError
from benchmark.data.reader import open_dataset, read_table
from benchmark.data.writer import DatasetWriter
from benchmark.data.store import atomic_write
from benchmark.data.files import safe_relpath
from benchmark.scene import load_scene


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write(p, "old")

    class Boom(bytes):
        pass

    with pytest.raises(TypeError):
        atomic_write(p, 12345)  # not bytes/str: fails mid-way
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["a.txt"]   # no temporary left behind


def test_writer_records_hashes_and_detects_tampering(tmp_path):
    scene = load_scene("scenes/ci-small.yaml")
    w = DatasetWriter(tmp_path / "ds", scene)
    w.write("images/frame_000000.png", b"abc")
    w.commit()
    assert w.done("images/frame_000000.png")
    (tmp_path / "ds/images/frame_000000.png").write_bytes(b"abd")
    w2 = DatasetWriter(tmp_path / "ds", scene)
    assert not w2.done("images/frame_000000.png")     # same size, altered: rehash catches it


def test_writer_resumes_only_what_the_same_producer_began(tmp_path, monkeypatch, caplog):
    from benchmark.data import manifest as DS
    scene = load_scene("scenes/ci-small.yaml")
    w = DatasetWriter(tmp_path / "ds", scene)
    w.write("images/frame_000000.png", b"abc")
    w.commit("complete")
    assert DatasetWriter(tmp_path / "ds", scene).done("images/frame_000000.png")
    # the same dataset met by other rendering code: its frames are not taken as done
    other = DS.producer()
    other["code_sha256"] = "0" * 64
    other["libraries"] = {**other["libraries"], "mitsuba": "0.0.1"}
    monkeypatch.setattr(DS, "_producer", other)
    with caplog.at_level("WARNING", logger="occbench"):
        w3 = DatasetWriter(tmp_path / "ds", scene)
    assert not w3.done("images/frame_000000.png")
    assert "another producer" in caplog.text and "mitsuba 0.0.1" not in caplog.text
    assert "-> 0.0.1" in caplog.text and "-> 00000000" in caplog.text
    w3.commit("complete")
    assert json.loads((tmp_path / "ds/manifest.json").read_text())["producer"] == other


def test_writer_refuses_a_different_scene(tmp_path):
    a = load_scene("scenes/ci-small.yaml")
    b = load_scene("scenes/paper-sim.yaml")
    DatasetWriter(tmp_path / "ds", a).commit()
    with pytest.raises(DatasetError, match="different scene"):
        DatasetWriter(tmp_path / "ds", b)


def test_writer_refuses_a_foreign_folder(tmp_path):
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        DatasetWriter(tmp_path / "ds", load_scene("scenes/ci-small.yaml"))


@pytest.mark.parametrize("rel", ["../../etc/passwd", "/etc/passwd", "images/../../x", "C:/x", ""])
def test_paths_outside_the_dataset_are_refused(tmp_path, rel):
    with pytest.raises(DatasetError):
        safe_relpath(tmp_path, rel, "manifest.json")


def test_symlink_out_is_refused(tmp_path):
    (tmp_path / "ds").mkdir()
    os.symlink("/etc", tmp_path / "ds" / "images")
    with pytest.raises(DatasetError, match="outside"):
        safe_relpath(tmp_path / "ds", "images/passwd", "frames.csv")


def test_read_table_names_row_and_column(tmp_path):
    p = tmp_path / "leds.csv"
    p.write_text("led_id,x_m\n0,1.0\n1,abc\n")
    with pytest.raises(DatasetError, match=r"row 3, column x_m"):
        read_table(p, {"led_id": "int", "x_m": "float"})
    with pytest.raises(DatasetError, match="missing column"):
        read_table(p, {"led_id": "int", "y_m": "float"})


def test_open_refuses_incomplete_and_missing(tmp_path):
    scene = load_scene("scenes/ci-small.yaml")
    w = DatasetWriter(tmp_path / "ds", scene)
    w.write("images/frame_000000.png", b"abc")
    w.commit("partial")
    with pytest.raises(DatasetError, match="incomplete.*--resume"):
        open_dataset(tmp_path / "ds")
    w.commit("complete")
    os.unlink(tmp_path / "ds/images/frame_000000.png")
    with pytest.raises(DatasetError, match="frame_000000.png: missing"):
        open_dataset(tmp_path / "ds")
    m = json.loads((tmp_path / "ds/manifest.json").read_text())
    m["files"] = {"../outside.txt": {"sha256": "0", "bytes": 1}}
    (tmp_path / "ds/manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="outside the dataset"):
        open_dataset(tmp_path / "ds")
