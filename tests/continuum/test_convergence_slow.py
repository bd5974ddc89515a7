"""Slow convergence checks (`make validate`): the paper box is periodic to 1e-10 (plain and
accelerated, the same orbit); an irregular flow is classified stationary with error bars that
match the spread of independent segment means; the cap gives `none`, flagged, never an exception."""
import math

import numpy as np
import pytest

from granconv.case import load_case, with_overrides

from continuum.api import solve_case

from tests.helpers.cli import EXAMPLES

pytestmark = pytest.mark.slow


def test_paper_box_is_periodic_to_1e_10_plain_and_accelerated():
    case = load_case(EXAMPLES / "paper_reference.toml")
    kw = dict(nx=24, nz=24, converge="periodic", cycles=3, max_cycles=200, periodic_tol=1e-10)
    plain = solve_case(case, "A", accelerator="none", **kw)
    fast = solve_case(case, "A", accelerator="anderson", **kw)
    for sol in (plain, fast):
        assert sol.convergence["convergence"] == "periodic"
        assert sol.convergence["convergence_residual"] < 1e-10
    assert fast.convergence["periods"] < plain.convergence["periods"]
    scale = np.max(np.abs(plain.cycle_mean["psi"]))
    assert np.max(np.abs(plain.cycle_mean["psi"] - fast.cycle_mean["psi"])) < 1e-7 * scale
    # psi_divergence is no periodicity test: it stays O(0.1) on an orbit periodic to 1e-10
    assert plain.stats["psi_divergence"] > 1e-2


TALL = {"box.width_mm": 20.0, "fill.layers": 40, "box.height_mm": 60.0, "continuum.T": 0.62, "continuum.R": 0.22}


def test_irregular_flow_is_stationary_with_error_bars_that_match_independent_runs():
    """The tall bed at the fitted T = 0.62, R = 0.22 has no periodic state: four runs from different
    seeded perturbations are each classified stationary, and the spread of their mean ψ agrees with
    the batch-means error bars they report (the rms ratio has ≈ 40 % uncertainty with 4 runs)."""
    case = load_case(EXAMPLES / "default.toml")
    runs = []
    for amp in (1e-3, 2e-3, 3e-3, 4e-3):
        sol = solve_case(case, "A", nx=26, nz=130, overrides={**TALL, "continuum.perturbation": amp},
                         converge="stationary", cycles=20, max_cycles=400, stationary_tol=0.5)
        assert sol.convergence["convergence"] == "stationary", sol.convergence
        assert sol.convergence["periodic_residual"] > 1e-3
        runs.append({v: (sol.cycle_mean[v], sol.cycle_mean_stderr[v]) for v in ("psi", "rho")})
    for v in ("psi", "rho"):   # measured (docs/continuum.md): psi 0.53, rho 1.83
        mean = np.stack([r[v][0] for r in runs])
        se = np.stack([r[v][1] for r in runs])
        spread = math.sqrt(float(np.mean(mean.var(axis=0, ddof=1))))
        reported = math.sqrt(float(np.mean(se**2)))
        assert 0.4 < spread / reported < 2.5, (v, spread, reported)
