"""An evaluate (score, run) folder always holds one whole run.

The run is written into a staging folder beside ``--out`` and replaces it in one step at the end;
an error leaves the previous folder byte for byte, a folder that is not an occbench report is
never replaced, and the output path is checked before any detection.
"""
import errno
import os

import pandas as pd
import pytest

from benchmark import report
from benchmark.run import outdir
from benchmark.run import evaluation
from benchmark.run.cli import main

TINY = ["--scale", "0.25", "--spp", "4", "--poses", "1"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny") / "ds"
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(root), *TINY]) == 0
    return root


def snapshot(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def leftovers(parent):
    return sorted(p.name for p in parent.iterdir() if ".occbench-" in p.name)


def evaluate(ds, out, *solvers):
    args = [a for s in solvers for a in ("--solver", s)]
    return main(["--quiet", "evaluate", str(ds), "--out", str(out), *args])


def one_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def no_detection(monkeypatch):
    def fail(*_a, **_k):
        raise AssertionError("detection ran before the output path was checked")
    monkeypatch.setattr(evaluation, "detect_frames", fail)


def test_a_second_run_replaces_the_whole_folder(tiny, tmp_path):
    out = tmp_path / "r"
    assert evaluate(tiny, out, "pnp_sqpnp", "pnp_epnp") == 0
    assert {"pe_map_pnp_sqpnp.png", "pe_map_pnp_epnp.png"} <= {p.name for p in out.iterdir()}
    assert evaluate(tiny, out, "pnp_epnp") == 0
    names = {p.name for p in out.iterdir()}
    assert "pe_map_pnp_epnp.png" in names and "pe_map_pnp_sqpnp.png" not in names
    assert set(pd.read_csv(out / "per_frame.csv").solver) == {"pnp_epnp"}
    assert leftovers(tmp_path) == []
    assert oct(out.stat().st_mode & 0o777) == oct(0o777 & ~outdir._umask())


def test_a_failure_midway_leaves_the_old_folder_byte_identical(tiny, tmp_path, monkeypatch, capsys):
    out = tmp_path / "r"
    assert evaluate(tiny, out, "pnp_sqpnp") == 0
    before = snapshot(out)

    def half_written(scored, table, name, folder, **_kw):
        (folder / "metrics.csv").write_text("half")
        raise RuntimeError("disk on fire")
    monkeypatch.setattr(report, "write_scene_report", half_written)
    assert evaluate(tiny, out, "pnp_epnp") == 1
    assert snapshot(out) == before
    assert leftovers(tmp_path) == []


def test_ctrl_c_during_solving_leaves_the_old_folder(tiny, tmp_path, monkeypatch, capsys):
    out = tmp_path / "r"
    assert evaluate(tiny, out, "pnp_sqpnp") == 0
    before = snapshot(out)

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt
    monkeypatch.setattr(evaluation, "solve", interrupted)
    assert evaluate(tiny, out, "pnp_epnp") == 130
    assert snapshot(out) == before and leftovers(tmp_path) == []


def test_out_that_is_a_file_is_2_before_detection(tiny, tmp_path, monkeypatch, capsys):
    f = tmp_path / "file"
    f.write_text("mine")
    no_detection(monkeypatch)
    assert evaluate(tiny, f, "pnp_sqpnp") == 2
    assert one_line(capsys) == f"occbench: error: --out {f}: exists and is not a folder; choose another --out"
    assert f.read_text() == "mine" and leftovers(tmp_path) == []


@pytest.mark.parametrize("command", ["evaluate", "score", "run"])
def test_a_folder_that_is_not_a_report_is_never_replaced(tiny, tmp_path, monkeypatch, capsys, command):
    home = tmp_path / "home"
    (home / "thesis").mkdir(parents=True)
    (home / "notes.txt").write_text("mine")
    before = snapshot(home)
    no_detection(monkeypatch)
    monkeypatch.setattr(evaluation, "render_dataset", lambda *_a, **_k: pytest.fail("rendered"))
    est = tmp_path / "est.csv"
    est.write_text("frame_id,x_m,y_m,z_m,qw,qx,qy,qz,time_ms\n0,,,,,,,,\n1,,,,,,,,\n")
    args = {"evaluate": ["evaluate", str(tiny)], "score": ["score", str(tiny), str(est)],
            "run": ["run", "scenes/ci-small.yaml", *TINY]}[command]
    assert main(["--quiet", *args, "--out", str(home)]) == 2
    line = one_line(capsys)
    assert f"--out {home}: a folder that is not an occbench report" in line and "notes.txt" in line
    assert snapshot(home) == before and leftovers(tmp_path) == []


def test_a_read_only_parent_is_2_naming_the_path_before_detection(tiny, tmp_path, monkeypatch, capsys):
    out = tmp_path / "ro" / "r"
    where = str(tmp_path / "ro" / "r.occbench-tmp-x")

    def read_only(*_a, **_k):
        raise OSError(errno.EROFS, "Read-only file system", where)
    monkeypatch.setattr(outdir.tempfile, "mkdtemp", read_only)
    no_detection(monkeypatch)
    assert evaluate(tiny, out, "pnp_sqpnp") == 2
    assert one_line(capsys) == f"occbench: error: --out {out}: cannot write in {where} (Read-only file system)"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder anyway")
def test_a_really_read_only_parent_is_2(tiny, tmp_path, monkeypatch, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    no_detection(monkeypatch)
    try:
        assert evaluate(tiny, ro / "r", "pnp_sqpnp") == 2
        assert str(ro) in one_line(capsys)
    finally:
        ro.chmod(0o755)


def test_what_a_killed_run_left_is_cleaned_by_the_next(tiny, tmp_path):
    out = tmp_path / "r"
    assert evaluate(tiny, out, "pnp_sqpnp") == 0
    stale = tmp_path / "r.occbench-tmp-dead"
    stale.mkdir()
    (stale / "metrics.csv").write_text("from a killed run")
    assert evaluate(tiny, out, "pnp_sqpnp") == 0
    assert leftovers(tmp_path) == []


def test_a_run_killed_mid_swap_gets_its_previous_folder_back(tmp_path):
    out = tmp_path / "r"
    aside = tmp_path / "r.occbench-old-dead"         # out renamed aside, the new one not yet in
    aside.mkdir()
    (aside / "meta.json").write_text('{"dataset_sha256": "x", "scene": "s"}')
    new = tmp_path / "r.occbench-tmp-dead"
    (new / "dataset").mkdir(parents=True)
    (new / "dataset" / "manifest.json").write_text("{}")     # run's dataset, carried over
    outdir.clean_leftovers(out, keep=("dataset",))
    assert (out / "meta.json").is_file() and (out / "dataset" / "manifest.json").is_file()
    assert leftovers(tmp_path) == []


def test_run_keeps_its_dataset_inside_the_report_folder(tmp_path):
    out = tmp_path / "r"
    assert main(["--quiet", "run", "scenes/ci-small.yaml", "--out", str(out), *TINY,
                 "--solver", "pnp_sqpnp", "--solver", "pnp_epnp"]) == 0
    dataset = snapshot(out / "dataset")
    assert main(["--quiet", "run", "scenes/ci-small.yaml", "--out", str(out), *TINY,
                 "--solver", "pnp_epnp"]) == 0
    assert snapshot(out / "dataset") == dataset
    assert not (out / "pe_map_pnp_sqpnp.png").exists() and (out / "pe_map_pnp_epnp.png").exists()
    assert leftovers(tmp_path) == []


def test_out_cannot_be_the_dataset(tiny, capsys):
    before = snapshot(tiny)
    assert evaluate(tiny, tiny, "pnp_sqpnp") == 2
    assert "is the dataset folder" in one_line(capsys)
    assert snapshot(tiny) == before


# ---------------------------------------------------------------------- one run at a time
HOLD = ("import sys, time; from benchmark.run import outdir\n"
        "with outdir.held(sys.argv[1]):\n"
        "    print('held', flush=True); time.sleep(60)\n")


def test_a_refused_run_touches_nothing_of_the_live_one(tiny, tmp_path, capsys, monkeypatch):
    """A second evaluate into a folder a live run holds is refused before it cleans anything:
    the live run's staging folder (which a killed run's would look like) is left as it is."""
    import subprocess
    import sys
    out = tmp_path / "r"
    live_staging = tmp_path / f"r{outdir.STAGING}live"
    live_staging.mkdir()
    (live_staging / "per_frame.csv").write_text("being written\n")
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        with monkeypatch.context() as m:
            no_detection(m)
            assert evaluate(tiny, out, "pnp_sqpnp") == 2
        line = one_line(capsys)
        assert "another occbench run is writing this report" in line and str(out) in line, line
        assert (live_staging / "per_frame.csv").read_text() == "being written\n"
        assert not out.exists()
    finally:
        p.kill()
        p.wait()
    assert evaluate(tiny, out, "pnp_sqpnp") == 0          # the lock dies with its holder
    assert not live_staging.exists()                       # now a killed run's: cleaned


def test_the_lock_is_reentrant_in_one_process(tmp_path):
    out = tmp_path / "r"
    with outdir.held(out):
        with outdir.replaced(out) as tmp:
            (tmp / outdir.MARKER).write_text('{"dataset_sha256": "x", "scene": "s"}')
    assert outdir.is_report(out)


def test_a_report_without_its_marker_replaces_nothing(tmp_path):
    out = tmp_path / "r"
    with outdir.replaced(out) as tmp:
        (tmp / outdir.MARKER).write_text('{"dataset_sha256": "x", "scene": "s"}')
    before = snapshot(out)
    with pytest.raises(RuntimeError, match="has no meta.json"):
        with outdir.replaced(out) as tmp:
            (tmp / "per_frame.csv").write_text("half a report\n")
    assert snapshot(out) == before and leftovers(tmp_path) == []


# ------------------------------------------------------------------ links and store URLs
def test_a_symlinked_out_is_written_through(tiny, tmp_path):
    real, link = tmp_path / "real", tmp_path / "link"
    assert evaluate(tiny, real, "pnp_epnp") == 0
    link.symlink_to(real, target_is_directory=True)
    assert evaluate(tiny, link, "pnp_sqpnp") == 0
    assert link.is_symlink() and link.resolve() == real.resolve()
    assert set(pd.read_csv(real / "per_frame.csv").solver) == {"pnp_sqpnp"}
    assert leftovers(tmp_path) == []


def test_a_url_out_without_its_filesystem_is_refused_and_names_the_package(tiny, tmp_path, capsys,
                                                                           monkeypatch):
    pytest.importorskip("fsspec")
    import importlib.util
    if importlib.util.find_spec("s3fs") is not None:
        pytest.skip("s3fs is installed: the missing-backend case cannot be shown")
    monkeypatch.chdir(tmp_path)
    no_detection(monkeypatch)
    assert evaluate(tiny, "s3://bucket/report", "pnp_sqpnp") == 2
    line = one_line(capsys)
    assert "s3://bucket/report" in line and "pip install s3fs" in line, line
    assert list(tmp_path.iterdir()) == []                  # no folder named 's3:'


def test_a_store_url_out_holds_the_whole_report(tiny):
    """memory:// is fsspec's in-process store: the report is put there, meta.json included, and a
    second report drops the first one's objects that it does not hold."""
    fsspec = pytest.importorskip("fsspec")
    fs = fsspec.filesystem("memory")
    url = "memory://occbench-test/report"
    assert evaluate(tiny, url, "pnp_sqpnp", "pnp_epnp") == 0
    names = {k.rsplit("/", 1)[-1] for k in fs.find("/occbench-test/report")}
    assert {"meta.json", "per_frame.csv", "pe_map_pnp_sqpnp.png", "pe_map_pnp_epnp.png"} <= names
    assert evaluate(tiny, url, "pnp_epnp") == 0
    names = {k.rsplit("/", 1)[-1] for k in fs.find("/occbench-test/report")}
    assert "pe_map_pnp_epnp.png" in names and "pe_map_pnp_sqpnp.png" not in names
    fs.rm("/occbench-test", recursive=True)
