"""Model C (granular hydrodynamics with a temperature equation): closures, manufactured solution,
energy budget, elastic limit, Haff's law, and the solve through the API on a case."""
import math

import numpy as np
import pytest

from continuum.models import declaration, get_model
from continuum.verification.energy_checks import elastic_relaxation, energy_budget, haff_law
from continuum.verification.mms_c import ManufacturedC, model_c, observed_orders, run_mms_c
from granconv.case import validate
from granconv.fields import Grid

U5 = 9.81 / (2 * math.pi * 5.0) ** 2 * 1000  # one paper length unit at 5 Hz, in mm


@pytest.fixture(scope="module")
def tiny_case():
    """A 4 × 4 (paper units) monolayer box at 5 Hz, Γ = 0.8 (the bed never leaves the plate): σ ≈ 0.1."""
    return validate({"name": "c_tiny", "drive": {"gamma": 0.8, "frequency_hz": 5.0},
                     "box": {"width_mm": 4 * U5, "height_mm": 4 * U5, "gap_mm": 1.2},
                     "grains": {"diameter_mm": 1.0}, "fill": {"layers": 10.0},
                     "continuum": {"mean_density": 0.3, "nx": 8, "nz": 12, "cycles": 1, "average_cycles": 1}},
                    source="test")


def test_closures_limits_and_derivatives():
    decl = declaration("C")
    m = model_c({"restitution": 0.8})
    p = m.eos_params
    # dilute limit: P = ρT, c² = 2T (2D monatomic, γ = 2), g0 → 1
    P, c2 = decl.eos(1e-9, 2.0, p)
    assert abs(P / (1e-9 * 2.0) - 1) < 1e-8 and abs(c2 / 4.0 - 1) < 1e-8
    assert abs(decl.g0(0.5, 1.0, p) - (1 - 7 * 0.5 / 16) / 0.25) < 1e-15
    # ∂P/∂ρ|_T by central differences; c² = ∂P/∂ρ|_T + T Z² (c_v = 1)
    r, T, h = 0.9, 1.3, 1e-6
    slope = (decl.eos(r + h, T, p)[0] - decl.eos(r - h, T, p)[0]) / (2 * h)
    assert abs(decl.pressure_slope(r, T, p) / slope - 1) < 1e-8
    z = decl.eos(r, T, p)[0] / (r * T)
    assert abs(decl.eos(r, T, p)[1] - (slope + T * z * z)) < 1e-6 * slope
    # elastic grains and walls dissipate nothing; transport ∝ √T
    e1 = model_c({"restitution": 1.0, "wall_restitution": 1.0}).eos_params
    assert decl.cooling(0.5, 2.0, e1) == 0.0 and decl.wall_loss(0.5, 2.0, e1) == 0.0
    mu1, lam1, k1 = decl.transport(0.5, 1.0, p)
    mu4, lam4, k4 = decl.transport(0.5, 4.0, p)
    assert abs(mu4 / mu1 - 2) < 1e-12 and abs(k4 / k1 - 2) < 1e-12 and abs(lam4 / lam1 - 2) < 1e-12


