import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
os.chdir(ROOT)  # scene paths in tests are relative to the repository
# Every test render measures each blob's centroid noise; a few exposures exercise that path at a
# fraction of the default's cost (tests that check the measurement choose their own number).
os.environ.setdefault("OCCBENCH_CENTROID_EXPOSURES", "8")


@pytest.fixture(scope="session")
def ci_small_run(tmp_path_factory):
    """scenes/ci-small.yaml rendered and evaluated once for the whole session: (out, dataset)."""
    from benchmark.cli import main

    out = tmp_path_factory.mktemp("ci-small")
    code = main(["--quiet", "run", "scenes/ci-small.yaml", "--out", str(out / "report"),
                 "--dataset", str(out / "dataset")])
    assert code == 0
    return out / "report", out / "dataset"
