"""A model added as ONE new file, with no edit anywhere else, runs through every stage.

Model P (a plug-in) is model A with a density-dependent temperature T(ρ) = T0(1 + aρ). The test writes its
declaration into a temporary directory, makes it discoverable with GRANCONV_MODEL_PATH, and runs
`granconv solve C`, `granconv fit P` (equation-based and forward, on a twin made by the solver),
`granconv compare --models C` and `granconv report`, all as subprocesses of the real CLI.
"""
import json
import shutil

import h5py

import pytest

from tests.helpers.cli import assert_one_line_error, run_cli

MODEL_C = '''"""Model P: model A with a density-dependent temperature, P = T0 (1 + a ρ) ρ / (1 − b ρ)."""
import math

import numpy as np

from continuum.models.base import law
from granconv.schema import parameter

NAME = "P"
SECTION = "model_p"
TITLE = "model P: model A with T(rho) = T0 (1 + a rho)"
PARAMETERS = {
    "T0": parameter(10.0, 0.0, 1e6, lo_open=True, units="(g/omega)^2", doc="temperature at low density",
                    fitted=True, role="pressure"),
    "a": parameter(0.0, 0.0, 100.0, units="1", doc="slope of T(rho) = T0 (1 + a rho)"),
    "R": parameter(10.0, 0.0, 1e9, lo_open=True, units="1", doc="Reynolds number", fitted=True,
                   role="inverse_viscosity"),
    "chi": parameter(0.0, 0.0, 100.0, units="1", doc="bulk-viscosity factor", role="bulk_ratio"),
    "b": parameter(0.0, 0.0, 100.0, units="1", doc="excluded volume"),
}


@law
def eos(rho, params):
    """P = T0 (1 + a rho) rho / (1 - b rho), c2 = dP/drho (params = [T0, a, b])."""
    t0, a, b = params[0], params[1], params[2]
    q = 1.0 / (1.0 - b * rho)
    return t0 * (1.0 + a * rho) * rho * q, t0 * (1.0 + 2.0 * a * rho - a * b * rho * rho) * q * q


def eos_parameters(values):
    return np.array([values["T0"], values["a"], values["b"]], dtype=np.float64)


def viscosity(values):
    return 1.0 / values["R"], values["chi"]


def body_force(t, gamma):
    return 0.0, gamma * math.sin(t) - 1.0


def rho_max(values):
    return 1.0 / values["b"] if values["b"] > 0 else math.inf
'''

U5 = 9.81 / (2 * 3.141592653589793 * 5.0) ** 2 * 1000  # one paper length unit at 5 Hz, in mm


def case_toml(T0: float, a: float, R: float, b: float = 0.0) -> str:
    """A 4 × 4 (paper units) box at 5 Hz on a 10 × 10 grid, 4 periods: resolves the Stokes layer at R = 1."""
    return f'''name = "modelp"
[drive]
gamma = 1.2
frequency_hz = 5.0
[box]
width_mm = {4 * U5!r}
height_mm = {4 * U5!r}
gap_mm = 1.2
[grains]
diameter_mm = 1.0
[fill]
layers = 10.0
[continuum]
R = 1.0
mean_density = 0.3
nx = 10
nz = 10
cycles = 4
average_cycles = 2
[model_p]
T0 = {T0!r}
a = {a!r}
R = {R!r}
b = {b!r}
'''


@pytest.fixture(scope="module")
def model_p_run(tmp_path_factory):
    """Model P declared in a temporary directory only; solved at the truth T0 = 10, a = 0.5, R = 1."""
    root = tmp_path_factory.mktemp("model_p")
    (root / "models").mkdir()
    (root / "models" / "model_p.py").write_text(MODEL_C)
    env = {"GRANCONV_MODEL_PATH": str(root / "models")}
    d = root / "run"
    d.mkdir()
    (d / "case.toml").write_text(case_toml(10.0, 0.5, 1.0))
    p = run_cli("solve", "P", d / "case.toml", "--out", d, env=env)
    assert p.returncode == 0, p.stderr
    shutil.copy(d / "solution_P.h5", d / "fields.h5")  # the twin: the solver's own fields as data,
    with h5py.File(d / "fields.h5", "r+") as f:           # stamped as data (compare refuses a solution
        f.attrs["stage"] = "cg"                           # given as fields)
    (root / "prior.toml").write_text(case_toml(7.0, 0.5, 1.6))  # the fits start away from the truth
    return root, d, env


def test_model_p_is_unknown_without_its_file(model_p_run):
    root, d, _ = model_p_run
    assert_one_line_error(run_cli("solve", "P", d / "case.toml", "--out", root / "x"), "invalid choice: 'P'")


def test_model_p_case_section_is_validated_from_its_declaration(model_p_run, tmp_path):
    root, _, env = model_p_run
    (tmp_path / "bad.toml").write_text(case_toml(10.0, -0.5, 1.0))
    assert_one_line_error(run_cli("solve", "P", tmp_path / "bad.toml", "--out", tmp_path, env=env),
                          "model_p.a", "[0, 100]")


@pytest.fixture(scope="module")
def model_p_fit(model_p_run):
    """`granconv fit P --method both` on the twin, from the prior case."""
    root, d, env = model_p_run
    p = run_cli("fit", "P", d / "fields.h5", "--case", root / "prior.toml", "--out", d / "fit_P.json",
                "--method", "both", "--max-solves", "12", "--boot", "20", env=env)
    assert p.returncode == 0, p.stderr
    return json.loads((d / "fit_P.json").read_text())


def test_model_p_fitted_by_both_methods(model_p_run, model_p_fit):
    root, d, env = model_p_run
    fit = model_p_fit
    eq, fw = fit["methods"]["equation"]["params"], fit["methods"]["forward"]["params"]
    assert abs(eq["T0"]["value"] / 10.0 - 1) < 0.05 and abs(eq["R"]["value"] - 1) < 0.05, eq
    assert fit["methods"]["forward"]["converged"], fit["methods"]["forward"]["message"]
    assert abs(fw["T0"]["value"] / 10.0 - 1) < 0.01 and abs(fw["R"]["value"] - 1) < 0.01, fw
    # the profiled (non-linear) parameter a, from the equation fit
    p = run_cli("fit", "P", d / "fields.h5", "--case", root / "prior.toml", "--out", root / "fit_a.json",
                "--method", "equation", "--free", "T0,R,a", "--boot", "20", env=env)
    assert p.returncode == 0, p.stderr
    eq_a = json.loads((root / "fit_a.json").read_text())["methods"]["equation"]["params"]
    assert abs(eq_a["a"]["value"] / 0.5 - 1) < 0.2, eq_a


def test_model_p_compared_and_reported(model_p_run, model_p_fit):
    root, d, env = model_p_run
    p = run_cli("compare", d, "--models", "P", env=env)
    assert p.returncode == 0, p.stderr
    cmp = json.loads((d / "compare.json").read_text())
    assert cmp["models"] == ["P"] and "P" in cmp["fits"]
    # the twin is the solution itself: the same rolls, but solved at the case values of a model with
    # parameters to fit, so not judged
    assert cmp["rolls"]["P"]["count"] == cmp["rolls"]["dem"]["count"] > 0
    assert cmp["matches"]["P"]["verdict"] == "not fitted", cmp["matches"]["P"]
    p = run_cli("report", d, "--out", root / "report", env=env)
    assert p.returncode == 0, p.stderr
    html = (root / "report" / "index.html").read_text()
    assert '<th colspan="3">model P</th>' in html and "modelp" in html and "T0 = " in html