def test_contact_value_jams_at_the_jamming_fraction():
    decl = declaration("C")
    nf = decl.NU_F
    rigid = model_c({"contact_modulus": 0.0, "jamming_fraction": 0.85})
    p = rigid.eos_params
    assert (nf, decl.NU_C) == (0.69, 0.82)  # Torquato 1995, disks: freezing, random close packing
    assert abs(decl.g0(nf + 1e-12, 1.0, p) / decl.g0(nf, 1.0, p) - 1) < 1e-9  # continuous at freezing
    assert decl.g0(0.85 - 1e-6, 1.0, p) > 1e4 * decl.g0(0.5, 1.0, p)  # rigid: Torquato's pole at ν_J
    assert abs(rigid.rho_max * 0.3 - 0.85) < 1e-15
    soft = model_c({"contact_modulus": 1e4, "jamming_fraction": 0.85}).eos_params
    T = 0.3
    h = decl.soft_gap(T, soft)
    assert abs(h - 2 * 0.85 * (5 * math.pi / 16 * T / 1e4) ** 0.4) < 1e-15
    top = decl.G0_F * (1.5 * h + 0.16) / h  # the soft grains' bound, H(ν_f)D(ν_f)/h
    for nu in (0.85, 0.9, 0.99):
        assert 0 < decl.g0(nu, T, soft) < top, nu  # finite at and beyond ν_J
    assert decl.g0(0.99, T, soft) > decl.g0(0.85, T, soft) > decl.g0(0.8, T, soft)
    for nu in (0.3, 0.75, 0.84, 0.86, 0.95):  # ∂/∂ν and T∂/∂T against central differences
        d = 1e-7
        g, gn, gt = decl.contact_value(nu, T, soft)
        fd = (decl.g0(nu + d, T, soft) - decl.g0(nu - d, T, soft)) / (2 * d)
        ft = T * (decl.g0(nu, T * (1 + d), soft) - decl.g0(nu, T * (1 - d), soft)) / (2 * d * T)
        assert abs(gn - fd) < 1e-6 * max(abs(fd), 1.0) and abs(gt - ft) < 1e-6 * max(abs(g), 1.0), nu
    assert decl.contact_value(0.5, T, soft)[2] == 0.0  # below freezing g0 does not depend on T


def test_contact_pressure_and_its_elastic_energy():
    decl = declaration("C")
    m = model_c({"contact_modulus": 500.0, "jamming_fraction": 0.8, "area_fraction_per_density": 2.0})
    p, rj = m.eos_params, 0.4  # ρ_J = ν_J/kν
    assert decl.contact_pressure(rj - 1e-3, p) == (0.0, 0.0) and decl.cold_energy(rj - 1e-3, p) == 0.0
    x = lambda r: (2 * r - 0.8) / 1.6  # noqa: E731
    for r in (0.401, 0.4 + 2 * 0.8 * decl.X_SERIES / 2 * (1 - 1e-9), 0.4 + 0.8 * decl.X_SERIES * (1 + 1e-9), 0.45, 0.49):
        pc, dpc = decl.contact_pressure(r, p)
        assert abs(pc - 4 / math.pi * 500 * r * x(r) ** 1.5) < 1e-12 * pc  # (Z_J/π) K ρ x^{3/2}
        d = 1e-7
        fd = (decl.contact_pressure(r + d, p)[0] - decl.contact_pressure(r - d, p)[0]) / (2 * d)
        assert abs(dpc / fd - 1) < 1e-6, r
        fe = (decl.cold_energy(r + d, p) - decl.cold_energy(r - d, p)) / (2 * d)
        assert abs(fe / (pc / r**2) - 1) < 1e-6, r  # de_c/dρ = P_c/ρ²: its work goes into e_c, not T
    xs = 0.4 + 0.8 * decl.X_SERIES  # series and closed form meet continuously
    assert abs(decl.cold_energy(xs * (1 - 1e-12), p) / decl.cold_energy(xs * (1 + 1e-12), p) - 1) < 1e-9
    # the adiabatic sound speed: c² = dP/dρ along dT = (P − P_c) dρ/ρ² (the energy equation's path)
    for r, T in ((0.3, 1.0), (0.38, 0.2), (0.42, 0.05), (0.47, 1e-3)):
        P, c2 = decl.eos(r, T, p)
        pk = P - decl.contact_pressure(r, p)[0]
        d = 1e-7 * r
        fd = (decl.eos(r + d, T + pk / r**2 * d, p)[0] - decl.eos(r - d, T - pk / r**2 * d, p)[0]) / (2 * d)
        assert abs(c2 / fd - 1) < 1e-6, (r, T)
        sl = (decl.eos(r + d, T, p)[0] - decl.eos(r - d, T, p)[0]) / (2 * d)
        assert abs(decl.pressure_slope(r, T, p) / sl - 1) < 1e-6, (r, T)


