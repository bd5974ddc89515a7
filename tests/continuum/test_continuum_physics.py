"""Continuum solver: conservation, balance, symmetry, blow-up detection, operator consistency."""
import math

import numpy as np
import pytest

from granconv.case import load_case
from granconv.errors import SolverBlowUp
from granconv.fields import Grid

from continuum.api import build, solve_case
from continuum.fv.initial import initial_state
from continuum.fv.timeloop import integrate
from continuum.fv.scheme import Scheme
from continuum.fv.viscous import SparseViscous, SpectralViscous, operator_matrix

from tests.helpers.cli import EXAMPLES

REF = EXAMPLES / "paper_reference.toml"
PERIODIC = {"continuum.x_boundary": "periodic"}


@pytest.fixture(scope="module")
def case():
    return load_case(REF)


@pytest.mark.parametrize("integrator", ["explicit", "imex"])
def test_mass_conserved_to_1e12(case, integrator):
    sol = solve_case(case, "A", nx=24, nz=24, cycles=8, average_cycles=1, integrator=integrator,
                     overrides={"continuum.phase_bins": 4, "continuum.perturbation": 0.05, "continuum.cfl": 0.4})
    assert sol.stats["steps"] > 2500
    # no systematic drift: over thousands of steps the mass stays at round-off, far below 1e-12
    assert sol.stats["mass_drift_max"] < 5e-14
    assert sol.stats["mass_drift_final"] < 5e-14


def test_hydrostatic_balance_converges_when_gamma_zero(case):
    """Γ = 0 from the hydrostatic start: spurious currents are truncation error and fall ~h²."""
    vmax = []
    for nz in (24, 48, 96):
        sol = solve_case(case, "A", nx=1, nz=nz, cycles=1, average_cycles=1, integrator="imex",
                         overrides={**PERIODIC, "drive.gamma": 0.0, "continuum.phase_bins": 4})
        U = sol.final_state
        vmax.append(float(np.max(np.abs(U[2] / U[0]))))
    orders = [math.log2(a / b) for a, b in zip(vmax[:-1], vmax[1:])]
    assert vmax[-1] < 1e-3 and min(orders) > 1.7, (vmax, orders)


@pytest.mark.parametrize("integrator", ["explicit", "imex"])
def test_horizontally_uniform_stays_uniform(case, integrator):
    kw = dict(nz=32, cycles=1, average_cycles=1, integrator=integrator, dt_fixed=0.01,
              overrides={**PERIODIC, "continuum.phase_bins": 4})
    sol = solve_case(case, "A", nx=8, column_shortcut=False, **kw)
    assert sol.params["solved_as"] == "2D"
    assert sol.stats["nonuniformity_max"] < 1e-12
    assert sol.horizontally_uniform
    col = solve_case(case, "A", nx=1, **kw)
    # the 1D column stands for the uniform 2D run (same steps)
    assert np.max(np.abs(col.final_state[:, :, 0] - sol.final_state[:, :, 3])) < 1e-11
    short = solve_case(case, "A", nx=8, **kw)  # the shortcut: solved as a column, broadcast
    assert short.params["solved_as"].startswith("1D column")
    assert short.cycle_mean["rho"].shape == (32, 8)
    assert np.max(np.abs(short.final_state - sol.final_state)) < 1e-11


@pytest.mark.parametrize("integrator", ["explicit", "imex"])
def test_mirror_symmetry_kept(case, integrator):
    sol = solve_case(case, "A", nx=24, nz=24, cycles=1, average_cycles=1, integrator=integrator,
                     overrides={"continuum.phase_bins": 4})
    U = sol.final_state
    scale = np.max(np.abs(U), axis=(1, 2))
    assert np.max(np.abs(U[0] - U[0][:, ::-1])) < 1e-12 * scale[0]
    assert np.max(np.abs(U[1] + U[1][:, ::-1])) < 1e-11 * scale[1]
    assert np.max(np.abs(U[2] - U[2][:, ::-1])) < 1e-11 * scale[2]
    assert np.max(np.abs(U[1])) > 1e-3  # the side walls do drive horizontal flow


def test_blow_up_cfl_names_time_place_limit(case):
    with pytest.raises(SolverBlowUp) as e:
        solve_case(case, "A", nx=24, nz=24, cycles=1, average_cycles=1, integrator="explicit", dt_fixed=0.2)
    msg = str(e.value)
    assert "t = " in msg and "x = " in msg and "z = " in msg and "CFL violated" in msg
    assert "\n" not in msg


