"""Judge only what is converged: rolls from a solution's own error bars, both error bars in the
comparison, and no verdict for a solution that met neither convergence criterion."""
import h5py
import numpy as np

from compare.comparison.stage import compare_run
from compare.comparison.field_errors import field_errors
from compare.comparison.rolls import find_rolls
from granconv.fields import Grid, read_fields, stream_function

from tests.helpers.synthetic_fields import (continuum_grid, roll_pair, roll_run_dir, small_case, write_fields,
                                           write_roll_bed)


def _set_attrs(path, **attrs):
    with h5py.File(path, "a") as f:
        for k, v in attrs.items():
            f.attrs[k] = v


def test_a_weak_roll_counts_by_its_standard_error_not_a_fraction_of_max(tmp_path):
    grid = Grid(10.0, 8.0, 40, 32)
    _, jx, jz = roll_pair(grid, amp=1.0)
    weak = grid.x[None, :] > 0.5 * grid.width   # the cw roll at 1 % of the ccw one
    cm = {"rho": np.full(jx.shape, 0.5), "jx": np.where(weak, 0.01 * jx, jx), "jz": np.where(weak, 0.01 * jz, jz)}
    write_fields(tmp_path / "noerr.h5", grid, cm, stage="solve")
    write_fields(tmp_path / "err.h5", grid, {**cm, "psi": stream_function(cm["jx"], cm["jz"], grid)[0]},
                 stderr={"psi": np.full(jx.shape, 1e-5)}, stage="solve")
    no_err = find_rolls(read_fields(tmp_path / "noerr.h5"))
    with_err = find_rolls(read_fields(tmp_path / "err.h5"))
    assert no_err.error_source == "none" and with_err.error_source == "psi_stderr"
    assert np.allclose(with_err.psi_err, 1e-5)
    # the relative floor (fields without error bars only) drops the 1 % roll; its error bar keeps it
    assert no_err.count == 1 and "below 0.02 max|psi|" in no_err.pair["why"]
    assert with_err.count == 2 and with_err.pair["status"] == "both"


def test_the_partner_of_a_visible_pair_is_reported_or_explained(tmp_path):
    grid = Grid(10.0, 8.0, 40, 32)
    psi, jx, jz = roll_pair(grid, amp=0.02)
    weak = grid.x[None, :] > 0.5 * grid.width   # the cw roll on the right at a fifth of the strength
    jx, jz = np.where(weak, 0.2 * jx, jx), np.where(weak, 0.2 * jz, jz)
    err = {"psi": np.full(jx.shape, 2e-3)}
    cm = {"rho": np.full(jx.shape, 0.5), "jx": jx, "jz": jz, "psi": stream_function(jx, jz, grid)[0]}
    write_fields(tmp_path / "f.h5", grid, cm, stderr=err, stage="solve")
    res = find_rolls(read_fields(tmp_path / "f.h5"))
    assert [r.sense for r in res.rolls] == ["ccw"]
    assert res.pair["status"] == "one"
    assert "cw candidate" in res.pair["why"] and "not significant" in res.pair["why"]
    assert any(r["sense"] == "cw" for r in res.to_dict()["rejected"])
    write_fields(tmp_path / "g.h5", grid, cm, stderr={"psi": np.full(jx.shape, 1e-4)}, stage="solve")
    assert find_rolls(read_fields(tmp_path / "g.h5")).pair["status"] == "both"


def test_compare_refuses_to_judge_a_solution_that_met_no_criterion(tmp_path):
    case = small_case()
    d = roll_run_dir(tmp_path / "case1", case, solutions=(("A", 2, 2), ("B", 3, 2)))  # both: the DEM's rolls ...
    _set_attrs(d / "solution_A.h5", convergence="periodic", converged=1, periods=12, convergence_residual=1e-8)
    _set_attrs(d / "solution_B.h5", convergence="none", converged=0, periods=400)   # ... but not converged
    res = compare_run(d, quiet=True)
    assert res["matches"]["A"]["verdict"] == "agrees"
    assert res["matches"]["B"]["verdict"] == "not converged"
    assert res["convergence"]["B"]["judged"] is False and "NOT CONVERGED" in res["convergence"]["B"]["flag"]
    assert res["best_model"] == "A"
    from compare.comparison.summary import verdict_table
    table = verdict_table(res)
    assert "NOT CONVERGED after 400 periods" in table and "[periodic, 12 periods]" in table


def test_field_errors_use_both_error_bars(tmp_path):
    case = small_case()
    g = continuum_grid(case)
    write_roll_bed(tmp_path / "fields.h5", case, g, err=1e-3, seed=1)
    write_roll_bed(tmp_path / "sol.h5", case, g, stage="solve", seed=2, err=1e-3)
    dem, sol = read_fields(tmp_path / "fields.h5"), read_fields(tmp_path / "sol.h5")
    joint = field_errors(dem, sol, 0.01)
    with h5py.File(tmp_path / "sol.h5", "a") as f:
        for k in ("rho", "jx", "jz"):
            del f[f"cycle_mean/{k}_stderr"]
    dem_only = field_errors(dem, read_fields(tmp_path / "sol.h5"), 0.01)
    assert joint["error_bars"].startswith("DEM and model") and dem_only["error_bars"].startswith("DEM only")
    # two independent noisy copies of one field: z ≈ √2 with the DEM's error alone, ≈ 1 with both
    assert abs(dem_only["cycle_mean"]["rho"]["z_rms"] - np.sqrt(2)) < 0.15
    assert abs(joint["cycle_mean"]["rho"]["z_rms"] - 1.0) < 0.1
