"""A dataset in an object store (``--out`` a URL): an fsspec memory filesystem stands in for s3://,
gs://, az://.  The same manifest and files as a local folder's render, whichever executor; a
crash mid-run then a rerun gives the same bytes; verification names an altered object; the
evaluation reads the URL and gives the local dataset's table.

``memory://`` is this process's memory: the pool's workers (separate processes) cannot see it, so a
pool renders into it with the bytes sent back (``--writes auto`` picks that; ``--writes workers``
is refused).  The workers writing through a URL are tested on ``file://`` here, and on an object
store that every process sees, killed mid-run, in ``tests/test_resume.py``."""
import json
import uuid

import pytest

from benchmark.run import rendering
from benchmark.run import evaluation
from benchmark.run.cli import main
from benchmark.core.exceptions import DatasetError
from benchmark.data.reader import open_dataset
from benchmark.data.writer import DatasetWriter, LOCK, JOURNAL
from benchmark.core.exceptions import UsageError
from benchmark.scene import load_scene
from benchmark.data.store import Store, state_dir, location

TINY = ["--scale", "0.25", "--spp", "4"]     # ci-small: 4 poses, 8 frames


@pytest.fixture(autouse=True)
def _state(tmp_path, monkeypatch):
    monkeypatch.setenv("OCCBENCH_STATE_DIR", str(tmp_path / "state"))


@pytest.fixture
def url():
    u = f"memory://occbench-test/{uuid.uuid4().hex}"
    yield u
    store = Store(u)
    if store.fs.exists(store.root):
        store.fs.rm(store.root, recursive=True)


def render(out, *extra) -> int:
    return main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(out), *TINY, *extra])


def contents(out) -> dict[str, bytes]:
    """Every object under ``out`` (a folder or a URL) by its dataset-relative name."""
    store = Store(str(out))
    return {p[len(store.root) + 1:]: store.fs.cat_file(p) for p in store.fs.find(store.root)}


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The reference: ci-small rendered into a local folder, in one process, in both layouts."""
    ref = {}
    for name, extra in {"plain": [], "shards": ["--shards", "3"]}.items():
        out = tmp_path_factory.mktemp("local") / name
        assert render(out, *extra) == 0
        ref[name] = contents(out)
    return ref


@pytest.mark.parametrize("extra", [[], pytest.param(["--workers", "2"], marks=pytest.mark.slow),
                                   pytest.param(["--shards", "3"], marks=pytest.mark.slow)],
                         ids=["local", "pool2", "shards"])                # (9 s each)
def test_a_render_into_memory_equals_a_local_folder_render(local, url, extra):
    assert render(url, *extra) == 0
    got = contents(url)
    ref = local["shards" if "--shards" in extra else "plain"]
    assert got.keys() == ref.keys() and got == ref        # manifest and every file, byte for byte
    assert not state_dir(location(url)).exists()          # no lock or journal left on this machine


@pytest.mark.slow   # 11 s: renders with workers
def test_workers_write_through_a_file_url_and_memory_is_refused_to_them(local, tmp_path, url):
    out = tmp_path / "ds"
    assert render(f"file://{out}", "--workers", "2", "--writes", "workers") == 0
    assert contents(out) == local["plain"]
    with pytest.raises(UsageError, match="memory"):
        rendering.worker_writes("workers", "local", 2, None, location(url))
    assert not rendering.worker_writes("auto", "local", 2, None, location(url))


@pytest.mark.slow   # 10 s; the kills of test_resume stay
def test_a_crash_mid_run_then_a_rerun_gives_the_same_bytes(local, url, monkeypatch):
    real, calls = rendering.render_poses, []

    def crashing(*args):
        calls.append(args)
        if len(calls) == 3:
            raise RuntimeError("simulated crash")
        return real(*args)

    monkeypatch.setattr(rendering, "render_poses", crashing)
    assert render(url) == 1                        # the CLI's answer to an unexpected error
    root = location(url)
    journal = [json.loads(line)["file"] for line in (state_dir(root) / JOURNAL).read_text().splitlines()]
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["status"] == "partial" and (root / LOCK).exists()         # the lease still held
    recorded = {*journal, *manifest["files"]}
    assert len({n for n in recorded if n.startswith("images/")}) == 4   # two poses' frames recorded
    assert len({n for n in recorded if n.startswith("truth/.centroid_noise")}) == 2   # and their parts
    calls.clear()
    assert render(url) == 0
    assert len(calls) == 2                                        # only the two poses not finished
    assert contents(url) == local["plain"]


@pytest.mark.slow   # 13 s: renders; test_store.py and test_shards.py hold verification and repair
def test_verification_names_an_altered_object_and_a_rerun_repairs_it(local, url):
    assert render(url) == 0
    root = location(url)
    rel = "images/frame_000003.png"
    data = (root / rel).read_bytes()
    (root / rel).write_bytes(data[:-1] + bytes([data[-1] ^ 1]))            # same size, one bit
    with pytest.raises(DatasetError, match=f"{rel}: altered"):
        open_dataset(url)
    (root / rel).write_bytes(data[:-5])
    with pytest.raises(DatasetError, match=f"{rel}: truncated"):
        open_dataset(url, verify=False)
    assert main(["--quiet", "render", url, "--out", url, "--resume"]) == 0    # the repair it names
    assert contents(url) == local["plain"]


@pytest.mark.slow   # 15 s: a run through a URL
def test_evaluate_reads_the_url_and_gives_the_local_table(local, url, tmp_path):
    assert render(url, "--shards", "3") == 0
    ref = tmp_path / "ref"
    store = Store(str(ref))
    for rel, data in local["shards"].items():
        store.put(rel, data)
    tables = [evaluation.evaluate_dataset(ds, tmp_path / f"report{i}", solvers=["pnp_sqpnp"], progress=False)
              for i, ds in enumerate([url, ref])]
    differ = [c for c in tables[0] if not tables[0][c].equals(tables[1][c])]
    assert len(tables[0]) > 0 and differ in ([], ["median_time_ms"]), differ     # all but the clock
    ds, ds_ref = open_dataset(url), open_dataset(ref)
    assert [bytes(ds.image(i).read()) for i in ds.frames["image"]] == \
        [bytes(ds_ref.image(i).read()) for i in ds_ref.frames["image"]]


def test_a_lease_of_another_host_is_refused(url):
    (location(url) / LOCK).write_bytes(json.dumps({"host": "elsewhere", "pid": 1, "since": "then"}).encode())
    with pytest.raises(DatasetError, match="host elsewhere"):
        DatasetWriter(url, load_scene("scenes/ci-small.yaml"))


def test_an_unknown_protocol_is_one_line_naming_the_url_and_the_package(capsys):
    pytest.importorskip("fsspec")
    import importlib.util
    if importlib.util.find_spec("gcsfs"):
        pytest.skip("gcsfs is installed")
    assert render("gs://bucket/ds") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gs://bucket/ds" in err[0] and "pip install gcsfs" in err[0], err
