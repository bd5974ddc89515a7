"""A model with a temperature equation and no fitted constants (model C) as one more column of compare
and the report: the models come from the run directory's solution_<M>.h5, T_g is compared against the
coarse-grained temperature, and the verdict says that fits do not apply (synthetic fields, 24 × 32)."""
import numpy as np
import pytest

from compare.comparison.stage import compare_run
from compare.comparison.summary import verdict_table
from granconv.fields import read_fields

from tests.helpers.cli import assert_one_line_error, run_cli
from tests.helpers.synthetic_fields import continuum_grid, roll_run_dir, small_case, write_fields, write_roll_bed


def _with_temperature(path, case, grid, T, err, stage, input_hash):
    """Rewrite a roll bed with a cycle-mean and phase T_g (and its standard error)."""
    src = read_fields(path, "source")
    cm = {k: src.groups["cycle_mean"][k] for k in ("rho", "jx", "jz")}
    ph = {k: src.groups["phase"][k] for k in ("rho", "jx", "jz")}
    nph = ph["rho"].shape[0]
    cm["T_g"] = T
    ph["T_g"] = np.broadcast_to(T, (nph,) + T.shape).copy()
    stderr = {"T_g": np.full(T.shape, err), "rho": np.full(T.shape, 1e-3), "jx": np.full(T.shape, 1e-3),
              "jz": np.full(T.shape, 1e-3)}
    write_fields(path, grid, cm, stderr=stderr, phase=ph, phases=src.groups["phase"]["phase"], case=case,
                 stage=stage, input_hash=input_hash)


@pytest.fixture
def run_dir(tmp_path):
    case = small_case()
    d = roll_run_dir(tmp_path / "c", case, solutions=(("A", 2, 2),))
    g = continuum_grid(case)
    X, Z = np.meshgrid(g.x, g.z)
    T_dem = 0.2 + 0.1 * Z / g.height
    _with_temperature(d / "fields.h5", case, g, T_dem, 0.01, "cg", "cg-T")
    write_roll_bed(d / "solution_C.h5", case, g, stage="solve", seed=4, n_rolls=2)
    _with_temperature(d / "solution_C.h5", case, g, T_dem + 0.05, 0.0, "solve", "solve-C")
    return d


def test_models_come_from_the_run_directory_and_T_is_compared(run_dir):
    res = compare_run(run_dir, quiet=True)
    assert res["models"] == ["A", "C"]
    fc, fa = res["field_errors"]["C"], res["field_errors"]["A"]
    # C's T_g is 0.05 above the DEM's everywhere, the DEM's error bar is 0.01: z = 5 in every cell
    assert abs(fc["cycle_mean"]["T_g"]["z_rms"] - 5.0) < 1e-6 and fc["cycle_mean"]["T_g"]["frac_within_2sigma"] == 0
    assert fc["phase"]["T_g"]["z_rms"] is not None and "T_g" not in fa["cycle_mean"]
    assert res["matches"]["C"]["parameters"]["needs_fit"] is False and res["matches"]["A"]["parameters"]["needs_fit"]
    table = verdict_table(res)
    line_c = next(ln for ln in table.splitlines() if ln.startswith("C "))
    assert "fits do not apply" in line_c and "fits do not apply" not in table.splitlines()[2]


def test_no_solution_at_all_is_one_line(run_dir):
    for p in run_dir.glob("solution_*.h5"):
        p.unlink()
    assert_one_line_error(run_cli("compare", run_dir), "solution_", "granconv solve")


def test_report_has_the_third_column_and_the_temperature_row(run_dir, tmp_path):
    from compare.report.stage import run_report
    compare_run(run_dir, quiet=True)
    out = tmp_path / "rep"
    run_report([run_dir], out)
    html = (out / "index.html").read_text()
    assert "model C" in html and "fits do not apply" in html and "T<sub>g</sub>" in html
    summary = (out / "summary.txt").read_text()
    assert "model A:" in summary and "model C:" in summary


def test_case_figure_gets_a_temperature_row_only_with_a_temperature_model(run_dir):
    from compare.comparison.rolls import find_rolls
    from compare.report.plots import fig_case_fields
    from granconv.fields import stream_function
    src = {n: read_fields(run_dir / f, n) for n, f in (("dem", "fields.h5"), ("A", "solution_A.h5"),
                                                      ("C", "solution_C.h5"))}
    rolls = {}
    for n, fs in src.items():
        rolls[n] = find_rolls(fs).to_dict()
        rolls[n]["_psi"] = stream_function(fs.get("cycle_mean", "jx"), fs.get("cycle_mean", "jz"), fs.grid)[0]
    images = lambda fig: sum(1 for a in fig.axes if a.images)  # noqa: E731
    with_c = fig_case_fields("t", src, rolls, 0.01)
    assert images(with_c) == 3 + 3 + 2  # ρ and ψ for all three, T_g for the DEM and C (A: a note)
    without_c = fig_case_fields("t", {k: src[k] for k in ("dem", "A")}, rolls, 0.01)
    assert images(without_c) == 2 + 2
