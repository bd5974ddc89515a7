"""`granconv compare`: hash checks, field errors in DEM error bars, roll matching, verdicts, outputs."""
import csv
import json

import pytest

from compare.comparison.stage import compare_run
from compare.comparison.field_errors import field_errors
from granconv.fields import read_fields

from tests.helpers.cli import assert_one_line_error, run_cli
from tests.helpers.synthetic_fields import (continuum_grid, roll_run_dir, small_case, write_case_toml,
                                           write_roll_bed)


@pytest.fixture
def run_dir(tmp_path):
    case = small_case()
    # A: the DEM's two rolls without its noise; B: four rolls instead of two
    return roll_run_dir(tmp_path / "case1", case), case


def test_compare_verdicts_and_outputs(run_dir):
    d, case = run_dir
    res = compare_run(d, quiet=True)
    assert res["rolls"]["dem"]["count"] == 2 and res["rolls"]["A"]["count"] == 2
    assert res["rolls"]["B"]["count"] == 4
    assert res["matches"]["A"]["verdict"] == "agrees"
    assert res["matches"]["B"]["verdict"] == "different rolls"
    assert res["best_model"] == "A"
    # A equals the DEM up to the DEM noise: z-scores of order one; B is many sigma off
    za = res["field_errors"]["A"]["cycle_mean"]["vz"]["z_rms"]
    zb = res["field_errors"]["B"]["cycle_mean"]["vz"]["z_rms"]
    assert 0.5 < za < 2.0 and zb > 3 * za
    assert res["field_errors"]["A"]["phase"]["rho"]["z_rms"] is not None
    rows = list(csv.DictReader(open(d / "compare.csv")))
    assert len(rows) == 1 and rows[0]["A_verdict"] == "agrees" and rows[0]["B_n_rolls"] == "4"
    j = json.loads((d / "compare.json").read_text())
    assert j["input_hash"] == res["input_hash"]


def test_compare_cli_skip_and_set_aside(run_dir):
    d, case = run_dir
    p = run_cli("compare", d)
    assert p.returncode == 0, p.stderr
    assert "verdict" in p.stdout and "A" in p.stdout
    p2 = run_cli("compare", d)
    assert "up to date" in p2.stderr
    # a new solution B → the old compare.json is kept aside, not overwritten
    write_roll_bed(d / "solution_B.h5", case, continuum_grid(case), stage="solve", seed=9, n_rolls=2, shift=3)
    p3 = run_cli("compare", d)
    assert p3.returncode == 0, p3.stderr
    assert list(d.glob("compare.superseded-*.json"))


def test_misplaced_rolls(tmp_path):
    case = small_case()
    d = tmp_path / "c"
    d.mkdir()
    write_case_toml(d / "case.toml", case)
    g = continuum_grid(case)
    write_roll_bed(d / "fields.h5", case, g, err=1e-4, seed=1)
    write_roll_bed(d / "solution_A.h5", case, g, stage="solve", seed=2, shift=4)   # rolls shifted by 4 cells
    res = compare_run(d, models=("A",), quiet=True)
    assert res["matches"]["A"]["verdict"] == "rolls misplaced"
    dom = res["matches"]["A"]["dominant"]
    dx = 4 * continuum_grid(case).dx
    assert dom["ccw"]["distance"] == pytest.approx(dx, rel=0.25) and dom["cw"]["distance"] == pytest.approx(dx, rel=0.25)


def test_regrid_when_grids_differ(tmp_path):
    case = small_case()
    g1, g2 = continuum_grid(case, 24, 32), continuum_grid(case, 48, 64)
    write_roll_bed(tmp_path / "f.h5", case, g1, err=1e-3)
    write_roll_bed(tmp_path / "s.h5", case, g2, stage="solve")
    fe = field_errors(read_fields(tmp_path / "f.h5"), read_fields(tmp_path / "s.h5"), 0.01)
    assert fe["regridded"] and fe["cycle_mean"]["vz"]["z_rms"] < 3


@pytest.mark.parametrize("what", ["missing", "other_case", "bad_models"])
def test_bad_input_one_line(run_dir, what):
    d, case = run_dir
    before = {p.name: p.stat().st_mtime_ns for p in d.iterdir()}
    if what == "missing":
        (d / "solution_B.h5").unlink()
        before.pop("solution_B.h5")
        assert_one_line_error(run_cli("compare", d, "--models", "A,B"), "solution_B.h5", "missing")
    elif what == "other_case":
        other = small_case(drive={"gamma": 2.0})
        write_roll_bed(d / "solution_A.h5", other, continuum_grid(other), stage="solve")
        before["solution_A.h5"] = (d / "solution_A.h5").stat().st_mtime_ns
        assert_one_line_error(run_cli("compare", d), "solution A", "different case", "drive.gamma")
    else:
        assert_one_line_error(run_cli("compare", d, "--models", "A,Q"), "--models")
    after = {p.name: p.stat().st_mtime_ns for p in d.iterdir()}
    assert after == before  # nothing written, nothing overwritten


def test_not_a_run_dir(tmp_path):
    assert_one_line_error(run_cli("compare", tmp_path / "nope"), "not a directory")
    (tmp_path / "empty").mkdir()
    assert_one_line_error(run_cli("compare", tmp_path / "empty"), "case.toml")


def test_solutions_at_case_values_are_not_judged(run_dir):
    """A model with parameters to fit is judged only at fitted values; one whose constants are the
    grains' own (model C) is judged at the case values."""
    import h5py
    from types import SimpleNamespace
    from compare.comparison.matching import best_model_text
    from compare.comparison.stage import parameter_record
    d, case = run_dir
    with h5py.File(d / "solution_A.h5", "a") as f:
        f.attrs["parameter_source"] = "case (fit unusable)"
    res = compare_run(d, quiet=True, force=True)
    assert res["matches"]["A"]["verdict"] == "not fitted"
    assert res["matches"]["B"]["verdict"] == "different rolls"  # judged: no source recorded
    assert res["best_model"] is None and best_model_text(res) == "neither"
    with h5py.File(d / "solution_B.h5", "a") as f:
        f.attrs["parameter_source"] = "case"
    res = compare_run(d, quiet=True, force=True)
    assert res["matches"]["B"]["verdict"] == "not fitted" and best_model_text(res) == "none judged"
    assert parameter_record("A", SimpleNamespace(attrs={"parameter_source": "fit"}))["judged"]
    assert parameter_record("C", SimpleNamespace(attrs={"parameter_source": "case"}))["judged"]
