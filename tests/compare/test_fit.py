"""Fits of T, R (model A) and c0², μ, τ (model B): twin experiments and the CLI.

Twins: fields made by a forward model with known coefficients are fitted back.
  * matched stand-in (tests/helpers/standin_model.py, same central differences as the fit): the
    equation-based fit must be exact up to time-sampling, 1e-3;
  * the real solver (continuum.api.solve_case, finite-volume MUSCL/Rusanov, bin-averaged
    phases): forward within 1 %; equation-based within 5 % (model A) and 6 % (model B) — the
    measured gap (0.4 % T, 2 % R; 4 % c0², 0.3 % μ, 3 % τ on 10×10 cells, 16 phase bins) comes from
    evaluating the terms with central differences on bin-averaged fields, not the solver's
    scheme; the covariance/bootstrap errors do not contain this bias (see docs/compare.md).
"""
import json

import numpy as np
import pytest

from compare.fit.equation import fit_equation
from granconv.fields import Grid, read_fields

from tests.helpers.cli import assert_one_line_error, run_cli
from tests.helpers.synthetic_fields import small_case, twin_case, write_case_toml, write_fields
from tests.helpers.standin_model import standin_model_a



def _standin_file(path, T, R, gamma=1.2, noise=0.0, seed=0):
    case = twin_case(gamma=gamma)
    grid = Grid(4.0, 4.0, 10, 10)
    ph, s = standin_model_a(T, R, gamma, grid, periods=4, sub=16)
    err = None
    if noise:
        rng = np.random.default_rng(seed)
        s = {k: (v + noise * rng.standard_normal(v.shape) if k != "rho" else v) for k, v in s.items()}
        err = {"vx": np.full(s["vx"].shape, noise), "vz": np.full(s["vz"].shape, noise)}
    cm = {"rho": s["rho"].mean(0), "jx": (s["rho"] * s["vx"]).mean(0), "jz": (s["rho"] * s["vz"]).mean(0)}
    write_fields(path, grid, cm, phase=s, phase_err=err, phases=ph, case=case)
    return read_fields(path), case


def test_equation_fit_exact_on_matched_discretisation(tmp_path):
    fs, case = _standin_file(tmp_path / "f.h5", T=8.0, R=1.5)
    r = fit_equation(fs, case, "A", ("T", "R"), n_boot=50)
    assert r.converged, r.message
    assert r.values["T"] == pytest.approx(8.0, rel=1e-3)
    assert r.values["R"] == pytest.approx(1.5, rel=1e-3)
    assert r.wall_time_s > 0 and r.n_data > 1000  # its cost is measured by make bench, never asserted here


def test_equation_fit_error_bars_cover_noise(tmp_path):
    fs, case = _standin_file(tmp_path / "f.h5", T=8.0, R=1.5, noise=2e-3, seed=4)
    r = fit_equation(fs, case, "A", ("T", "R"), n_boot=100)
    assert r.extra["weighting"].startswith("1/sigma")
    for n, true in (("T", 8.0), ("R", 1.5)):
        se = max(r.stderr[n], r.stderr_bootstrap[n])
        assert 0 < se < 0.2 * true
        assert abs(r.values[n] - true) < 4 * se, (n, r.values[n], se)


def test_equation_fit_flags_undetermined_parameters(tmp_path):
    """A bed at rest (Γ = 0, v = 0, hydrostatic ρ): the viscous term vanishes, R is not determined."""
    case = twin_case(gamma=0.0)
    grid = Grid(4.0, 4.0, 10, 10)
    ph = (np.arange(8) + 0.5) * 2 * np.pi / 8
    rho = np.broadcast_to(0.3 * np.exp(-grid.z / 8.0)[None, :, None], (8, 10, 10)).copy()
    zero = np.zeros_like(rho)
    write_fields(tmp_path / "f.h5", grid, {"rho": rho[0], "jx": zero[0], "jz": zero[0]},
                 phase={"rho": rho, "vx": zero, "vz": zero}, phases=ph, case=case)
    r = fit_equation(read_fields(tmp_path / "f.h5"), case, "A", ("T", "R"), n_boot=20)
    assert not r.converged and "R not determined: its term (viscous) vanishes" in r.message
    assert r.values["T"] == pytest.approx(8.0, rel=0.01)  # the pressure balance still gives T


@pytest.fixture(scope="module")
def twin_a(tmp_path_factory):
    from continuum.api import solve_case
    d = tmp_path_factory.mktemp("twinA")
    case = twin_case()
    sol = solve_case(case, "A")
    sol.write(d / "fields.h5", "twin-A", case)
    write_case_toml(d / "case.toml", case)
    return d, case


