"""Verification of a model with an energy equation (model C): manufactured solution, energy budget,
elastic relaxation to equilibrium, Haff's law. Used by tests/continuum/test_model_c.py and docs/model_c.md.

Manufactured solution: ρ, v as in `mms.default_problem` (v = 0 on the walls, ρ with wall gradients)
and T = 1 + 0.2 cos(πx/W) cos(2πz/H) cos t + 0.1 cos(2πx/W) cos(πz/H) (∂T/∂n = 0 on the walls, so the
adiabatic walls e_w = 1 are exact). The source S = ∂tU + ∇·F − (sources) is evaluated at the cell
centres from the model's own laws (eos, transport, cooling, their Python versions on arrays): the
fluxes F(x, z, t) are computed pointwise from the exact fields and their exact first derivatives,
and ∂t, ∂x, ∂z of U and F by fourth-order central differences with step 1e-3 (truncation ~1e-11,
far below the discretisation errors measured).
"""
from __future__ import annotations

import math

import numpy as np

from granconv.fields import Grid

from continuum.verification.mms import Field, Sep, default_problem, observed_orders  # noqa: F401

MMS_VALUES = {"restitution": 0.9, "wall_restitution": 1.0, "diameter": 0.02, "area_fraction_per_density": 0.3,
              "mfp_max": 1.0, "T_initial": 1.0}
H4 = 1e-3


def model_c(values: dict | None = None, gamma: float = 0.5, name: str = "C"):
    """The model object at explicit parameter values (no case file needed)."""
    from continuum.models import get_model
    return get_model(name, {"model_c": {**MMS_VALUES, **(values or {})}, "drive": {"gamma": gamma}})


def temperature_field(W: float, H: float) -> Field:
    one = ("1", 0.0, 0.0)
    return Field(Sep(1.0, one, one, one),
                 Sep(0.2, ("cos", math.pi / W, 0.0), ("cos", 2 * math.pi / H, 0.0), ("cos", 1.0, 0.0)),
                 Sep(0.1, ("cos", 2 * math.pi / W, 0.0), ("cos", math.pi / H, 0.0), one))


def _d4(f, h=H4):
    """Fourth-order central difference of a function of one offset."""
    return (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)


class ManufacturedC:
    """Exact solution and source of the four-variable system for an energy model."""

    def __init__(self, model, grid: Grid):
        self.m, self.grid = model, grid
        _, _, self.rho, self.u, self.w = default_problem(grid.width, grid.height)
        self.T = temperature_field(grid.width, grid.height)
        self.X, self.Z = grid.x[None, :], grid.z[:, None]  # broadcast: the separable factors on 1D vectors
        d = model.decl
        self.eos, self.transport, self.cooling = d.eos.py_func, d.transport.py_func, d.cooling.py_func
        self.cold = model.cold_energy_of
        self._cache = (None, None)

    def state(self, X, Z, t):
        r, u, w, T = self.rho(X, Z, t), self.u(X, Z, t), self.w(X, Z, t), self.T(X, Z, t)
        return np.stack([r, r * u, r * w, r * (T + self.cold(r) + 0.5 * (u * u + w * w))])

    def exact(self, t):
        return self.state(self.X, self.Z, t)

    def fluxes(self, X, Z, t):
        """(Fx, Fz) of the exact fields at points, each [4, ...]."""
        p = self.m.eos_params
        r, u, w, T = self.rho(X, Z, t), self.u(X, Z, t), self.w(X, Z, t), self.T(X, Z, t)
        ux, uz, wx, wz = self.u(X, Z, t, dx=1), self.u(X, Z, t, dz=1), self.w(X, Z, t, dx=1), self.w(X, Z, t, dz=1)
        Tx, Tz = self.T(X, Z, t, dx=1), self.T(X, Z, t, dz=1)
        P = self.eos(r, T, p)[0]
        mu, lam, kap = self.transport(r, T, p)
        div = ux + wz
        txx, tzz, txz = 2 * mu * ux + (lam - mu) * div, 2 * mu * wz + (lam - mu) * div, mu * (uz + wx)
        E = r * (T + self.cold(r) + 0.5 * (u * u + w * w))
        Fx = np.stack([r * u, r * u * u + P - txx, r * u * w - txz, (E + P) * u - (txx * u + txz * w) - kap * Tx])
        Fz = np.stack([r * w, r * u * w - txz, r * w * w + P - tzz, (E + P) * w - (txz * u + tzz * w) - kap * Tz])
        return Fx, Fz

    def source(self, t):
        if self._cache[0] == t:
            return self._cache[1]
        X, Z, m = self.X, self.Z, self.m
        S = _d4(lambda h: self.state(X, Z, t + h))
        S = S + _d4(lambda h: self.fluxes(X + h, Z, t)[0]) + _d4(lambda h: self.fluxes(X, Z + h, t)[1])
        r, u, w, T = self.rho(X, Z, t), self.u(X, Z, t), self.w(X, Z, t), self.T(X, Z, t)
        ax, az = m.body_force(t)
        S[1] -= r * ax
        S[2] -= r * az
        S[3] -= r * (u * ax + w * az) - self.cooling(r, T, m.eos_params)
        self._cache = (t, S)
        return S

    def forcing(self, t, U, out):
        out += self.source(t)


def run_mms_c(n: int, t_end: float = 0.25, cfl: float = 0.4, integrator: str = "explicit", aspect: int = 2,
              values: dict | None = None, steps: int | None = None) -> dict:
    """Errors (L1, L2, Linf over ρ, ρvx, ρvz, E, relative to their scales) on an (aspect·n) × n grid;
    `steps` fixes the number of steps (else the integrator's limit); "U" is the final state."""
    from continuum.fv.integrators import make_integrator
    from continuum.fv.scheme import Scheme

    model = model_c(values)
    grid = Grid(float(aspect), 1.0, aspect * n, n)
    sch = Scheme(model, grid, periodic=False)
    mm = ManufacturedC(model, grid)
    sch.forcing = mm.forcing
    st = make_integrator(integrator, sch, cfl=cfl)
    U = mm.exact(0.0)
    rate = sch.scan(U)[0]
    nsteps = steps or math.ceil(t_end / st.dt_allowed(rate))
    dt, t = t_end / nsteps, 0.0
    for _ in range(nsteps):
        U = st.step(U, t, dt)
        t += dt
    e = np.abs(U - mm.exact(t_end)) / np.array([1.0, 0.3, 0.3, 1.0])[:, None, None]
    return {"n": n, "dt": dt, "steps": nsteps, "L1": float(e.mean()), "L2": float(np.sqrt((e**2).mean())),
            "Linf": float(e.max()), "L1_T": float(e[3].mean()), "U": U,
            "mass_drift": abs(U[0].sum() - mm.exact(t_end)[0].sum()) / U[0].sum()}