def test_slab_jamming_fraction_and_stiffness_come_from_the_case(tiny_case):
    m = get_model("C", tiny_case)
    g, d = tiny_case["grains"], tiny_case["derived"]
    assert abs(m.values["jamming_fraction"] - 0.82 / (1 - 0.2**2)) < 1e-12  # gap 1.2 d
    k = g["youngs_modulus_pa"] / (2 * (1 - g["poisson_ratio"] ** 2)) / (g["density_kg_m3"] * d["unit_velocity_m_per_s"] ** 2)
    assert abs(m.values["contact_modulus"] / k - 1) < 1e-12 and m.values["contact_modulus"] > 1e4
    assert abs(m.rho_max * m.values["area_fraction_per_density"] - 1) < 1e-12  # soft grains: ν < 1


def test_parameters_come_from_the_grains(tiny_case):
    case = {**tiny_case, "grains": {**tiny_case["grains"], "restitution": 0.7, "wall_restitution": 0.6}}
    m = get_model("C", case)
    mm = case["derived"]["unit_length_m"] * 1e3
    assert m.values["restitution"] == 0.7 and m.values["wall_restitution"] == 0.6
    assert abs(m.values["diameter"] - case["grains"]["diameter_mm"] / mm) < 1e-12
    assert m.has_energy and m.nvar == 4 and not m.decl.PARAMETERS["restitution"].fitted


def test_mms_full_system_second_order():
    res = [run_mms_c(n, t_end=0.1) for n in (8, 16, 32)]
    for norm in ("L1", "L1_T"):
        orders = observed_orders([r[norm] for r in res])
        assert all(o >= 1.9 for o in orders), (norm, orders, res)


MMS_CONTACT = {"area_fraction_per_density": 0.7, "jamming_fraction": 0.8, "contact_modulus": 1000.0}


@pytest.mark.slow
def test_mms_with_contact_pressure_second_order():
    """ν = 0.55–0.84 crosses ν_f (55 % of the cells below) and ν_J = 0.8 (4–5 % above): Hertz contact
    pressure, its elastic energy and the softened contact value all active (the manufactured E carries e_c)."""
    m = model_c(MMS_CONTACT)
    res = [run_mms_c(n, t_end=0.25, values=MMS_CONTACT) for n in (16, 32, 64)]
    for norm in ("L1", "L1_T"):
        orders = observed_orders([r[norm] for r in res])
        assert all(o >= 1.8 for o in orders), (norm, orders)
    nu = 0.7 * ManufacturedC(m, Grid(2.0, 1.0, 64, 32)).exact(0.25)[0]
    assert np.mean(nu > 0.8) > 0.03 and np.mean(nu < 0.69) > 0.3, (nu.min(), nu.max())


@pytest.mark.slow
def test_mms_full_system_second_order_fine():
    res = [run_mms_c(n, t_end=0.25) for n in (16, 32, 64)]
    for norm in ("L1", "L2", "L1_T"):
        orders = observed_orders([r[norm] for r in res])
        assert all(o >= 1.9 for o in orders), (norm, orders)


def test_energy_budget_closes_to_round_off():
    r = energy_budget(n=12, periods=1)
    assert max(r["residual_rel"]) < 1e-12, r
    assert r["work"][0] > 0 and r["dissipated"][0] > 0 and r["wall_loss"][0] > 0, r
    assert r["mass_drift"] < 1e-13


def test_energy_budget_closes_with_the_contact_pressure_active():
    r = energy_budget(n=12, periods=1, mean_density=0.3,
                      values={"area_fraction_per_density": 2.2, "jamming_fraction": 0.75, "contact_modulus": 1e3})
    assert max(r["residual_rel"]) < 1e-12, r
    assert r["nu_max"] > 0.75 and r["elastic"] > 0, r  # the bed is jammed at the end: energy stored in contacts
    assert r["mass_drift"] < 1e-13


