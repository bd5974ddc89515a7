"""Model C (granular hydrodynamics with a temperature equation): closures, manufactured solution,
energy budget, elastic limit, Haff's law, and the solve through the API on a case."""
import math

import numpy as np
import pytest

from continuum.models import declaration, get_model
from continuum.verification.energy_checks import elastic_relaxation, energy_budget, haff_law
from continuum.verification.mms_c import model_c, observed_orders, run_mms_c
from granconv.case import validate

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
    assert abs(decl.g0(0.5) - (1 - 7 * 0.5 / 16) / 0.25) < 1e-15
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


def test_contact_value_jams_at_random_close_packing():
    decl = declaration("C")
    nf, nc = decl.NU_F, decl.NU_C
    assert (nf, nc) == (0.69, 0.82)  # Torquato 1995, disks: freezing, random close packing
    assert abs(decl.g0(nf + 1e-12) / decl.g0(nf) - 1) < 1e-9  # continuous at freezing
    assert decl.g0(nf + 1e-3) > decl.g0(nf) and decl.g0(nc - 1e-6) > 1e4 * decl.g0(0.5)
    for nu in (0.3, 0.75, 0.81):
        h = 1e-7
        fd = (decl.g0(nu + h) - decl.g0(nu - h)) / (2 * h)
        assert abs(decl.g0_slope(nu) / fd - 1) < 1e-6, nu
    assert abs(decl.rho_max({"area_fraction_per_density": 1.79}) * 1.79 - nc) < 1e-15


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


def test_imex_is_refused_and_numpy_backend_too(tiny_case):
    from continuum.api import build
    from granconv.errors import InputError
    with pytest.raises(InputError, match="imex"):
        build(tiny_case, "C", nx=8, nz=8, integrator="imex")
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
