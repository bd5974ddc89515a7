"""The horizontally uniform bouncing state of model A (1D column of the 2D solver): grid convergence."""
import numpy as np
import pytest

from continuum.verification.bouncing_convergence import run

from tests.helpers.cli import EXAMPLES

REF = EXAMPLES / "paper_reference.toml"


def test_column_converges_coarse():
    """Fast version: the phase-resolved column state converges as the grid is refined."""
    res = run(REF, grids=(32, 64, 128, 256), cycles=1, phase_bins=8)
    e = res["L1_rho"]
    assert e[0] > e[1] > e[2], e
    assert res["mass_drift_max"] < 1e-12


@pytest.mark.slow
def test_column_converges_fine():
    """Through the viscous front width (nz ≥ 512 at R = 10) the convergence is second order."""
    res = run(REF, grids=(128, 256, 512, 1024, 2048), cycles=2, phase_bins=16)
    e = res["L1_rho"]
    assert all(a > b for a, b in zip(e[:-1], e[1:])), e
    assert res["order_rho"][-1] > 1.8, res["order_rho"]
    assert e[-1] < 0.01


@pytest.mark.slow
def test_column_agrees_with_independent_base_state():
    """Cross-check two independent discretisations of the periodic bouncing state.

    The 2D solver's 1D column (MUSCL/Rusanov FV, IMEX, run 12 periods from rest) against
    continuum.floquet.base_state.base_state (staggered centred scheme, RK4, Newton-polished periodic
    orbit). Measured: relative L1 difference 12 % at nz = 300, 0.8 % at nz = 1024.
    """
    from granconv.case import load_case
    from continuum.api import solve_case
    from continuum.floquet.base_state import Column, base_state

    case = load_case(REF)
    nz = 512
    m = Column.of("A", T=10.0, R=10.0, gamma=1.2, H=case["derived"]["continuum_height"],
               mean_density=case["derived"]["mean_density"])
    _, rho_b, _ = base_state(m, nz).sample(64)
    sol = solve_case(case, "A", nx=1, nz=nz, cycles=12, average_cycles=1, integrator="imex",
                     overrides={"continuum.x_boundary": "periodic", "continuum.phase_bins": 16})
    snaps = sol.snapshots["rho"][:, :, 0]  # phases 2π(j+1)/16 of the last period
    d = [np.mean(np.abs(snaps[j] - rho_b[(4 * (j + 1)) % 64])) / np.mean(rho_b[(4 * (j + 1)) % 64])
         for j in range(16)]
    assert max(d) < 0.05, d
