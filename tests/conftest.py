"""Fixtures shared by every test package (functions: tests/helpers)."""
import pytest

from tests.helpers.cli import run_cli
from tests.helpers.dem import tiny_case



# the longest single tests (whole sweeps of stage processes, a real solver killed and resumed):
# started first, so that the two workers do not end on them one after the other
LONG_FIRST = ("compare/test_sweep_engine.py", "compare/test_sweep_real.py")


def _module_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    defs = info.name2fixturedefs.values() if info is not None else ()
    return any(d[-1].scope == "module" for d in defs if d)


def pytest_collection_modifyitems(items):
    """xdist groups (`make test` runs --dist loadgroup; a group runs on one worker): every test that
    reads the one tiny DEM run, so that the run is made once per suite, not once per worker; the
    tests of a module that share a module-scoped fixture, so that it is built once, not on both
    workers. The longest single tests are moved to the front (xdist hands out groups first, largest
    first, then single tests in collection order)."""
    for item in items:
        if "tiny_dem_run" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("tiny_dem"))
        elif _module_fixture(item) and not item.get_closest_marker("xdist_group"):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    items.sort(key=lambda it: not any(it.nodeid.startswith(f"tests/{m}") for m in LONG_FIRST))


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