def test_twin_model_a_real_solver(twin_a):
    from compare.fit.forward import default_forward, fit_forward
    d, case = twin_a
    fs = read_fields(d / "fields.h5")
    prior = twin_case(continuum={"T": 7.0, "R": 1.6})  # start away from the truth
    eq = fit_equation(fs, prior, "A", ("T", "R"), n_boot=50)
    assert abs(eq.values["T"] / 10.0 - 1) < 0.05 and abs(eq.values["R"] / 1.0 - 1) < 0.05, eq.values
    fw = fit_forward(fs, prior, "A", ("T", "R"), eq.values, forward=default_forward("A"), n_boot=50)
    assert fw.converged, fw.message
    assert abs(fw.values["T"] / 10.0 - 1) < 0.01 and abs(fw.values["R"] / 1.0 - 1) < 0.01, fw.values
    assert fw.wall_time_s > 0  # recorded; its cost against the equation fit is make bench's, not a timed assertion
    assert fw.extra["solver_calls"] >= 3  # the forward fit pays solver runs
    assert fw.extra["jacobian_check_calls"] == 2  # the end-point check: one longer step per parameter
    assert max(fw.extra["jacobian_disagreement"].values()) < 0.3, fw.extra["jacobian_disagreement"]


def test_jacobian_check_flags_noise_and_passes_a_smooth_residual():
    """The stop of a search is trusted only if the Jacobian survives a 10x longer step: a smooth
    residual passes; the same residual with noise of 1e-3 (10x the fit's step) fails."""
    from compare.fit.forward import CHECK_STEP, DIFF_STEP, _jacobian_problem, jacobian_disagreement
    A = np.array([[1.0, 0.5], [0.2, 2.0], [-0.7, 0.3]])

    def smooth(x):
        return A @ x + 0.1 * np.sin(x).sum()

    def noisy(x):
        return smooth(x) + 1e-3 * np.sin(1e6 * np.asarray(x) @ [1.0, 1.7]) * np.array([1.0, -1.0, 0.5])

    x = np.array([0.3, -0.2])
    for resid, ok in ((smooth, True), (noisy, False)):
        r = resid(x)
        J = np.column_stack([(resid(x + DIFF_STEP * max(1, abs(x[i])) * np.eye(2)[i]) - r) / (DIFF_STEP * max(1, abs(x[i])))
                             for i in range(2)])
        d = jacobian_disagreement(resid, x, r, J, hi=np.array([np.inf, x[1] + 0.5 * CHECK_STEP]))
        assert (d.max() < 0.01) if ok else (d.max() > 0.5), d
        msgs = _jacobian_problem(["T", "R"], d)
        assert (msgs == []) if ok else ("unresolved Jacobian" in msgs[0] and "not a verified minimum" in msgs[0])


@pytest.mark.parametrize("slow", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["equation", "forward"])
def test_twin_model_b_real_solver(tmp_path, slow):
    """Model B twin: equation-based by default; the forward fit (≈ 40 solves) under `make validate`."""
    from continuum.api import solve_case
    from compare.fit.forward import default_forward, fit_forward
    case = twin_case()
    solve_case(case, "B").write(tmp_path / "f.h5", "twin-B", case)
    fs = read_fields(tmp_path / "f.h5")
    prior = twin_case(model_b={"c0_sq": 7.0, "mu": 1.5, "tau": 2.0})
    free = ("c0_sq", "mu", "tau")
    eq = fit_equation(fs, prior, "B", free, n_boot=50)
    for n, true in (("c0_sq", 10.0), ("mu", 1.0), ("tau", 1.0)):
        assert abs(eq.values[n] / true - 1) < 0.06, (n, eq.values)
    if not slow:
        return
    fw = fit_forward(fs, prior, "B", free, eq.values, forward=default_forward("B"), n_boot=50)
    assert fw.converged, fw.message
    for n, true in (("c0_sq", 10.0), ("mu", 1.0), ("tau", 1.0)):
        assert abs(fw.values[n] / true - 1) < 0.01, (n, fw.values)


