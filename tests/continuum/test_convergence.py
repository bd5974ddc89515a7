"""Convergence criteria of a solve: periodic, stationary with error bars, or none at the cap."""
import math

import h5py
import numpy as np
import pytest

from tests.helpers.cli import EXAMPLES, run_cli
from granconv.case import load_case
from granconv.fields import Grid, read_fields

from continuum.api import solve_case
from continuum.fv.convergence import (BlockStore, ConvergenceJudge, Criteria, autocorrelation_time, geweke_z,
                                      mser_cut)

GRID = Grid(8.0, 6.0, 8, 6)


def ar1(n, phi, rng):
    x = np.zeros(n)
    e = rng.normal(size=n)
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    return x


def test_mser_cuts_a_decaying_transient():
    rng = np.random.default_rng(3)
    y = 5.0 * np.exp(-np.arange(300) / 15.0) + 0.1 * rng.normal(size=300)
    cut = mser_cut(y)
    assert 30 <= cut <= 120
    assert mser_cut(0.1 * rng.normal(size=300)) < 60


def test_autocorrelation_time_of_ar1():
    rng = np.random.default_rng(4)
    tau = autocorrelation_time(ar1(20000, 0.8, rng))
    assert tau == pytest.approx((1 + 0.8) / (1 - 0.8), rel=0.2)
    assert autocorrelation_time(rng.normal(size=2000)) == pytest.approx(1.0, abs=0.5)


def test_geweke_flags_a_trend_not_noise():
    rng = np.random.default_rng(5)
    noise = rng.normal(size=400)
    assert abs(geweke_z(noise, 1.0)) < 3
    assert abs(geweke_z(noise + np.linspace(0, 3, 400), 1.0)) > 3


def test_block_store_keeps_sums_within_budget():
    store = BlockStore(budget=4)
    for k in range(37):
        store.add(k, np.full(3, float(k)))
    full, pend = store.since(0)
    blocks = full + ([pend] if pend else [])
    assert len(store.blocks) <= 4
    assert sum(b[1] for b in blocks) == 37
    assert np.allclose(sum(b[2] for b in blocks), sum(range(37)))
    starts = [b[0] for b in blocks]
    assert starts == sorted(starts) and starts[0] == 0


def _feed(judge, states):
    """Hand a sequence of period-end states to a judge (cycle mean = end state)."""
    prev = states[0]
    for U in states[1:]:
        if judge.end_period(prev, U, U, np.repeat(U[None], 2, axis=0), 1.0):
            return True
        prev = U
    return False


def _base_state():
    x, z = np.meshgrid(GRID.x, GRID.z)
    U = np.zeros((3, GRID.nz, GRID.nx))
    U[0] = 0.5
    U[1] = 0.3 * np.sin(np.pi * x / GRID.width) * np.cos(np.pi * z / GRID.height)
    U[2] = -0.3 * np.cos(np.pi * x / GRID.width) * np.sin(np.pi * z / GRID.height) * GRID.height / GRID.width
    return U


def test_judge_periodic_on_a_contracting_map():
    U = _base_state()
    states = [U + 0.5 ** k * np.roll(U, 1, axis=2) * 0.1 for k in range(60)]
    judge = ConvergenceJudge(Criteria("auto", 5, 100, 1e-6, 0.1), GRID, 2)
    assert _feed(judge, states)
    v = judge.verdict()
    assert v.criterion == "periodic" and v.residual < 1e-6 and v.error_kind == "period_change"
    assert v.periods < 30


def test_judge_stationary_error_bars_match_the_noise():
    rng = np.random.default_rng(6)
    U = _base_state()
    amp = 0.05
    noise = [ar1(800, 0.5, rng) for _ in range(2)]
    states = [U * (1 + amp * noise[0][k]) + 0.0 for k in range(800)]
    judge = ConvergenceJudge(Criteria("auto", 20, 800, 1e-6, 0.01), GRID, 2)
    assert _feed(judge, states)
    v = judge.verdict()
    assert v.criterion == "stationary" and v.error_kind == "batch_means"
    n = v.window[1] - v.window[0]
    # the mean of ψ scales with (1 + amp ε̄); its true standard error is amp sqrt(τ/n) max|ψ|
    se_true = amp * math.sqrt(3.0 / n)
    flows = np.stack([judge.flow(b) for b in v.samples])
    se = np.max(flows.std(axis=0, ddof=1)) / math.sqrt(len(v.samples)) / np.max(np.abs(judge.flow(v.mean)))
    assert se == pytest.approx(se_true, rel=0.5)
    assert v.stationary_residual <= 0.01