def test_blow_up_density_limits_named(case):
    m, grid, sch, st = build(case, "A", nx=24, nz=24, integrator="explicit")
    U = initial_state(m, grid, case["derived"]["mean_density"])
    U[0, 5, 7] = -1e-3
    with pytest.raises(SolverBlowUp, match=r"x = 3\.125, z = 2\.292 .*rho <= 0"):
        integrate(sch, st, U, cycles=1, phase_bins=4)
    c2 = load_case(REF)
    c2["continuum"]["b"] = 2.0
    m, grid, sch, st = build(c2, "A", nx=24, nz=24, integrator="imex")
    U = initial_state(m, grid, case["derived"]["mean_density"])
    U[0, 0, 0] = 0.6
    with pytest.raises(SolverBlowUp, match=r"rho >= 1/b"):
        integrate(sch, st, U, cycles=1, phase_bins=4)
    U[0, 0, 0] = np.nan
    with pytest.raises(SolverBlowUp, match="NaN"):
        integrate(sch, st, U, cycles=1, phase_bins=4)


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("chi", [0.0, 0.7])
def test_viscous_matrix_is_the_explicit_operator(case, periodic, chi):
    c2 = load_case(REF)
    c2["continuum"]["chi"] = chi
    m, _, _, _ = build(c2, "A", nx=24, nz=24)
    grid = Grid(3.0, 2.0, 7, 5)
    rng = np.random.default_rng(1)
    U = np.stack([1 + 0.1 * rng.random((5, 7)), rng.normal(size=(5, 7)), rng.normal(size=(5, 7))])
    for backend in ("numba", "numpy"):
        sch = Scheme(m, grid, periodic=periodic, backend=backend)
        out = np.zeros_like(U)
        sch.k.primitives(U[0], U[1], U[2], sch.u, sch.w, sch.c, sch.p)
        sch.k.viscous(U[0], sch.u, sch.w, out[1], out[2], grid.dx, grid.dz, m.nu, m.chi, periodic)
        A = operator_matrix(grid, m.nu, m.chi, periodic)
        v = np.concatenate([sch.u.ravel(), sch.w.ravel()])
        Av = (A @ v).reshape(2, 5, 7)
        assert np.allclose(out[1:] / U[0], Av, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("periodic", [False, True])
def test_spectral_and_sparse_viscous_steps_agree(periodic):
    grid = Grid(3.0, 2.0, 8, 6)
    rng = np.random.default_rng(2)
    u, w = rng.normal(size=(6, 8)), rng.normal(size=(6, 8))
    a = SpectralViscous(grid, 0.3, periodic).step(u, w, 0.05)
    b = SparseViscous(grid, 0.3, 0.0, periodic).step(u, w, 0.05)
    assert np.allclose(a[0], b[0], atol=1e-12) and np.allclose(a[1], b[1], atol=1e-12)


@pytest.mark.parametrize("periodic", [False, True])
def test_numba_equals_numpy_on_the_paper_case(case, periodic):
    c2 = load_case(REF)
    c2["continuum"]["x_boundary"] = "periodic" if periodic else "wall"
    c2["continuum"]["perturbation"] = 0.1
    outs = []
    for backend in ("numba", "numpy"):
        m, grid, sch, st = build(c2, "A", nx=24, nz=24, integrator="explicit", backend=backend)
        U = initial_state(m, grid, case["derived"]["mean_density"], 0.1)
        U[1] += 0.1 * np.sin(np.linspace(0, 3, 24))[None, :] * U[0]
        for _ in range(5):
            U = st.step(U, 1.0, 0.01)
        outs.append(U)
    assert np.max(np.abs(outs[0] - outs[1])) < 1e-12


def test_perturbation_is_periodic_in_a_periodic_box():
    from continuum.fv.initial import perturbation
    g = Grid(15.0, 10.0, 30, 8)
    d = perturbation(g, 0.01, periodic=True)
    assert np.max(np.abs(d)) == pytest.approx(0.01)
    # the mode content is periodic: the jump across the periodic seam is like any interior jump
    seam = np.max(np.abs(d[:, 0] - d[:, -1]))
    inner = np.max(np.abs(np.diff(d, axis=1)))
    assert seam <= 1.01 * inner


class _RelaxModel:
    """A test model with a stiff local source only: vx relaxes to V with time τ (model-B-like hook)."""

    def __new__(cls, tau, V):
        from continuum.models.base import ModelBase
        from continuum.models.model_a import eos as isothermal

        class M(ModelBase):
            name = "relax-test"
            has_relax = True
            eos = staticmethod(isothermal)

            def __init__(self):
                self.eos_params = np.array([1.0, 0.0])
                self.nu, self.chi, self.rho_max = 0.0, 0.0, math.inf

            def rest_acceleration(self, rho):
                return 0.0 * rho

            def relax(self, rho, vx, vz, t, h):
                vx[...] = V + (vx - V) * math.exp(-h / tau)

        return M()


@pytest.mark.parametrize("integrator", ["explicit", "imex"])
@pytest.mark.parametrize("tau", [1.0, 1e-6])
def test_stiff_relaxation_hook_exact_and_step_independent_of_tau(integrator, tau):
    from continuum.fv.integrators import make_integrator
    m = _RelaxModel(tau, 0.2)
    grid = Grid(4.0, 2.0, 4, 8)
    sch = Scheme(m, grid, periodic=True)
    st = make_integrator(integrator, sch)
    U = np.zeros((3, 8, 4))
    U[0] = 0.5
    r = integrate(sch, st, U, cycles=0.25, phase_bins=4, average_cycles=0)
    t = r.t
    assert np.allclose(r.U[1] / r.U[0], 0.2 * (1 - math.exp(-t / tau)), rtol=1e-12, atol=1e-14)
    # the step is the advective one whatever τ
    assert r.stats["dt_max"] == pytest.approx(0.4 / (1.0 / grid.dx + 1.0 / grid.dz + 0.2 / grid.dx), rel=0.2)


def test_thin_gas_above_a_dense_bed_is_positive_or_rejected(tmp_path):
    """A cold bed in a tall box: the rest profile stays positive, and a grid that cannot resolve
    its scale height is refused with one line (no ZeroDivisionError, no silent vacuum)."""
    from tests.helpers.cli import EXAMPLES, assert_one_line_error, run_cli
    from continuum.fv.initial import hydrostatic_profile
    from continuum.models import get_model
    from granconv.case import load_case

    case_file = tmp_path / "cold.toml"
    text = (EXAMPLES / "default.toml").read_text().replace("T = 10.0", "T = 0.2").replace("R = 10.0", "R = 0.3")
    case_file.write_text(text)
    case = load_case(case_file)
    z, prof = hydrostatic_profile(get_model("A", case), case["derived"]["continuum_height"],
                                  case["derived"]["mean_density"])
    assert prof.min() > 0
    proc = run_cli("solve", "A", case_file, "--out", tmp_path / "out", "--cycles", "1")
    assert_one_line_error(proc, "continuum.nz", "scale height", "nz >=")