def test_fit_cli_equation_skip_and_set_aside(twin_a, tmp_path):
    d, case = twin_a
    cpath = tmp_path / "case.toml"
    write_case_toml(cpath, twin_case(continuum={"T": 7.0, "R": 1.6}))  # other solver settings: allowed
    out = tmp_path / "fit_A.json"
    p = run_cli("fit", "A", d / "fields.h5", "--case", cpath, "--out", out, "--method", "equation", "--boot", "20")
    assert p.returncode == 0, p.stderr
    j = json.loads(out.read_text())
    assert j["best_method"] == "equation" and j["converged"]
    assert abs(j["best"]["T"]["value"] / 10 - 1) < 0.05 and j["best"]["T"]["stderr"] > 0
    assert j["methods"]["equation"]["wall_time_s"] > 0
    assert "continuum.T: 7.0 vs 10.0" in j["case_setting_differences"]
    p2 = run_cli("fit", "A", d / "fields.h5", "--case", cpath, "--out", out, "--method", "equation", "--boot", "20")
    assert "up to date" in p2.stderr
    p3 = run_cli("fit", "A", d / "fields.h5", "--case", cpath, "--out", out, "--method", "equation", "--boot", "10")
    assert p3.returncode == 0 and list(tmp_path.glob("fit_A.superseded-*.json"))


def test_fit_cli_nonconverged_is_flagged(twin_a, tmp_path):
    d, case = twin_a
    out = tmp_path / "fit.json"
    p = run_cli("fit", "A", d / "fields.h5", "--case", d / "case.toml", "--out", out, "--method", "forward",
                "--max-solves", "1", "--boot", "10")
    assert p.returncode == 0, p.stderr
    warn = [ln for ln in p.stderr.splitlines() if "did not converge" in ln]
    assert len(warn) == 1 and "forward" in warn[0]
    j = json.loads(out.read_text())
    assert j["converged"] is False and j["not_converged"] == ["forward"]
    assert j["best"]["T"]["value"] > 0  # the best estimate is kept


def test_fit_cli_bad_input(twin_a, tmp_path):
    d, case = twin_a
    out = tmp_path / "fit.json"
    out.write_text('{"keep": 1}')
    other = tmp_path / "other.toml"
    write_case_toml(other, twin_case(gamma=2.0))
    assert_one_line_error(run_cli("fit", "A", d / "fields.h5", "--case", other, "--out", out),
                          "different case", "drive.gamma")
    assert_one_line_error(run_cli("fit", "A", tmp_path / "nope.h5", "--case", d / "case.toml", "--out", out),
                          "file not found")
    assert_one_line_error(run_cli("fit", "A", d / "fields.h5", "--case", d / "case.toml", "--out", out,
                                  "--free", "T,tau"), "--free", "tau")
    nophase = tmp_path / "nophase.h5"
    g = Grid(case["derived"]["continuum_width"], case["derived"]["continuum_height"], 10, 10)
    z = np.zeros((10, 10))
    write_fields(nophase, g, {"rho": z + 0.3, "jx": z, "jz": z}, case=case)
    fresh = tmp_path / "fresh.json"
    assert_one_line_error(run_cli("fit", "B", nophase, "--case", d / "case.toml", "--out", fresh), "phase")
    assert not fresh.exists()
    # an unrelated file at --out is never set aside or replaced
    assert_one_line_error(run_cli("fit", "A", d / "fields.h5", "--case", d / "case.toml", "--out", out),
                          "not a granconv fit artifact")
    assert out.read_text() == '{"keep": 1}' and not list(tmp_path.glob("fit.superseded-*"))  # nothing overwritten


@pytest.mark.slow
@pytest.mark.parametrize("model,truth,noise", [
    ("A", {"T": 10.0, "R": 1.0}, 0.0),
    ("A", {"T": 10.0, "R": 1.0}, 0.02),
    ("B", {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0}, 0.0),
])
def test_twin_20x20(tmp_path, model, truth, noise):
    """Bigger twins (20 × 20 cells), noise-free and with 2 % DEM-like noise (σ recorded as *_stderr)."""
    from compare.fit.twin import bench_case, twin_file
    from compare.fit.forward import default_forward, fit_forward
    case = bench_case(model, 20, truth)
    fs = twin_file(tmp_path / "f.h5", case, model, noise)
    start = {k: v * (0.7 if i % 2 == 0 else 1.5) for i, (k, v) in enumerate(truth.items())}
    prior = bench_case(model, 20, start)
    eq = fit_equation(fs, prior, model, tuple(truth))
    if noise == 0:
        for n, t in truth.items():
            assert abs(eq.values[n] / t - 1) < 0.05, (n, eq.values)
    fw = fit_forward(fs, prior, model, tuple(truth), eq.values if eq.converged else start,
                     forward=default_forward(model), fallback=start)
    assert fw.converged, fw.message
    for n, t in truth.items():
        assert abs(fw.values[n] / t - 1) < 0.01, (n, fw.values)
        if noise:
            assert abs(fw.values[n] - t) < 4 * max(fw.stderr[n], fw.stderr_bootstrap[n]), (n, fw.values, fw.stderr)