def test_judge_cap_gives_none():
    rng = np.random.default_rng(7)
    U = _base_state()
    states = [U * (1 + 0.2 * rng.uniform(-1, 1)) for _ in range(40)]
    judge = ConvergenceJudge(Criteria("auto", 5, 39, 1e-6, 0.01), GRID, 2)
    assert not _feed(judge, states)
    v = judge.verdict()
    assert v.criterion == "none" and math.isnan(v.residual)


@pytest.fixture(scope="module")
def column_case():
    return load_case(EXAMPLES / "paper_reference.toml")


COLUMN = {"continuum.x_boundary": "periodic", "continuum.phase_bins": 4}


def test_solve_converges_to_periodic_and_writes_the_record(column_case, tmp_path):
    sol = solve_case(column_case, "A", nx=4, nz=24, overrides=COLUMN, converge="auto", cycles=3, max_cycles=200)
    cv = sol.convergence
    assert cv["convergence"] == "periodic" and cv["converged"]
    assert cv["convergence_residual"] < cv["periodic_tol"] == 1e-6
    assert 3 <= cv["periods"] < 200 and sol.params["cycles"] == cv["periods"]
    out = tmp_path / "solution_A.h5"
    sol.write(out, "h", column_case)
    fs = read_fields(out)
    assert fs.attrs["convergence"] == "periodic" and fs.attrs["converged"] == 1
    assert fs.attrs["error_bars"] == "period_change" and fs.attrs["periods"] == cv["periods"]
    assert fs.has("cycle_mean", "rho_stderr") and fs.has("cycle_mean", "psi_stderr")
    assert np.max(fs.get("cycle_mean", "rho_stderr")) < 1e-6 * np.max(fs.get("cycle_mean", "rho"))
    with h5py.File(out) as f:
        assert f["convergence/periodic_residual"].shape == (cv["periods"],)


def test_cap_yields_none_flagged_never_an_exception(column_case, tmp_path):
    sol = solve_case(column_case, "A", nx=4, nz=24, overrides=COLUMN, converge="auto", cycles=2, max_cycles=3)
    cv = sol.convergence
    assert cv["convergence"] == "none" and not sol.converged and cv["periods"] == 3
    assert math.isnan(cv["convergence_residual"]) and cv["periodic_residual"] > 1e-6
    out = tmp_path / "solution_A.h5"
    sol.write(out, "h", column_case)
    assert read_fields(out).attrs["convergence"] == "none"


def test_fixed_run_is_off_and_never_stationary(column_case):
    sol = solve_case(column_case, "A", nx=4, nz=24, overrides=COLUMN, cycles=3, average_cycles=2)
    cv = sol.convergence
    assert cv["converge_mode"] == "off" and cv["periods"] == 3 and cv["convergence"] in ("periodic", "none")
    assert cv["window_first"] == 1 and cv["error_bars"] == "cycle_means"


def test_cli_flags_and_the_printed_criterion(tmp_path):
    case = tmp_path / "c.toml"
    case.write_text((EXAMPLES / "paper_reference.toml").read_text()
                    .replace("[continuum]", "[continuum]\nx_boundary = \"periodic\"\nphase_bins = 4"))
    proc = run_cli("solve", "A", case, "--out", tmp_path, "--nx", 4, "--nz", 24, "--converge", "auto",
                   "--cycles", 2, "--max-cycles", 3, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "NOT CONVERGED after 3 periods" in proc.stderr
    assert read_fields(tmp_path / "solution_A.h5").attrs["max_cycles"] == 3