def test_haff_law():
    r = haff_law()
    assert r["t0_rel_err"] < 1e-5 and abs(r["exponent"] + 2) < 1e-5, r
    assert r["uniform"] == 0.0 and r["mean_speed"] == 0.0  # the homogeneous gas stays homogeneous, at rest


def test_elastic_limit_relaxes_to_isothermal_hydrostatic():
    r = elastic_relaxation(n=12, periods=6)
    assert r["dissipated"] == 0.0 and r["budget_residual_rel"] < 1e-11, r
    assert r["v_max"] < 1e-2 and r["T_spread"] < 1e-2 and r["rho_vs_hydrostatic"] < 1e-2, r
    assert r["energy_plus_potential_drift"] < 1e-2, r


@pytest.mark.slow
def test_elastic_limit_converges_in_the_grid():
    coarse, fine = elastic_relaxation(n=8, periods=10), elastic_relaxation(n=16, periods=10)
    assert fine["rho_vs_hydrostatic"] < 0.5 * coarse["rho_vs_hydrostatic"], (coarse, fine)
    assert fine["energy_plus_potential_drift"] < 0.5 * coarse["energy_plus_potential_drift"], (coarse, fine)


def test_imex_builds_and_numpy_backend_is_refused(tiny_case):
    from continuum.api import build
    from granconv.errors import InputError
    assert build(tiny_case, "C", nx=8, nz=8, integrator="imex")[3].transport is not None
    with pytest.raises(InputError, match="numpy"):
        build(tiny_case, "C", nx=8, nz=8, backend="numpy")


def test_solve_case_gives_temperature_fields(tiny_case):
    from continuum.api import solve_case
    # elastic grains: a dissipative bed at Γ < 1 cools and jams at random close packing, where the explicit
    # step stalls (docs/model_c.md, "Model C against the DEM"); the plumbing is tested on a bed that keeps its T
    sol = solve_case(tiny_case, "C", overrides={"grains.restitution": 1.0, "grains.wall_restitution": 1.0},
                     nx=8, nz=12, cycles=1, average_cycles=1)
    T = sol.cycle_mean["T_g"]
    assert T.shape == (12, 8) and np.nanmin(T) > 0 and math.isfinite(float(np.nanmax(T)))
    assert sol.phase["T_g"].shape[1:] == (12, 8) and "E" in sol.snapshots
    b = sol.stats["energy_budget"]
    assert len(b["energy"]) == 2 and b["work"][1] != 0.0
    assert sol.stats["mass_drift_max"] < 1e-12


def test_solve_stage_writes_solution_c(tiny_case, tmp_path):
    import h5py
    from granconv.case import with_overrides
    from continuum.stage import run_solve
    case = with_overrides(tiny_case, {"grains.restitution": 1.0, "grains.wall_restitution": 1.0})
    out = run_solve(case, "C", tmp_path, cycles=1, average_cycles=1, grid="auto", progress=False)
    assert out.name == "solution_C.h5"
    with h5py.File(out) as f:
        assert f.attrs["model"] == "C" and f["cycle_mean/T_g"].shape == (12, 8)  # auto grid: the case's own
        assert f["phase/T_g"].shape[1:] == (12, 8) and np.all(np.asarray(f["cycle_mean/T_g"]) > 0)


def test_sweep_knows_solve_c_without_a_fit():
    from compare.sweep.file import DEFAULT_STAGES, STAGE_ORDER
    from compare.sweep.tasks import DEPENDS, STAGES
    assert STAGES["solve_C"][0][:2] == ["solve", "C"] and DEPENDS["solve_C"] == ()
    assert "solve_C" in STAGE_ORDER and "solve_C" not in DEFAULT_STAGES
