"""Model B (Hayakawa & Hong), in the box frame and the paper's units (ω = 1, so sin(ωt) = sin t):

    ∂t ρ + ∇·(ρv) = 0
    ∂t vx + (v·∇)vx = −(c0²/ρ) ∂x ρ + μ ∇²vx
    ∂t vz + (v·∇)vz = (V(ρ,t) − vz)/τ − (c0²/ρ) ∂z ρ + μ ∇²vz
    V(ρ,t) = V0(ρ)(−1 + Γ sin t),   V0(ρ) = (ρc − ρ)^β θ(ρc − ρ),   0 < β ≤ 1.

On the generic solver: pressure P = c0² ρ (model A's law with T = c0², b = 0),
viscosity ν = μ with χ = 0, NO body force (the drive enters only through V/τ), and
the relaxation term as the stiff local source `relax`: at frozen ρ the sub-problem
dvz/ds = (V0(ρ)(−1 + Γ sin s) − vz)/τ is linear and is solved exactly over the
step, including the time dependence of V:

    vz(t+h) = a vz(t) + V0(ρ)[−(1 − a) + Γ I(t, h)],   a = e^{−h/τ},
    I(t, h) = (1/τ) ∫_t^{t+h} e^{−(t+h−s)/τ} sin s ds,

so the update is unconditionally stable (|a| ≤ 1, vz is pulled towards values
bounded by ρc^β(1+Γ)) and the step never shrinks with τ. V0 needs no derivative,
so the singular dV0/dρ at ρc (β < 1) never enters the scheme; the kink is
evaluated as max(ρc − ρ, 0)^β, exactly 0 for ρ ≥ ρc ("locking").

The one declaration of model B: parameters in the case's [model_b] table (c0_sq defaults
to continuum.T, mu to 1/continuum.R). `tau = inf` (only from Python, not TOML)
switches the relaxation off exactly: model B then is model A without body force.
"""
from __future__ import annotations

import math

import numpy as np

from granconv.errors import InputError
from granconv.schema import parameter

from continuum.models.base import law
from continuum.models.model_a import eos  # P = c0² ρ is model A's law with T = c0², b = 0

NAME = "B"
SECTION = "model_b"
TITLE = "model B: isothermal gas relaxing to the drive velocity V(ρ, t) on a time τ"
PARAMETERS = {
    "c0_sq": parameter(None, 0.0, 1e6, lo_open=True, optional=True, units="(g/ω)²",
                       doc="sound speed squared (default: continuum.T)", fitted=True, role="pressure"),
    "mu": parameter(None, 0.0, 1e6, optional=True, units="g²/ω³",
                    doc="kinematic viscosity (default: 1/continuum.R)", fitted=True, role="viscosity"),
    "tau": parameter(1.0, 0.0, 1e9, lo_open=True, units="1/ω", doc="relaxation time of v_z towards V(ρ,t)",
                     fitted=True, role="relaxation_time", inf_ok=True),
    "rho_c": parameter(0.6, 0.0, 1.0, lo_open=True, units="1", doc="locking (close-packed) solid fraction",
                       fit_range=(0.05, 1.0)),
    "beta": parameter(0.5, 0.0, 1.0, lo_open=True, units="1", doc="exponent of V0 = (ρc − ρ)^β",
                      fit_range=(0.05, 1.0)),
}


def resolve(values: dict, case: dict) -> dict:
    """c0_sq and mu not given: model A's T and 1/R."""
    c = case["continuum"]
    return {**values, "c0_sq": float(c["T"] if values["c0_sq"] is None else values["c0_sq"]),
            "mu": float(1.0 / c["R"] if values["mu"] is None else values["mu"])}


def eos_parameters(values: dict) -> np.ndarray:
    return np.array([values["c0_sq"], 0.0], dtype=np.float64)


def viscosity(values: dict) -> tuple[float, float]:
    return values["mu"], 0.0


def relax_parameters(values: dict, gamma: float) -> np.ndarray:
    """The float array `relax` and `relaxation_velocity` take: [τ, Γ, ρc, β]."""
    return np.array([values["tau"], gamma, values["rho_c"], values["beta"]], dtype=np.float64)


