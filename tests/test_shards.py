"""The sharded layout (--shards): WebDataset-named tar shards of deterministic bytes, read by
open_dataset / observations / evaluate as the plain layout is, resumed and verified like it."""
import io
import json
import tarfile

import numpy as np
import pandas as pd
import pytest

from benchmark import evaluate, observations, open_dataset
from benchmark.run.cli import main
from benchmark.core.exceptions import DatasetError
from benchmark.data.shards import pack, shard_of
from tampering import rehash

TINY = ["--scale", "0.25", "--spp", "4"]     # ci-small: 4 poses, 8 frames


def render(out, *extra):
    assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(out), *TINY, *extra]) == 0
    return out


@pytest.fixture(scope="module")
def layouts(tmp_path_factory):
    root = tmp_path_factory.mktemp("layouts")
    return render(root / "plain"), render(root / "sharded", "--shards", "3")


def test_a_tar_shard_is_a_function_of_its_members_only():
    members = [("frame_000001.png", b"\x89PNG a"), ("frame_000001.json", b"{}\n")]
    a = pack(members)
    assert a == pack(list(members)) and len(a) % 512 == 0
    with tarfile.open(fileobj=io.BytesIO(a)) as tar:
        infos = tar.getmembers()
        assert [m.name for m in infos] == [n for n, _ in members]
        assert {(m.mtime, m.uid, m.gid, m.uname, m.gname, m.mode) for m in infos} == {(0, 0, 0, "", "", 0o644)}
        assert tar.extractfile("frame_000001.png").read() == b"\x89PNG a"


def test_poses_fill_contiguous_even_shards():
    assert [shard_of(i, 4, 3) for i in range(4)] == [0, 0, 1, 2]
    assert [shard_of(i, 6, 3) for i in range(6)] == [0, 0, 1, 1, 2, 2]
    assert [shard_of(i, 2, 5) for i in range(2)] == [0, 1]        # never an empty shard


def test_shards_hold_the_plain_layouts_frames_and_solver_inputs(layouts):
    plain, sharded = layouts
    files = json.loads((sharded / "manifest.json").read_text())["files"]
    tars = sorted(k for k in files if k.startswith("shards/"))
    assert tars == [f"shards/shard_{i:06d}.tar" for i in range(3)]
    assert not any(k.startswith("images/") for k in files)
    pf, imu = pd.read_csv(plain / "frames.csv"), pd.read_csv(plain / "imu.csv").set_index("frame_id")
    seen = 0
    for t in tars:
        with tarfile.open(sharded / t) as tar:
            names = tar.getnames()
            assert names == sorted(names, key=lambda n: (n.split(".")[0], not n.endswith(".png")))
            for name in names[::2]:                 # frame_000123.png then frame_000123.json
                stem = name.split(".")[0]
                fid = int(stem.split("_")[1])
                row = pf.set_index("frame_id").loc[fid]
                assert tar.extractfile(name).read() == (plain / row.image).read_bytes()
                inp = json.loads(tar.extractfile(f"{stem}.json").read())
                assert inp["frame_id"] == fid and inp["pose_id"] == row.pose_id
                assert inp["active_leds"] == [int(x) for x in row.active_leds.split()]
                assert np.allclose(inp["gravity_c"], imu.loc[fid, ["gravity_x", "gravity_y", "gravity_z"]],
                                   rtol=1e-8, atol=0)
                assert inp["yaw_rad"] == pytest.approx(imu.loc[fid, "yaw_rad"], rel=1e-8)
                seen += 1
    assert seen == len(pf) == 8
    for rel in ("imu.csv", "leds.csv", "camera.json", "truth/ground_truth.csv", "truth/led_pixels.csv"):
        assert (sharded / rel).read_bytes() == (plain / rel).read_bytes(), rel


def test_evaluate_reads_both_layouts_alike(layouts):
    plain, sharded = layouts
    obs_p, obs_s = observations(plain), observations(sharded)
    for a, b in zip(obs_p, obs_s, strict=True):
        assert np.array_equal(a.image, b.image) and np.array_equal(a.detections.u, b.detections.u)
    cols = ["solver", "led_count", "rmse_3d_m", "n_frames"]
    ta, tb = evaluate(plain, ["pnp_sqpnp"])[cols], evaluate(sharded, ["pnp_sqpnp"])[cols]
    pd.testing.assert_frame_equal(ta, tb)
    assert ta.rmse_3d_m.notna().all()


