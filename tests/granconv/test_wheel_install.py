"""The built wheel, installed (not editable) into a fresh virtualenv, runs: `granconv --help`,
`python -m granconv`, and a complete report (its speed and stability section from the packaged docs)."""
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from tests.helpers.report import compared_case_dir

ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("build")
pytestmark = pytest.mark.slow  # a wheel build, a virtualenv and a report: 2-3 min on this machine


def _run(*cmd, **kw):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "GRANCONV_ALL_ARGS")}
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=env, timeout=600, **kw)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """bin/ of a virtualenv with only the wheel installed; the other dependencies come from this
    environment's site-packages through a path file (no download, no editable finder)."""
    tmp = tmp_path_factory.mktemp("wheel")
    p = _run(sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", tmp / "dist", ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    wheel = next((tmp / "dist").glob("granconv-*.whl"))
    venv = tmp / "venv"
    assert _run(sys.executable, "-m", "venv", "--without-pip", venv).returncode == 0
    py = venv / "bin" / "python"
    p = _run(sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", "-q", wheel)
    assert p.returncode == 0, p.stderr
    site = _run(py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").stdout.strip()
    (Path(site) / "granconv_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return venv / "bin", tmp


def test_installed_package_is_the_wheel_and_the_command_runs(installed):
    bin_dir, _ = installed
    p = _run(bin_dir / "python", "-c", "import granconv, compare.report; print(granconv.__file__)", cwd="/")
    assert p.returncode == 0, p.stderr
    assert str(ROOT) not in p.stdout and "site-packages" in p.stdout  # not the checkout
    for cmd in ([bin_dir / "granconv", "--help"], [bin_dir / "python", "-m", "granconv", "--help"]):
        p = _run(*cmd, cwd="/")
        assert p.returncode == 0 and "cg" in p.stdout and "report" in p.stdout, p.stderr


def test_report_from_the_wheel_is_complete(installed):
    bin_dir, tmp = installed
    root = tmp / "runs"
    root.mkdir()
    d = compared_case_dir(root, "square", 45.0)
    p = _run(bin_dir / "granconv", "report", d, "--out", tmp / "report", cwd="/")
    assert p.returncode == 0, p.stderr
    assert "left out" not in p.stderr
    html = (tmp / "report" / "index.html").read_text()
    assert 'id="bench"' in html  # the speed, accuracy and stability section, from the packaged docs
