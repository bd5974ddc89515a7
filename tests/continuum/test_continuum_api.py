"""continuum API and CLI: the solution file layout, skip-if-up-to-date, bad input."""
import math

import h5py
import numpy as np
import pytest

from tests.helpers.cli import EXAMPLES, assert_one_line_error, run_cli
from granconv.case import load_case
from granconv.errors import InputError
from granconv.fields import read_fields

from continuum.api import apply_overrides, circulation, solve_case

REF = EXAMPLES / "paper_reference.toml"


@pytest.fixture(scope="module")
def case():
    return load_case(REF)


def test_solve_case_shapes_and_stats(case):
    sol = solve_case(case, "A", nx=24, nz=24, cycles=1, average_cycles=1, overrides={"continuum.phase_bins": 4})
    for v in ("rho", "jx", "jz", "vx", "vz", "psi", "vorticity"):
        assert sol.cycle_mean[v].shape == (24, 24)
    assert sol.phase["rho"].shape == (4, 24, 24) and sol.phase["phase"].shape == (4,)
    assert sol.snapshots["rho"].shape == (4, 24, 24)
    assert np.allclose(np.mod(sol.snapshots["time"], 2 * np.pi)[:-1], np.arange(1, 4) * np.pi / 2)
    s = sol.stats
    assert s["steps"] > 0 and s["wall_s"] > 0 and s["cell_updates"] == s["steps"] * 24 * 24
    assert s["mass_drift_max"] < 1e-12
    assert not sol.horizontally_uniform  # no-slip side walls shear the sloshing bed
    assert circulation(sol) == pytest.approx(np.max(np.abs(sol.cycle_mean["psi"])))
    # the cycle mean of rho holds the mean density
    assert sol.cycle_mean["rho"].mean() == pytest.approx(case["derived"]["mean_density"], rel=1e-12)


def test_phase_samples_are_the_states_at_the_dem_phases(case):
    """/phase_sample holds the state at ωt = 2πk/N, as a DEM run samples it; /phase the bin means."""
    sol = solve_case(case, "A", nx=24, nz=24, cycles=2, average_cycles=1,
                     overrides={"continuum.phase_bins": 4, "continuum.converge": "off"})
    ps, snaps = sol.phase_sample, sol.snapshots
    assert np.allclose(ps["phase"], np.arange(4) * np.pi / 2) and ps["rho"].shape == (4, 24, 24)
    # the snapshots are the states at the last period's bin edges: the same states, bit for bit
    for t, rho in zip(snaps["time"], snaps["rho"]):
        k = int(round(np.mod(t, 2 * np.pi) / (np.pi / 2))) % 4
        assert np.array_equal(ps["rho"][k], rho)
    # a bin mean lies between its two edge samples' neighbourhood: not equal to either (the flow moves)
    assert not np.allclose(ps["rho"][1], sol.phase["rho"][0])


def test_overrides_revalidated(case):
    c2 = apply_overrides(case, {"continuum.T": 12.0, "drive.gamma": 1.3})
    assert c2["continuum"]["T"] == 12.0 and c2["drive"]["gamma"] == 1.3
    with pytest.raises(InputError, match="continuum.T"):
        apply_overrides(case, {"continuum.T": -1.0})
    with pytest.raises(InputError, match="unknown key"):
        apply_overrides(case, {"continuum.TT": 1.0})


def test_model_bad_input(case):
    with pytest.raises(InputError, match="continuum.nx = 8 is too coarse"):
        solve_case(case, "A", nx=8, nz=32, cycles=1)
    with pytest.raises(InputError, match="model 'Q' is unknown"):
        solve_case(case, "Q", cycles=1)
    with pytest.raises(InputError, match="continuum.b"):  # b·ρ(bottom) ≥ 1 in the hydrostatic start
        solve_case(case, "A", nx=24, nz=24, cycles=1, overrides={"continuum.b": 2.8})


def test_cli_writes_shared_layout_and_skips(tmp_path):
    args = ["solve", "A", REF, "--out", tmp_path, "--nx", "24", "--nz", "24", "--cycles", "1", "--quiet"]
    p = run_cli(*args)
    assert p.returncode == 0, p.stderr
    out = tmp_path / "solution_A.h5"
    fs = read_fields(out)
    assert fs.grid.nx == 24 and fs.has("cycle_mean", "psi") and fs.has("phase", "rho")
    with h5py.File(out) as f:
        assert f.attrs["stage"] == "solve" and f.attrs["model"] == "A"
        assert f["cycle_mean/rho"].attrs["paper_units"] == "solid volume fraction"
        assert f["snapshots/rho"].ndim == 3
    p2 = run_cli(*args)
    assert p2.returncode == 0 and "up to date" in p2.stderr


