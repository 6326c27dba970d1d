import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
os.chdir(ROOT)  # scene paths in tests are relative to the repository
# Every test render measures each blob's centroid noise; 8 exposures (a raw frame's default; an
# ISP's output would take 200) keep that cheap (tests that check the measurement choose their own).
os.environ.setdefault("OCCBENCH_CENTROID_EXPOSURES", "8")


@pytest.fixture(scope="session")
def ci_small_run(tmp_path_factory):
    """scenes/ci-small.yaml rendered and evaluated once for the whole session: (out, dataset)."""
    from benchmark.run.cli import main

    out = tmp_path_factory.mktemp("ci-small")
    code = main(["--quiet", "run", "scenes/ci-small.yaml", "--out", str(out / "report"),
                 "--dataset", str(out / "dataset")])
    assert code == 0
    return out / "report", out / "dataset"
