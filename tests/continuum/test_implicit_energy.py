"""The implicit transport substep of an energy model (continuum.fv.implicit_energy) and the IMEX stepper on it."""
import numpy as np
import pytest

from granconv.fields import Grid

from continuum.fv.implicit_energy import ImplicitTransport
from continuum.fv.integrators import make_integrator
from continuum.fv.scheme import Scheme
from continuum.verification.energy_checks import elastic_relaxation, energy_budget, haff_law
from continuum.verification.mms_c import ManufacturedC, model_c, observed_orders, run_mms_c


def _state(periodic, nx=9, nz=7, seed=3):
    """A generic state: the manufactured fields at t = 0.7, perturbed cell by cell (no symmetry left)."""
    m = model_c()
    grid = Grid(2.0, 1.0, nx, nz)
    sch = Scheme(m, grid, periodic=periodic)
    U = ManufacturedC(m, grid).exact(0.7)
    rng = np.random.default_rng(seed)
    U[0] *= 1 + 0.3 * rng.random(U[0].shape)
    U[1:3] += 0.2 * rng.standard_normal(U[1:3].shape) * U[0]
    U[3] *= 1 + 0.3 * rng.random(U[0].shape)
    return sch, U


@pytest.mark.parametrize("periodic", [False, True])
def test_matrices_are_the_explicit_kernels_diffusive_part(periodic):
    sch, U = _state(periodic)
    full, inviscid = np.empty_like(U), np.empty_like(U)
    sch.rhs(U, 0.3, full, viscous=True)
    sch.rhs(U, 0.3, inviscid, viscous=False)
    diff = full - inviscid
    it = ImplicitTransport(sch)
    fc = it.face_coefficients(*it.coefficients(U))
    u, w = (U[1] / U[0]).ravel(), (U[2] / U[0]).ravel()
    T = (sch.averaged(U)[4] / U[0]).ravel()
    mom = it.momentum_matrix(fc) @ np.concatenate([u, w])
    *_, power = it.momentum_rhs(u, w, fc)
    heat = it.conduction_matrix(fc) @ T
    scale = np.abs(full).max()
    n = u.size
    assert np.abs(diff[1:3]).max() > 1e-3 * scale and np.abs(heat).max() > 1e-3 * scale  # transport matters here
    assert np.abs(mom[:n] - diff[1].ravel()).max() < 1e-12 * scale
    assert np.abs(mom[n:] - diff[2].ravel()).max() < 1e-12 * scale
    assert np.abs(power + heat - diff[3].ravel()).max() < 1e-12 * scale
    rhs_u, rhs_w, _ = it.momentum_rhs(u, w, fc)
    assert np.abs(np.concatenate([rhs_u, rhs_w]) - mom).max() < 1e-12 * scale
    # the diagonal term of the solve matrix is ρ, the rest is −γh times the operator
    rho = U[0].ravel()
    M = it.momentum_matrix(fc, -0.1, rho)
    assert np.abs(M @ np.concatenate([u, w]) - (np.concatenate([rho * u, rho * w]) - 0.1 * mom)).max() < 1e-12 * scale


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("stiffness, tol", [(1e2, 1e-14), (1e4, 1e-12)])
def test_stiff_substep_conserves_energy_and_mass(periodic, stiffness, tol):
    """Substeps of stiffness × the explicit diffusive limit: finite, T > 0, ρ untouched, the total energy
    to round-off (the round-off of fluxes h·F grows with h: 6e-16 at 1e2, 1.6e-13 at 1e4, measured)."""
    sch, U = _state(periodic)
    sch.scan(U)
    h = stiffness * 2.0 / sch.operator_viscous_rate()
    it = ImplicitTransport(sch)
    V = it.midpoint_substep(U.copy(), h)
    V = it.midpoint_substep(V, h)  # the second with the coefficients extrapolated from the first
    assert np.array_equal(V[0], U[0])
    assert np.isfinite(V).all() and (sch.averaged(V)[4] > 0).all()
    assert abs(V[3].sum() - U[3].sum() - sch.budget[3] / (sch.grid.dx * sch.grid.dz)) < tol * U[3].sum()
    if stiffness >= 1e4:  # so stiff a step relaxes the velocity to no slip and T towards uniform
        T0, T1 = sch.averaged(U)[4] / U[0], sch.averaged(V)[4] / V[0]
        assert np.ptp(T1) < 0.05 * np.ptp(T0) and np.abs(V[1:3]).max() < 1e-3 * np.abs(U[1:3]).max()