@pytest.mark.parametrize("extra,frag", [
    (["--nx", "8"], "continuum.nx = 8"),
    (["--nx", "0"], "--nx"),
])
def test_cli_bad_input_one_line(tmp_path, extra, frag):
    assert_one_line_error(run_cli("solve", "A", REF, "--out", tmp_path, "--cycles", "1", *extra), frag)


def test_cli_bad_case_value(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(REF.read_text().replace("T = 10.0", "T = -1.0"))
    assert_one_line_error(run_cli("solve", "A", bad, "--out", tmp_path), "continuum.T")


def test_box_overrides_give_paper_unit_box(case):
    from continuum.api import box_overrides
    c2 = apply_overrides(case, box_overrides(case, width=15.0, height=8.0))
    assert c2["derived"]["continuum_width"] == pytest.approx(15.0, rel=1e-12)
    assert c2["derived"]["continuum_height"] == pytest.approx(8.0, rel=1e-12)


def test_solve_takes_parameters_from_a_fit(tmp_path):
    """`granconv solve --fit FIT.json` runs at the fitted values; an unusable fit (unphysical values,
    not converged, too little variance explained) falls back to the case values with a warning."""
    import json

    import h5py

    from tests.helpers.cli import assert_one_line_error, run_cli, run_cli_here

    case_file = tmp_path / "c.toml"
    case_file.write_text("name = 'fitted'\n[box]\nwidth_mm = 4.0\nheight_mm = 4.0\ngap_mm = 1.2\n"
                         "[grains]\ndiameter_mm = 1.0\n[fill]\nn_grains = 10\n[drive]\ngamma = 1.2\nfrequency_hz = 5\n"
                         "[continuum]\nnx = 8\nnz = 8\ncycles = 1\naverage_cycles = 1\n")
    fit = tmp_path / "fit_A.json"

    def solve(out, rec, *extra):
        fit.write_text(json.dumps({"model": "A", **rec}))
        proc = run_cli_here("solve", "A", case_file, "--out", out, "--fit", fit, "--quiet", *extra)
        assert proc.returncode == 0, proc.stderr
        with h5py.File(out / "solution_A.h5") as f:
            return proc, json.loads(f.attrs["case_json"])["continuum"], dict(f.attrs)

    good = {"T": {"value": 7.5, "stderr": 0.1}, "R": {"value": 2.0, "stderr": 0.2}}
    proc, cont, attrs = solve(tmp_path, {"best": good})
    assert (cont["T"], cont["R"]) == (7.5, 2.0) and attrs["parameter_source"] == "fit"
    assert "warning" not in proc.stderr
    # auto grid: one cell per Stokes layer sqrt(2/R) = 1 g/w^2 at R = 2, at least 3 cells
    _, _, attrs = solve(tmp_path / "g", {"best": good}, "--grid", "auto")
    params = json.loads(attrs["params_json"])
    W, H = params["width"], params["height"]
    assert (params["nx"], params["nz"]) == (max(3, math.ceil(W)), max(3, math.ceil(H)))
    for rec, why in (({"best": {"T": {"value": -0.5}, "R": {"value": 2.0}}}, "continuum.T"),
                     ({"best": good, "converged": False, "message": "outer minimisation did not converge"},
                      "outer minimisation"),
                     ({"best": good, "converged": True, "best_method": "equation",
                       "methods": {"equation": {"misfit": 0.99, "converged": True,
                                                "misfit_definition": "relative weighted residual of ..."}}},
                      "variance")):
        out = tmp_path / f"bad{len(why)}"
        proc, cont, attrs = solve(out, rec)
        assert (cont["T"], cont["R"]) == (10.0, 10.0), why  # the case values
        assert "warning" in proc.stderr and why in proc.stderr and "case values" in proc.stderr
        assert attrs["parameter_source"] == "case (fit unusable)" and why in attrs["fit_problems"]
    fit.write_text("{}")
    assert_one_line_error(run_cli("solve", "A", case_file, "--out", tmp_path / "b", "--fit", fit), "--fit", "best")