@law
def relaxation_velocity(rho, params):
    """V0(ρ) = max(ρc − ρ, 0)^β, scalar or array; exactly 0 at and above ρc. β = 1/2, 1 skip the general power."""
    d = np.maximum(params[2] - rho, 0.0)
    beta = params[3]
    if beta == 0.5:
        return np.sqrt(d)
    if beta == 1.0:
        return d
    return d**beta


@law
def relax_factors(t, h, tau, gamma):
    """(a, gain) with vz(t+h) = a vz(t) + V0 gain the exact solution at frozen ρ.

    a = e^{−h/τ}; gain = −(1 − a) + Γ I with I = y_p(t+h) − a y_p(t), where
    y_p(s) = (sin s − τ cos s)/(1 + τ²) solves τ y' = sin s − y. Written as
    [y_p(t+h) − y_p(t)] + (1 − a) y_p(t) with the difference in product form, so
    large τ (I ≈ h sin t / τ) loses no digits to cancellation.
    """
    if math.isinf(tau):
        return 1.0, 0.0
    one_minus_a = -math.expm1(-h / tau)
    a = 1.0 - one_minus_a
    s2 = 2.0 * math.sin(0.5 * h)
    tm = t + 0.5 * h
    q = 1.0 + tau * tau
    dyp = s2 * (math.cos(tm) + tau * math.sin(tm)) / q
    yp0 = (math.sin(t) - tau * math.cos(t)) / q
    return a, -one_minus_a + gamma * (dyp + one_minus_a * yp0)


@law
def relax_coefficients(t, h, params):
    """c = [a, gain, ρc, β] of the exact update over [t, t+h] (`relax_factors`), for `relax_momentum`:
    computed once per relaxation, not once per row of a fused stage."""
    a, gain = relax_factors(t, h, params[0], params[1])
    c = np.empty(4)
    c[0], c[1], c[2], c[3] = a, gain, params[2], params[3]
    return c


@law
def relax_momentum(rho, mz, c):
    """Exact update of vz = mz/ρ at frozen ρ for dvz/ds = (V(ρ, s) − vz)/τ over the interval of c (from
    `relax_coefficients`): mz ← ρ (a mz/ρ + V0(ρ) gain), in place, on 2D arrays (the grid or one row).

    The β branch is taken once, outside the cell loops (inside them it kept the loop scalar)."""
    a, gain, rc, beta = c[0], c[1], c[2], c[3]
    if a == 1.0 and gain == 0.0:
        return
    nz, nx = rho.shape
    if beta == 0.5:
        for k in range(nz):
            for i in range(nx):
                r = rho[k, i]
                mz[k, i] = r * (a * (mz[k, i] / r) + np.sqrt(np.maximum(rc - r, 0.0)) * gain)
    elif beta == 1.0:
        for k in range(nz):
            for i in range(nx):
                r = rho[k, i]
                mz[k, i] = r * (a * (mz[k, i] / r) + np.maximum(rc - r, 0.0) * gain)
    else:
        for k in range(nz):
            for i in range(nx):
                r = rho[k, i]
                mz[k, i] = r * (a * (mz[k, i] / r) + np.maximum(rc - r, 0.0) ** beta * gain)


def rest_acceleration(rho, values: dict, gamma: float):
    """At rest at t = 0 (sin 0 = 0): vz' = V(ρ, 0)/τ = −V0(ρ)/τ balances −(c0²/ρ)∂zρ."""
    return -relaxation_velocity(np.asarray(rho, float), relax_parameters(values, gamma)) / values["tau"]


def check_initial(rho: np.ndarray, values: dict) -> None:
    lo = float(np.min(rho))
    if lo >= values["rho_c"]:
        raise InputError(f"{SECTION}.rho_c = {values['rho_c']:g} is invalid for this fill: the initial density is "
                         f">= rho_c everywhere (min {lo:.4g}), the bed is locked; allowed: rho_c > {lo:.4g} "
                         f"or a smaller mean density")
