"""The dataset's store (fsspec): atomic puts, entries that match the client's own, verification."""
import hashlib
import os
import uuid

import pytest

from benchmark.data.writer import DatasetWriter
from benchmark.scene import load_scene
from benchmark.data.store import Store, put_files, run_and_put

FILES = {"images/frame_000000.png": b"\x89PNG one", "images/frame_000001.png": b"\x89PNG two" * 1000}


@pytest.fixture(params=["memory", "dir"])
def store_url(request, tmp_path):
    """An fsspec memory filesystem stands in for an object store; a local folder for a shared one."""
    if request.param == "memory":
        url = f"memory://occbench-test/{uuid.uuid4().hex}"
        yield url
        Store(url).fs.rm(Store(url).root, recursive=True)
    else:
        yield str(tmp_path / "ds")


def test_a_worker_put_returns_the_entries_the_client_would_record(store_url):
    entries = put_files(store_url, FILES)
    assert list(entries) == list(FILES)
    store = Store(store_url)
    for rel, data in FILES.items():
        assert entries[rel] == {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
        assert store.read(rel) == data and store.size(rel) == len(data)
        assert store.holds(rel, entries[rel])
    assert store.size("images/none.png") is None
    assert not store.holds("images/none.png", entries["images/frame_000000.png"])


def test_verification_catches_a_truncated_or_altered_file(store_url):
    entries = put_files(store_url, FILES)
    store = Store(store_url)
    rel = "images/frame_000001.png"
    store.fs.pipe_file(store.path(rel), FILES[rel][:-1])                    # truncated
    assert not store.holds(rel, entries[rel])
    store.fs.pipe_file(store.path(rel), FILES[rel][:-1] + b"X")             # same size, altered
    assert not store.holds(rel, entries[rel])


def test_a_local_put_leaves_no_temporary_and_matches_the_writer(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    entries = run_and_put(str(a), dict, FILES)               # fn(*args) -> the files, then the put
    w = DatasetWriter(b, load_scene("scenes/ci-small.yaml"))
    for rel, data in FILES.items():
        w.write(rel, data)
        assert w.manifest["files"][rel] == entries[rel]
        assert (a / rel).read_bytes() == (b / rel).read_bytes()
    w.close()
    assert sorted(p.name for p in (a / "images").iterdir()) == sorted(os.path.basename(r) for r in FILES)


def test_a_recorded_entry_is_journalled_and_checked_like_a_written_one(tmp_path):
    root = tmp_path / "ds"
    w = DatasetWriter(root, load_scene("scenes/ci-small.yaml"))      # the client, before the workers
    entries = put_files(str(root), FILES)
    for rel, e in entries.items():
        w.record(rel, e)
        assert w.done(rel)
    journal = (root / ".occbench.journal").read_text().splitlines()
    assert len(journal) == len(FILES) and all(rel in line for rel, line in zip(FILES, journal))
    with pytest.raises(Exception, match="outside the dataset"):
        w.record("../escape.png", entries["images/frame_000000.png"])
    w.close()


def test_a_big_manifest_is_rewritten_less_often_than_every_interval(tmp_path, monkeypatch):
    """The journal has every file: the manifest's rewrite takes at most MANIFEST_SHARE of the time."""
    from benchmark.data import writer

    clock = [1000.0]
    monkeypatch.setattr(writer.time, "monotonic", lambda: clock[0])
    w = DatasetWriter(tmp_path / "ds", load_scene("scenes/ci-small.yaml"))
    writes = []
    real = writer.atomic_write

    def slow_write(path, data):            # a manifest that takes 2 s to write
        writes.append(clock[0])
        clock[0] += 2.0
        real(path, data)

    monkeypatch.setattr(writer, "atomic_write", slow_write)
    for _ in range(100):                   # a commit every second for 100 s
        w.commit("partial")
        clock[0] += 1.0
    gaps = [b - a for a, b in zip(writes, writes[1:])]
    assert gaps and min(gaps) >= 2.0 / writer.MANIFEST_SHARE     # 40 s, not 10 s
    w.commit("complete")                   # the end is written at once
    assert len(writes) == len(gaps) + 2
