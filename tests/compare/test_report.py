"""`granconv report`: self-contained HTML with embedded figures, rendered in headless Chromium."""
import base64
import json
import re
import shutil
import subprocess
import tempfile

import h5py
import numpy as np
import pytest

from granconv.case import case_config, validate

from tests.helpers.cli import assert_one_line_error, run_cli, run_cli_here
from tests.helpers.report import compared_case_dir
from tests.helpers.synthetic_fields import continuum_grid, small_case, write_roll_bed


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A two-case sweep directory and its report, rendered once for the module."""
    base = tmp_path_factory.mktemp("report")
    root = base / "sweep"
    root.mkdir()
    sq = compared_case_dir(root, "square", 45.0, fit=True, stability=True)
    compared_case_dir(root, "tall", 80.0)
    with h5py.File(sq / "solution_A.h5", "r+") as f:  # as granconv solve records a fallback and a convergence
        f.attrs["parameter_source"] = "case (fit unusable)"
        f.attrs["fit_problems"] = json.dumps(["equation fit explains 2% of the variance (< 50%)"])
        f.attrs["params_json"] = json.dumps({"T": 10.0, "R": 10.0, "nx": 24, "nz": 36})
        f.attrs["convergence"] = "none"
        f.attrs["periods"] = 400
    with h5py.File(sq / "solution_B.h5", "r+") as f:
        f.attrs["parameter_source"] = "fit"
        f.attrs["fit_values"] = json.dumps({"c0_sq": {"value": 0.5, "stderr": 0.05}})
        f.attrs["params_json"] = json.dumps({"c0_sq": 0.5, "mu": 0.1, "tau": 1.0, "nx": 12, "nz": 18})
        f.attrs["convergence"] = "periodic"
    out = base / "rep"
    p = run_cli_here("report", root, "--out", out)
    return root, out, p


def test_report_html_is_self_contained(rendered):
    root, out, p = rendered
    assert p.returncode == 0, p.stderr
    index = out / "index.html"
    assert str(index.resolve()) in p.stdout
    text = index.read_text()
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', text)
    assert len(imgs) >= 4  # two cases, rolls vs aspect, fit params, sigma_eff
    assert all(base64.b64decode(i)[:8] == b"\x89PNG\r\n\x1a\n" for i in imgs)
    assert not re.search(r'src="(?!data:)', text)  # nothing external
    assert "not converged" in text and "square" in text and "tall" in text
    assert (out / "fields_square.png").exists() and (out / "rolls_vs_aspect.png").exists()
    assert (out / "sigma_eff_square.png").exists()
    # beside each verdict: the parameters the model was solved at and the flags that qualify it
    summary = (out / "summary.txt").read_text()
    assert "model A" in summary and "fit unusable" in summary and "at c0_sq = 0.5 ± 0.05 (fit)" in summary  # the fitted ones only
    assert "neither periodic nor stationary within 400 periods" in text and "periodic after" in text
    assert "explains 2% of the variance" in text and "ρ z" not in text and "rms z-score" in text
    assert "built-in method" not in text and "<bound method" not in text  # template keys that shadow dict methods


def test_report_renders_in_chromium(rendered, tmp_path):
    root, out, p = rendered
    assert p.returncode == 0, p.stderr
    shot = tmp_path / "shot.png"
    prof = tempfile.mkdtemp()
    subprocess.run(["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={prof}", f"--screenshot={shot}", "--window-size=1400,2000",
                    f"file://{(out / 'index.html').resolve()}"], capture_output=True, timeout=120, cwd=tmp_path)
    shutil.rmtree(prof, ignore_errors=True)
    import matplotlib.image as mpimg
    img = mpimg.imread(shot)[..., :3]
    assert img.shape[0] >= 1900 and img.shape[1] >= 1300
    nonwhite = np.mean(np.any(img < 0.95, axis=-1))
    assert nonwhite > 0.2 and img.std() > 0.1  # header, tables and figures drawn, not a blank page


def test_report_bad_input(tmp_path):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    compared_case_dir(sweep, "tall", 60.0)
    assert_one_line_error(run_cli("report", tmp_path / "missing"), "not a directory")
    (tmp_path / "emptydir").mkdir()
    assert_one_line_error(run_cli("report", tmp_path / "emptydir"), "no case.toml")
    (sweep / "tall" / "compare.json").unlink()
    out = tmp_path / "rep2"
    assert_one_line_error(run_cli("report", sweep, "--out", out), "compare.json", "granconv compare")
    assert not out.exists()  # nothing written when an input is unusable


def test_report_stale_compare_is_refused(tmp_path):
    d = compared_case_dir(tmp_path, "square", 45.0)
    case = validate({**case_config(small_case(box={"height_mm": 45.0}, fill={"layers": 27.0})), "name": "square"})
    write_roll_bed(d / "fields.h5", case, continuum_grid(case, 24, 36), err=1e-3, seed=7)  # new fields, old compare.json
    assert_one_line_error(run_cli("report", d, "--out", tmp_path / "r"), "compare.json", "other fields")


def test_report_escapes_artifact_text_and_keeps_same_named_cases_apart(tmp_path):
    """Text from artifacts (fit method names, messages, flow directions, descriptions) is escaped;
    two cases with one name get their own figure file and HTML id."""
    root = tmp_path / "sweep"
    root.mkdir()
    d1 = compared_case_dir(root, "twin", 45.0, fit=True)
    d2 = root / "twin_again"
    shutil.copytree(d1, d2)  # the same case name in a second directory
    evil = '<script>alert("x")</script>'
    fit = json.loads((d1 / "fit_A.json").read_text())
    fit["methods"][evil] = {**fit["methods"]["forward"], "message": f"<b>{evil}</b>"}
    (d1 / "fit_A.json").write_text(json.dumps(fit))
    cmp = json.loads((d1 / "compare.json").read_text())
    cmp["rolls"]["dem"]["flow"]["middle"]["direction"] = evil
    (d1 / "compare.json").write_text(json.dumps(cmp))
    out = tmp_path / "rep"
    p = run_cli_here("report", root, "--out", out)
    assert p.returncode == 0, p.stderr
    text = (out / "index.html").read_text()
    assert "<script>" not in text and "<b><script" not in text
    assert "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt;" in text
    assert (out / "fields_twin.png").exists() and (out / "fields_twin-2.png").exists()
    ids = re.findall(r'id="(case-[^"]+)"', text)
    assert ids == ["case-twin", "case-twin-2"]
