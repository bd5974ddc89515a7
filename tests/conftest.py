"""Fixtures shared by every test package (functions: tests/helpers)."""
import pytest

from tests.helpers.cli import run_cli
from tests.helpers.dem import tiny_case



def pytest_collection_modifyitems(items):
    """Every test that reads the one tiny DEM run goes to one xdist worker (`make test` runs
    --dist loadgroup), so that the run is made once per suite, not once per worker."""
    for item in items:
        if "tiny_dem_run" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("tiny_dem"))


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture(scope="session")
def tiny_dem_run(tmp_path_factory):
    """One real tiny DEM run (box frame, 3 cycles, contacts recorded, dumps kept), made in this process
    by `dem_cases.run_dem`, for the tests that only read it: (case file, run directory, particles.h5
    path run_dem returned, its log lines). Tests must not write into the run directory."""
    from dem_cases import run_dem

    tmp = tmp_path_factory.mktemp("tiny_dem")
    case = tiny_case(tmp, frame="box", contacts="true")
    messages = []
    path = run_dem(case, tmp / "box", keep_dumps=True, progress=False, log=messages.append)
    return case, tmp / "box", path, messages