def test_a_lost_or_altered_shard_is_refused_then_repaired(layouts, tmp_path):
    import shutil

    _, sharded = layouts
    root = tmp_path / "ds"
    shutil.copytree(sharded, root)
    victim = root / "shards/shard_000001.tar"
    good = victim.read_bytes()
    victim.write_bytes(good[:600] + bytes([good[600] ^ 1]) + good[601:])    # one bit of a frame
    with pytest.raises(DatasetError, match=r"shard_000001.tar: altered.*--resume"):
        open_dataset(root)
    victim.unlink()
    with pytest.raises(DatasetError, match=r"shard_000001.tar: missing"):
        open_dataset(root)
    assert main(["--quiet", "render", str(root), "--out", str(root)]) == 0     # the repair: --shards kept
    assert victim.read_bytes() == good
    assert (root / "manifest.json").read_bytes() == (sharded / "manifest.json").read_bytes()


def test_a_dataset_keeps_its_layout(layouts, tmp_path):
    import shutil

    _, sharded = layouts
    root = tmp_path / "ds"
    shutil.copytree(sharded, root)
    for extra in ([], ["--shards", "2"]):
        assert main(["--quiet", "render", "scenes/ci-small.yaml", "--out", str(root), *TINY, *extra]) == 2


# ------------------------------------------------------------- one name, one member, one frame
def _tar(members):
    """A tar by the tarfile module's plain writer, duplicates and all (what pack refuses)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


@pytest.mark.parametrize("second", ["frame_000001.png", "./frame_000001.png"])
def test_a_shard_with_a_member_twice_is_refused(tmp_path, second):
    from benchmark.data.shards import index
    p = tmp_path / "shard_000000.tar"
    p.write_bytes(_tar([("frame_000001.png", b"\x89PNG a"), ("frame_000001.json", b"{}\n"),
                        (second, b"\x89PNG b")]))
    with pytest.raises(DatasetError, match=rf"^{p}: member '{second}' appears twice \(as "
                                           r"'frame_000001.png' before it\)"):
        index(p, "shards/shard_000000.tar")
    p.write_bytes(_tar([("frame_000001.png", b"\x89PNG a"), ("frame_000001.json", b"{}\n")]))
    assert set(index(p, "s.tar")) == {"s.tar/frame_000001.png", "s.tar/frame_000001.json"}


def test_the_writer_never_packs_a_member_twice_nor_plans_one_image_twice(monkeypatch):
    from benchmark.run import plan as P
    from benchmark.scene import load_scene
    with pytest.raises(ValueError, match="'./frame_000001.png' twice"):
        pack([("frame_000001.png", b"a"), ("./frame_000001.png", b"b")])
    scene = load_scene("scenes/ci-small.yaml")
    assert len({fr.image for fr in P.plan(scene, shards=3)}) == len(P.plan(scene)) == 8
    monkeypatch.setattr(P, "image_name", lambda fid, output: "images/frame.png")
    with pytest.raises(ValueError, match="two frames name one image"):
        P.plan(scene)


@pytest.fixture(scope="module")
def tiny_sharded(tmp_path_factory):
    """ci-small at 1/4 scale, one pose (two frames) in one shard."""
    return render(tmp_path_factory.mktemp("tiny") / "ds", "--poses", "1", "--shards", "1")


def test_a_dataset_whose_shard_holds_a_member_twice_is_refused(tiny_sharded, tmp_path, capsys):
    """A member appended again under its name (what ``tar -r`` does): one reader takes the first,
    another the last; refused on read, naming the shard and the member, and by `occbench
    evaluate` in one line, nothing written."""
    import shutil
    ds = tmp_path / "ds"
    shutil.copytree(tiny_sharded, ds)
    shard = ds / "shards/shard_000000.tar"
    with tarfile.open(shard) as tar:
        first = tar.getmembers()[0]
        data = tar.extractfile(first).read()
    with tarfile.open(shard, "a") as tar:
        info = tarfile.TarInfo(first.name)
        info.size = len(data)
        tar.addfile(info, io.BytesIO(data))
    rehash(ds)
    want = f"{shard}: member '{first.name}' appears twice"
    with pytest.raises(DatasetError, match=want):
        open_dataset(ds)
    assert main(["--quiet", "evaluate", str(ds), "--out", str(tmp_path / "r"), "--solver", "pnp_sqpnp"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and want in err[0] and not (tmp_path / "r").exists()


@pytest.mark.parametrize("same", [lambda im: im, lambda im: im.replace(".tar/", ".tar/./")],
                         ids=["the same name", "the same path"])
def test_two_frames_naming_one_image_are_refused(tiny_sharded, tmp_path, same):
    import shutil
    ds = tmp_path / "ds"
    shutil.copytree(tiny_sharded, ds)
    frames = pd.read_csv(ds / "frames.csv", dtype=str, keep_default_na=False)
    frames.loc[1, "image"] = same(frames.image[0])
    frames.to_csv(ds / "frames.csv", index=False)
    rehash(ds)
    with pytest.raises(DatasetError, match=rf"^{ds / 'frames.csv'}: row 3: frame_id 1 names image "
                                           rf"'{frames.image[1]}', as frame_id 0 does \(row 2\)"):
        open_dataset(ds)
