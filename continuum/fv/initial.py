"""Initial state: the bed at rest in hydrostatic balance (before the drive starts), given mass.

Solves dP(ρ)/dz = ρ a_rest(ρ) (model's pressure law — isothermal at the initial temperature for a
model with an energy equation — and rest acceleration) on a fine
grid, shoots on ρ(0) so that the mean over the box equals the case's mean density,
and takes cell averages. An optional smooth perturbation (deterministic, seeded)
breaks the symmetry for roll-onset runs; the mean is kept exactly.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from granconv.errors import InputError


def hydrostatic_profile(model, height: float, mean_density: float, nfine: int = 4001):
    """(z, ρ(z)) on a fine grid with ∫ρ dz / H = mean_density."""
    z = np.linspace(0.0, height, nfine)

    def shoot(r0):
        # integrate ln ρ (d ln ρ/dz = a_rest/c²): stays positive however thin the gas gets
        # above a dense bed (integrating ρ itself undershoots to ρ < 0 there)
        def f(_z, y):
            rho = math.exp(min(y[0], 700.0))  # exp(>709) overflows; a density that large already failed
            c2 = model.rest_c2(rho)
            return [float(model.rest_acceleration(rho)) / c2]

        sol = solve_ivp(f, (0.0, height), [math.log(r0)], t_eval=z, rtol=1e-11, atol=1e-12, method="DOP853")
        if not sol.success or sol.y.shape[1] != nfine:
            return None
        return np.exp(sol.y[0])

    def mean_minus(r0):
        try:
            prof = shoot(r0)
        except (ArithmeticError, ValueError):
            prof = None
        if prof is None:
            return 1.0
        return np.trapezoid(prof, z) / height - mean_density

    hi = min(model.rho_max * (1 - 1e-12), 1e6) if math.isfinite(model.rho_max) else mean_density * 1e6
    lo = mean_density * 1e-9
    if mean_minus(hi) < 0:
        raise InputError(f"continuum.mean_density = {mean_density:.4g} cannot be held at rest below the "
                         f"pressure law's limit rho_max = {model.rho_max:.4g}; allowed: a smaller mean density or b")
    with np.errstate(all="ignore"):
        try:
            r0 = brentq(mean_minus, lo, hi, xtol=1e-15, rtol=1e-14, maxiter=200)
            prof = shoot(r0)
        except (ArithmeticError, ValueError, RuntimeError):  # overflow, no sign change, no convergence
            prof = None
    if prof is None or not np.all(np.isfinite(prof)) or not np.all(prof > 0):
        raise no_rest_state(model, height, mean_density)
    return z, prof


def no_rest_state(model, height: float, mean_density: float) -> InputError:
    """The one line for parameters whose bed at rest overflows or has no solution (e.g. T = 1e-300, tau = 1e-9)."""
    vals = getattr(model, "values", None) or {}
    shown = ", ".join(f"{k} = {v:.4g}" for k, v in vals.items() if isinstance(v, (int, float)))
    name = getattr(model, "name", "")
    return InputError(f"model {name} ({shown}): no bed at rest of mean density {mean_density:.4g} in a box "
                      f"{height:.4g} high (the hydrostatic profile overflows or has no solution); allowed: "
                      "parameters whose pressure holds the bed up (a larger temperature or sound speed, a "
                      "longer relaxation time)")


def cell_averages(z: np.ndarray, prof: np.ndarray, nz: int, height: float) -> np.ndarray:
    """Average a fine, positive profile over nz uniform cells.

    Gauss-Legendre (8 points per cell) on the log-linear interpolant: stays positive and
    keeps its relative accuracy in the near-vacuum above a dense bed, where differences of
    a cumulative integral would cancel to exactly zero.
    """
    xg, wg = np.polynomial.legendre.leggauss(8)
    edges = np.linspace(0.0, height, nz + 1)
    mid, half = 0.5 * (edges[1:] + edges[:-1]), 0.5 * np.diff(edges)
    pts = mid[:, None] + half[:, None] * xg[None, :]
    vals = np.exp(np.interp(pts, z, np.log(prof)))
    return (vals * wg[None, :]).sum(axis=1) / 2.0


def check_scale_height(col: np.ndarray, grid, key: str = "continuum.nz") -> None:
    """The grid must resolve the hydrostatic scale height (density falling by less than e² per cell).

    With coarser cells the bed at rest sits in one or two cells and the vacuum above it
    is not represented: the run would be meaningless (or hit ρ = 0) from the first step.
    """
    ratio = col[:-1] / col[1:]
    worst = float(np.max(ratio)) if col.size > 1 else 1.0
    if worst > math.exp(2.0):
        per_cell = math.log(worst)
        need = math.ceil(grid.nz * per_cell / 2.0)
        raise InputError(f"{key} = {grid.nz} is too coarse for the hydrostatic scale height "
                         f"(density falls by e^{per_cell:.3g} across one cell); allowed: nz >= {need}")


def perturbation(grid, amplitude: float, seed: int = 12345, periodic: bool = False) -> np.ndarray:
    """A smooth relative density perturbation: a few random low modes, max |δ| = amplitude.

    Modes are cos(kπx/W) across a walled box and cos(2kπx/W) (periodic) across a periodic one."""
    if amplitude == 0.0:
        return np.zeros((grid.nz, grid.nx))
    rng = np.random.default_rng(seed)
    X, Z = np.meshgrid(grid.x / grid.width, grid.z / grid.height)
    d = np.zeros_like(X)
    for kx in range(1, 5):
        for kz in range(1, 4):
            a, ph, pz = rng.normal(), rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi)
            d += a * np.cos((2 if periodic else 1) * np.pi * kx * X + ph) * np.cos(np.pi * kz * Z + pz)
    return amplitude * d / np.max(np.abs(d))


def initial_state(model, grid, mean_density: float, amplitude: float = 0.0, periodic: bool = False) -> np.ndarray:
    """U0 = (ρ, 0, 0) at rest, hydrostatic, with the exact mean density (and E = ρT0 with an energy equation)."""
    z, prof = hydrostatic_profile(model, grid.height, mean_density)
    col = cell_averages(z, prof, grid.nz, grid.height)
    check_scale_height(col, grid)
    rho = np.repeat(col[:, None], grid.nx, axis=1)
    rho = rho * (1.0 + perturbation(grid, amplitude, periodic=periodic))
    rho *= mean_density / rho.mean()
    model.check_initial(rho)
    U = np.zeros((model.nvar, grid.nz, grid.nx))
    U[0] = rho
    if model.has_energy:  # at rest at the initial temperature: E = ρ(T0 + e_c(ρ))
        U[3] = rho * (model.T_initial + model.cold_energy_of(rho))
    return U
