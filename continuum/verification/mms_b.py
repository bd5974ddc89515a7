"""Manufactured solution for model B (helper for tests/continuum/test_model_b*.py and the slow checks).

Exact fields on [0, W] × [0, H] with no-slip walls (v = 0 on all four walls, sine modes so
the odd ghost cells are exact to third order):

    ρ  = r0 + r1 cos(π x/W + φ) cos(π z/H) (1 + 0.3 sin t)
    vx = U sin(π x/W) sin(π z/H) cos t
    vz = Wm sin(π x/W) sin(2π z/H) (1 + 0.5 sin t)

The source added to the scheme's right-hand side (conservative variables) is the
residual of model B's equations for these fields, the relaxation term included:

    Sρ  = ρt + ∇·(ρv)
    Smx = ρ(ut + u ux + w uz) + c0² ρx − ρ μ ∇²u + u Sρ
    Smz = ρ(wt + u wx + w wz) + c0² ρz − ρ μ ∇²w − ρ (V(ρ,t) − w)/τ + w Sρ
"""
from __future__ import annotations

import math

import numpy as np

R0, R1, PHI = 0.5, 0.12, 0.4
UA, WA = 0.3, 0.2


def exact(x, z, t, W, H):
    """(ρ, vx, vz) and their derivatives at points x, z (arrays) and time t."""
    kx, kz = math.pi / W, math.pi / H
    g, gt = 1 + 0.3 * math.sin(t), 0.3 * math.cos(t)
    cx, sxp = np.cos(kx * x + PHI), np.sin(kx * x + PHI)
    cz, szr = np.cos(kz * z), np.sin(kz * z)
    rho = R0 + R1 * cx * cz * g
    d = {"rho": rho,
         "rho_t": R1 * cx * cz * gt,
         "rho_x": -R1 * kx * sxp * cz * g,
         "rho_z": -R1 * kz * cx * szr * g}
    sx, cxx = np.sin(kx * x), np.cos(kx * x)
    sz, czz = np.sin(kz * z), np.cos(kz * z)
    s2, c2 = np.sin(2 * kz * z), np.cos(2 * kz * z)
    a, at = math.cos(t), -math.sin(t)
    b, bt = 1 + 0.5 * math.sin(t), 0.5 * math.cos(t)
    d.update(u=UA * sx * sz * a, u_t=UA * sx * sz * at, u_x=UA * kx * cxx * sz * a, u_z=UA * kz * sx * czz * a,
             u_lap=-UA * (kx**2 + kz**2) * sx * sz * a)
    d.update(w=WA * sx * s2 * b, w_t=WA * sx * s2 * bt, w_x=WA * kx * cxx * s2 * b, w_z=WA * 2 * kz * sx * c2 * b,
             w_lap=-WA * (kx**2 + 4 * kz**2) * sx * s2 * b)
    return d


def sources(model, x, z, t, W, H):
    """(Sρ, Smx, Smz) of model B for the manufactured fields."""
    d = exact(x, z, t, W, H)
    r, u, w = d["rho"], d["u"], d["w"]
    c2, mu = model.c0_sq, model.mu
    s_r = d["rho_t"] + d["rho_x"] * u + r * d["u_x"] + d["rho_z"] * w + r * d["w_z"]
    s_x = r * (d["u_t"] + u * d["u_x"] + w * d["u_z"]) + c2 * d["rho_x"] - r * mu * d["u_lap"] + u * s_r
    V = model.decl.relaxation_velocity(r, model.relax_params) * (-1.0 + model.gamma * math.sin(t))
    relax = (V - w) / model.tau if math.isfinite(model.tau) else 0.0 * r
    s_z = (r * (d["w_t"] + u * d["w_x"] + w * d["w_z"]) + c2 * d["rho_z"] - r * mu * d["w_lap"]
           - r * relax + w * s_r)
    return s_r, s_x, s_z


def state(grid, t):
    """Conservative state U = (ρ, ρvx, ρvz) of the exact fields at the cell centres."""
    X, Z = np.meshgrid(grid.x, grid.z)
    d = exact(X, Z, t, grid.width, grid.height)
    return np.stack([d["rho"], d["rho"] * d["u"], d["rho"] * d["w"]])


def run(model, n, integrator="explicit", t_end=0.5, cfl=0.3, backend="numba", source_model=None):
    """Integrate the manufactured problem on an n × n grid to t_end; returns (L1 errors of ρ, vx, vz), info.

    `source_model` (default: `model`) is the model whose equations the source is built from.
    """
    src = source_model or model
    from granconv.fields import Grid
    from continuum.fv.integrators import make_integrator
    from continuum.fv.scheme import Scheme

    W = H = 1.0
    grid = Grid(W, H, n, n)
    scheme = Scheme(model, grid, periodic=False, backend=backend)
    X, Z = np.meshgrid(grid.x, grid.z)

    def forcing(t, U, out):
        s_r, s_x, s_z = sources(src, X, Z, t, W, H)
        out[0] += s_r
        out[1] += s_x
        out[2] += s_z

    scheme.forcing = forcing
    stepper = make_integrator(integrator, scheme, cfl=cfl)
    U = state(grid, 0.0)
    rate, *_ = scheme.scan(U)
    # a fixed step from the initial advective rate (with a margin), so dt ∝ h exactly
    adv, visc = stepper.limits(rate * 1.5)
    nsteps = int(math.ceil(t_end / min(adv, visc)))
    dt = t_end / nsteps
    t = 0.0
    for _ in range(nsteps):
        U = stepper.step(U, t, dt)
        t += dt
    Ue = state(grid, t_end)
    r, re = U[0], Ue[0]
    err = [np.mean(np.abs(r - re)), np.mean(np.abs(U[1] / r - Ue[1] / re)), np.mean(np.abs(U[2] / r - Ue[2] / re))]
    return np.array(err), dict(steps=nsteps, dt=dt)


def orders(errs: list[np.ndarray]) -> np.ndarray:
    """Observed orders log2(e_h / e_{h/2}) between successive grid doublings (rows) per variable."""
    e = np.array(errs)
    return np.log2(e[:-1] / e[1:])
