"""The test tree's own layout rule: no test module imports another test module (or a conftest).

Shared functions live in tests/helpers/, fixtures in conftest.py; a test file that imports another
one couples their collection, hides the helper, and breaks when the other file is moved or split.
"""
import ast
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent


def _is_test_module(name: str) -> bool:
    """A dotted module name whose last part is a test module (test_*, bench_*) or a conftest."""
    last = name.rsplit(".", 1)[-1]
    return last.startswith(("test_", "bench_")) or last == "conftest"


def imported_test_modules(source: str) -> list[str]:
    """Every test module (or conftest) that `source` imports, anywhere in the file, relative or absolute."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if any(_is_test_module(p) for p in a.name.split("."))]
        elif isinstance(node, ast.ImportFrom):
            mod = "." * node.level + (node.module or "")
            if node.module and any(_is_test_module(p) for p in node.module.split(".")):
                found.append(mod)
            elif node.level or node.module in (None, "tests") or (node.module or "").startswith("tests."):
                sep = "" if mod.endswith(".") else "."
                found += [f"{mod}{sep}{a.name}" for a in node.names if _is_test_module(a.name)]
    return found


def _test_files() -> list[Path]:
    return sorted(p for pat in ("test_*.py", "bench_*.py") for p in TESTS.rglob(pat))


@pytest.mark.parametrize("source,expected", [
    ("from pkg.granconv.test_bad_inputs import Sandbox", ["pkg.granconv.test_bad_inputs"]),
    ("import pkg.compare.test_report as r", ["pkg.compare.test_report"]),
    ("from .test_cg_pipeline import roll_particles", [".test_cg_pipeline"]),
    ("from tests.coarse_grain import bench_cg, other", ["tests.coarse_grain.bench_cg"]),
    ("from . import bench_cg", [".bench_cg"]),
    ("from tests.conftest import cli", ["tests.conftest"]),
    ("def f():\n    import pkg.test_bad_inputs as bad\n", ["pkg.test_bad_inputs"]),
    ("from tests.helpers.cg import roll_particles\nimport pytest\nfrom granconv import stage", []),
])
def test_the_rule_sees_every_form_of_import(source, expected):
    assert imported_test_modules(source) == expected


def test_no_test_module_imports_another():
    files = _test_files()
    assert len(files) > 50, files  # the whole tree was scanned, not an empty glob
    bad = {str(p.relative_to(TESTS.parent)): m for p in files if (m := imported_test_modules(p.read_text()))}
    assert not bad, f"tests import other test modules (move the helper to tests/helpers/): {bad}"


def test_helpers_hold_no_tests():
    for p in (TESTS / "helpers").glob("*.py"):
        tree = ast.parse(p.read_text())
        tests = [n.name for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("test")]
        assert not tests, (p.name, tests)
        assert not imported_test_modules(p.read_text()), p.name


# where a rename or fsync may stand: the one atomic writer, and the two moves of complete scratch files
RENAMES_ALLOWED = {"granconv/artifacts.py", "granconv/stage.py", "dem_cases/stage.py"}
PACKAGES = ("granconv", "dem_cases", "coarse_grain", "continuum", "compare", "studies")


def renames_and_fsyncs(source: str) -> list[str]:
    """`os.fsync`, `os.replace`, `os.rename` and any `.rename(...)` call in `source`, as `name:line`."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            f = node.func
            on_os = isinstance(f.value, ast.Name) and f.value.id == "os"
            if (on_os and f.attr in ("fsync", "replace", "rename", "renames")) or f.attr == "rename":
                found.append(f"{f.attr}:{node.lineno}")
    return found


def test_renames_and_fsyncs_are_seen():
    src = "import os\nos.replace(a, b)\np.rename(q)\nos.fsync(fd)\ns.replace('a', 'b')\n"
    assert renames_and_fsyncs(src) == ["replace:2", "rename:3", "fsync:4"]


def test_one_atomic_writer():
    root = TESTS.parent
    files = [p for pkg in PACKAGES for p in (root / pkg).rglob("*.py")]
    assert len(files) > 50, files
    hits = {str(p.relative_to(root)): h for p in files if (h := renames_and_fsyncs(p.read_text()))}
    assert set(hits) <= RENAMES_ALLOWED, {k: v for k, v in hits.items() if k not in RENAMES_ALLOWED}
    assert [h for h in hits["granconv/artifacts.py"] if h.startswith("fsync")]  # the writer is where we think
    fsyncs = [k for k, v in hits.items() if any(h.startswith("fsync") for h in v)]
    assert fsyncs == ["granconv/artifacts.py"], fsyncs
