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
