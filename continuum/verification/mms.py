"""Method of manufactured solutions for the full 2D model-A equations (verification).

Exact fields are sums of separable sine/cosine products, so every derivative is
exact; the velocity vanishes on all four walls (no slip) while ρ has non-zero
normal gradients there (tests the wall-pressure extrapolation). The source
S = ∂tU + ∇·F − (body force) − (viscous term) is added at cell centres in every
stage. Used by tests/continuum/test_continuum_mms.py and the benchmark.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from granconv.fields import Grid


@dataclass(frozen=True)
class Sep:
    """coef · X(x) · Z(z) · T(t); each factor (kind, k, phase) with kind 'sin', 'cos' or '1'."""
    coef: float
    X: tuple
    Z: tuple
    T: tuple

    @staticmethod
    def _f(spec, s, d):
        kind, k, ph = spec
        if kind == "1":
            return np.ones_like(s) if d == 0 else np.zeros_like(s)
        a = k * s + ph
        # d-th derivative of sin/cos
        shift = {"sin": 0.0, "cos": math.pi / 2}[kind] + d * math.pi / 2
        return k**d * np.sin(a + shift)

    def __call__(self, x, z, t, dx=0, dz=0, dt=0):
        return self.coef * self._f(self.X, x, dx) * self._f(self.Z, z, dz) * self._f(self.T, np.asarray(t), dt)


class Field:
    def __init__(self, *terms):
        self.terms = terms

    def __call__(self, x, z, t, dx=0, dz=0, dt=0):
        return sum(term(x, z, t, dx, dz, dt) for term in self.terms)


def default_problem(W=2.0, H=1.0):
    kx, kz = math.pi / W, math.pi / H
    one = ("1", 0.0, 0.0)
    rho = Field(Sep(1.0, one, one, one),
                Sep(0.2, ("sin", kx, 0.3), ("cos", 1.3 * kz, 0.2), one),
                Sep(0.1, ("cos", 2 * kx, 0.0), ("sin", kz, 0.5), ("sin", 1.0, 0.0)))
    u = Field(Sep(0.3, ("sin", kx, 0.0), ("sin", 2 * kz, 0.0), ("cos", 1.0, 0.0)))
    w = Field(Sep(0.25, ("sin", 2 * kx, 0.0), ("sin", kz, 0.0), ("cos", 1.0, 0.5)),
              Sep(0.1, ("sin", kx, 0.0), ("sin", kz, 0.0), one))
    return W, H, rho, u, w


class Manufactured:
    """Source terms and exact solution for a model with eos (P, c²), body force, ν, χ."""

    def __init__(self, model, grid: Grid, problem=None):
        self.model, self.grid = model, grid
        W, H, self.rho, self.u, self.w = problem or default_problem(grid.width, grid.height)
        self.X, self.Z = np.meshgrid(grid.x, grid.z)

    def exact(self, t):
        X, Z = self.X, self.Z
        r, u, w = self.rho(X, Z, t), self.u(X, Z, t), self.w(X, Z, t)
        return np.stack([r, r * u, r * w])

    def source(self, t):
        m, X, Z = self.model, self.X, self.Z
        R, u, w = self.rho, self.u, self.w
        r = R(X, Z, t)
        rt, rx, rz = R(X, Z, t, dt=1), R(X, Z, t, dx=1), R(X, Z, t, dz=1)
        U, Ut, Ux, Uz = u(X, Z, t), u(X, Z, t, dt=1), u(X, Z, t, dx=1), u(X, Z, t, dz=1)
        V, Vt, Vx, Vz = w(X, Z, t), w(X, Z, t, dt=1), w(X, Z, t, dx=1), w(X, Z, t, dz=1)
        Uxx, Uzz, Uxz = u(X, Z, t, dx=2), u(X, Z, t, dz=2), u(X, Z, t, dx=1, dz=1)
        Vxx, Vzz, Vxz = w(X, Z, t, dx=2), w(X, Z, t, dz=2), w(X, Z, t, dx=1, dz=1)
        c2 = m.eos(r, m.eos_params)[1]
        ax, az = m.body_force(t)
        nu, chi = m.nu, m.chi
        s_r = rt + rx * U + r * Ux + rz * V + r * Vz
        s_x = (r * (Ut + U * Ux + V * Uz) + U * s_r + c2 * rx - r * ax
               - r * nu * (Uxx + Uzz + chi * (Uxx + Vxz)))
        s_z = (r * (Vt + U * Vx + V * Vz) + V * s_r + c2 * rz - r * az
               - r * nu * (Vxx + Vzz + chi * (Vzz + Uxz)))
        return np.stack([s_r, s_x, s_z])

    def forcing(self, t, U, out):
        out += self.source(t)


def mms_case(T=1.0, R=20.0, chi=0.5, b=0.2, gamma=0.5, W=2.0, H=1.0):
    """A model-A parameter set for the manufactured solution (not a physical case)."""
    from continuum.models import get_model
    case = {"continuum": {"T": T, "R": R, "chi": chi, "b": b}, "drive": {"gamma": gamma}}
    return get_model("A", case), W, H


def run_mms(n: int, integrator: str = "explicit", backend: str = "numba", t_end: float = 0.5,
            cfl: float = 0.4, chi: float = 0.5, aspect: int = 2, R: float = 20.0) -> dict:
    """Errors (L1, L2, Linf over ρ, ρvx, ρvz, relative to the field scale) on an (aspect·n) × n grid."""
    from continuum.fv.integrators import make_integrator
    from continuum.fv.scheme import Scheme

    model, W, H = mms_case(chi=chi, R=R, W=float(aspect), H=1.0)
    grid = Grid(W, H, aspect * n, n)
    sch = Scheme(model, grid, periodic=False, backend=backend)
    mm = Manufactured(model, grid)
    sch.forcing = mm.forcing
    st = make_integrator(integrator, sch, cfl=cfl)
    U = mm.exact(0.0)
    rate = sch.scan(U)[0]
    dt_a = st.dt_allowed(rate)
    nsteps = math.ceil(t_end / dt_a)
    dt = t_end / nsteps
    t = 0.0
    for _ in range(nsteps):
        U = st.step(U, t, dt)
        t += dt
    E = U - mm.exact(t_end)
    scale = np.array([1.0, 0.3, 0.3])[:, None, None]
    e = np.abs(E) / scale
    return {"n": n, "dt": dt, "steps": nsteps, "L1": float(e.mean()), "L2": float(np.sqrt((e**2).mean())),
            "Linf": float(e.max()), "mass_drift": abs(U[0].sum() - mm.exact(t_end)[0].sum())}


def observed_orders(errors: list[float]) -> list[float]:
    return [math.log2(a / b) for a, b in zip(errors[:-1], errors[1:])]