def test_imex_mms_second_order_in_space():
    res = [run_mms_c(n, t_end=0.1, integrator="imex") for n in (8, 16)]
    for norm in ("L1", "L1_T"):
        assert observed_orders([r[norm] for r in res])[0] >= 1.9, (norm, res)


def _time_orders(n, t_end, factors):
    base = run_mms_c(n, t_end=t_end, integrator="imex")["steps"]
    U = [run_mms_c(n, t_end=t_end, integrator="imex", steps=base * k)["U"] for k in factors]
    d = [np.abs(U[i] - U[i + 1]).mean() for i in range(len(U) - 1)]
    return np.log2(np.array(d[:-1]) / np.array(d[1:])), d


@pytest.mark.slow
def test_imex_second_order_in_time():
    """Fixed grid, 1, 2, 4 × the advective steps: the step-to-step differences fall 4× per halving (first
    order if the coefficients are frozen at the substep's start or M, C are not symmetrised: measured)."""
    orders, d = _time_orders(8, 0.1, (1, 2, 4))
    assert all(o > 1.8 for o in orders), (orders, d)


@pytest.mark.slow
def test_imex_second_order_in_time_fine():
    orders, d = _time_orders(16, 0.25, (1, 2, 4, 8))
    assert all(o > 1.9 for o in orders), (orders, d)


def test_imex_energy_budget_closes_to_round_off():
    r = energy_budget(n=12, periods=1, integrator="imex")
    assert max(r["residual_rel"]) < 1e-12, r
    assert r["work"][0] > 0 and r["dissipated"][0] > 0 and r["wall_loss"][0] > 0, r
    assert r["mass_drift"] < 1e-13


def test_imex_haff_law():
    r = haff_law(integrator="imex")
    assert r["t0_rel_err"] < 1e-5 and abs(r["exponent"] + 2) < 1e-5, r


@pytest.mark.slow
def test_imex_elastic_limit():
    r = elastic_relaxation(n=12, periods=6, integrator="imex")
    assert r["dissipated"] == 0.0 and r["budget_residual_rel"] < 1e-11, r
    assert r["v_max"] < 1e-2 and r["T_spread"] < 1e-2 and r["rho_vs_hydrostatic"] < 1e-2, r


def test_imex_step_is_advective_only():
    sch, U = _state(False)
    st = make_integrator("imex", sch)
    rate = sch.scan(U)[0]
    adv, visc = st.limits(rate)
    assert visc == np.inf and adv == pytest.approx(0.4 / rate)


@pytest.mark.slow
def test_imex_mms_second_order_fine():
    res = [run_mms_c(n, t_end=0.25, integrator="imex") for n in (16, 32, 64)]
    for norm in ("L1", "L2", "L1_T"):
        assert all(o >= 1.9 for o in observed_orders([r[norm] for r in res])), (norm, res)


def test_midpoint_extrapolation_keeps_the_temperature_positive():
    """A previous substep that cooled a cell by far more than its T (a transient, or a step redone at a
    fraction of the last one): the extrapolated coefficients stay finite (T limited to ≥ T/2)."""
    sch, U = _state(False)
    it = ImplicitTransport(sch)
    it._dE, it._h = -10.0 * it._internal(U), 1e-3
    V = it.midpoint_substep(U.copy(), 1e-2)
    assert np.isfinite(V).all() and (sch.averaged(V)[4] > 0).all()
