"""Physics checks of a model with an energy equation (model C): the discrete energy budget over a
driven period, relaxation to equilibrium in the elastic limit, and Haff's law.

Each returns a dict of measured numbers (tests/continuum/test_model_c.py asserts on them,
docs/model_c.md quotes them).
"""
from __future__ import annotations

import math

import numpy as np

from granconv.fields import Grid

from continuum.fv.initial import hydrostatic_profile, cell_averages, initial_state, perturbation
from continuum.fv.integrators import make_integrator
from continuum.fv.scheme import Scheme
from continuum.fv.timeloop import integrate
from continuum.verification.mms_c import model_c

BOX_VALUES = {"diameter": 0.5, "area_fraction_per_density": 1.0, "mfp_max": 4.0, "T_initial": 2.0}


def _setup(values, gamma, n, W=4.0, H=4.0, periodic=False, mean_density=0.3, amplitude=0.0):
    m = model_c({**BOX_VALUES, **values}, gamma=gamma)
    grid = Grid(W, H, n, n)
    sch = Scheme(m, grid, periodic=periodic)
    U = initial_state(m, grid, mean_density, amplitude, periodic=periodic)
    return m, grid, sch, U


def energy_budget(n: int = 16, periods: int = 2, gamma: float = 2.0, e: float = 0.8, e_w: float = 0.7,
                  integrator: str = "explicit", values: dict | None = None, mean_density: float = 0.3) -> dict:
    """Driven, dissipative box: E(end) − E(start) against work − bulk dissipation − wall losses, per period.

    The budget terms are summed with the Runge–Kutta weights of each step (`Scheme.stage`), so the
    residual is the round-off of the interior fluxes' telescoping sum. `values` overrides the model's
    (e.g. a dense bed whose contact pressure is active: `nu_max`, `elastic` report the final state)."""
    m, grid, sch, U = _setup({"restitution": e, "wall_restitution": e_w, **(values or {})}, gamma, n,
                             amplitude=0.05, mean_density=mean_density)
    st = make_integrator(integrator, sch, cfl=0.4)
    res = integrate(sch, st, U, cycles=periods, average_cycles=1, phase_bins=8)
    b = {k: np.asarray(v) for k, v in res.stats["energy_budget"].items()}
    stored = np.diff(b["energy"])
    work, diss, wall = np.diff(b["work"]), np.diff(b["dissipated"]), np.diff(b["wall_loss"])
    floor = np.diff(b["floor"])
    scale = np.maximum.reduce([np.abs(work), np.abs(diss), np.abs(wall), np.abs(stored)])
    return {"stored": stored.tolist(), "work": work.tolist(), "dissipated": diss.tolist(), "wall_loss": wall.tolist(),
            "floor": floor.tolist(), "residual_rel": (np.abs(stored - (work - diss - wall + floor)) / scale).tolist(),
            "steps": res.stats["steps"], "mass_drift": res.stats["mass_drift_max"],
            "nu_max": float(np.max(res.U[0])) * m.values["area_fraction_per_density"],
            "elastic": float(np.sum(res.U[0] * m.cold_energy_of(res.U[0])) * grid.dx * grid.dz)}


def elastic_relaxation(n: int = 16, periods: int = 10, T0: float = 1.0, integrator: str = "explicit") -> dict:
    """e = e_w = 1, no modulation: a bed with a non-uniform temperature relaxes to rest, uniform T and the
    isothermal hydrostatic profile at the temperature its conserved energy allows."""
    m, grid, sch, U = _setup({"restitution": 1.0, "wall_restitution": 1.0, "T_initial": T0}, 0.0, n)
    U[3] *= 1.0 + perturbation(grid, 0.3, seed=7)  # T varies by ±30 %, the bed starts out of balance
    st = make_integrator(integrator, sch, cfl=0.4)
    E0, pe0 = sch.total_energy(U), float(np.sum(U[0] * grid.z[:, None]) * grid.dx * grid.dz)
    res = integrate(sch, st, U, cycles=periods, average_cycles=1, phase_bins=4)
    V = res.U
    T = sch.averaged(V)[4] / V[0]
    Tm = float(np.sum(V[0] * T) / np.sum(V[0]))
    m.T_initial = Tm  # the isothermal hydrostatic state at the final temperature, same mass
    z, prof = hydrostatic_profile(m, grid.height, float(U[0].mean()))
    col = cell_averages(z, prof, grid.nz, grid.height)
    b = res.stats["energy_budget"]
    E1, pe1 = sch.total_energy(V), float(np.sum(V[0] * grid.z[:, None]) * grid.dx * grid.dz)
    return {"v_max": float(np.max(np.hypot(V[1], V[2]) / V[0])), "T_mean": Tm,
            "T_spread": float((T.max() - T.min()) / Tm),
            "rho_vs_hydrostatic": float(np.abs(V[0] - col[:, None]).mean() / col.mean()),
            "budget_residual_rel": abs(E1 - E0 - b["work"][-1]) / abs(b["work"][-1] if b["work"][-1] else 1.0),
            "dissipated": b["dissipated"][-1] + b["wall_loss"][-1],
            "energy_plus_potential_drift": abs(E1 + pe1 - E0 - pe0) / (E0 + pe0), "steps": res.stats["steps"]}


def haff_law(e: float = 0.8, rho: float = 0.3, T0: float = 1.0, t_over_t0: float = 5.0, cfl: float = 0.4,
             integrator: str = "explicit") -> dict:
    """Homogeneous cooling (periodic x, adiabatic walls, no gravity): T(t) against T0/(1 + t/t0)², t0 analytic."""
    m = model_c({**BOX_VALUES, "restitution": e, "wall_restitution": 1.0, "T_initial": T0}, gamma=0.0)
    m.body_force = lambda t: (0.0, 0.0)  # a free gas: no gravity
    grid = Grid(1.0, 1.0, 4, 4)
    sch = Scheme(m, grid, periodic=True)
    st = make_integrator(integrator, sch, cfl=cfl)
    U = np.zeros((4, 4, 4))
    U[0], U[3] = rho, rho * T0
    t0 = m.decl.haff_time(rho, T0, m.values)
    t, ts, Ts = 0.0, [0.0], [T0]
    while t < t_over_t0 * t0:
        rate = sch.scan(U)[0]
        dt = min(st.dt_allowed(rate), t_over_t0 * t0 - t)
        U = st.step(U, t, dt)
        t += dt
        ts.append(t)
        Ts.append(float(np.mean(U[3] / U[0])))
    ts, Ts = np.array(ts), np.array(Ts)
    slope = np.polyfit(ts, Ts ** -0.5, 1)[0]  # T^{-1/2} = T0^{-1/2}(1 + t/t0)
    t0_fit = T0 ** -0.5 / slope
    exponent = np.polyfit(np.log1p(ts / t0), np.log(Ts / T0), 1)[0]
    exact = T0 / (1 + ts / t0) ** 2
    return {"t0": t0, "t0_fit": float(t0_fit), "t0_rel_err": abs(t0_fit / t0 - 1), "exponent": float(exponent),
            "max_rel_err_T": float(np.max(np.abs(Ts / exact - 1))), "steps": len(ts) - 1,
            "uniform": float(np.ptp(U[3])), "mean_speed": float(np.max(np.abs(U[1:3])))}
