"""Model B (Hayakawa & Hong), in the box frame and the paper's units (ω = 1, so sin(ωt) = sin t):

    ∂t ρ + ∇·(ρv) = 0
    ∂t vx + (v·∇)vx = −(c0²/ρ) ∂x ρ + μ ∇²vx
    ∂t vz + (v·∇)vz = (V(ρ,t) − vz)/τ − (c0²/ρ) ∂z ρ + μ ∇²vz
    V(ρ,t) = V0(ρ)(−1 + Γ sin t),   V0(ρ) = (ρc − ρ)^β θ(ρc − ρ),   0 < β ≤ 1.

On the generic solver: pressure P = c0² ρ (the isothermal law with T = c0², b = 0),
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

Parameters: model_b.c0_sq (default continuum.T), model_b.mu (default 1/continuum.R),
model_b.tau, .rho_c, .beta and drive.gamma. `tau = inf` (only from Python, not TOML)
switches the relaxation off exactly: model B then is model A without body force.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granconv.errors import InputError

from continuum.models.base import ModelBase, eos_isothermal


@numba.njit(cache=True)
def _relax_vz(rho, vz, rho_c, beta, a, gain):
    """vz ← a·vz + V0(ρ)·gain in place, V0 = max(ρc − ρ, 0)^β (2D arrays).

    β = 1/2 and β = 1 take sqrt / identity instead of the (several times slower) general power.
    """
    nz, nx = rho.shape
    mode = 1 if beta == 0.5 else (2 if beta == 1.0 else 0)
    for k in range(nz):
        for i in range(nx):
            d = rho_c - rho[k, i]
            if d > 0.0:
                if mode == 1:
                    v0 = math.sqrt(d)
                elif mode == 2:
                    v0 = d
                else:
                    v0 = d**beta
            else:
                v0 = 0.0
            vz[k, i] = a * vz[k, i] + v0 * gain


def relax_factors(t: float, h: float, tau: float, gamma: float) -> tuple[float, float]:
    """(a, gain) with vz(t+h) = a vz(t) + V0 gain the exact solution at frozen ρ.

    a = e^{−h/τ}; gain = −(1 − a) + Γ I with I = y_p(t+h) − a y_p(t), where
    y_p(s) = (sin s − τ cos s)/(1 + τ²) solves τ y' = sin s − y. Written as
    [y_p(t+h) − y_p(t)] + (1 − a) y_p(t) with the difference in product form, so
    large τ (I ≈ h sin t / τ) loses no digits to cancellation.
    """
    if math.isinf(tau):
        return 1.0, 0.0
    x = h / tau
    one_minus_a = -math.expm1(-x)
    a = 1.0 - one_minus_a
    s2 = 2.0 * math.sin(0.5 * h)
    tm = t + 0.5 * h
    q = 1.0 + tau * tau
    dyp = s2 * (math.cos(tm) + tau * math.sin(tm)) / q
    yp0 = (math.sin(t) - tau * math.cos(t)) / q
    integral = dyp + one_minus_a * yp0
    return a, -one_minus_a + gamma * integral


class Model(ModelBase):
    name = "B"
    eos = staticmethod(eos_isothermal)
    has_relax = True

    def __init__(self, case: dict):
        super().__init__(case)
        mb, d = case["model_b"], case["derived"]
        self.c0_sq = float(d["c0_sq"] if mb.get("c0_sq") is None else mb["c0_sq"])
        self.mu = float(d["mu"] if mb.get("mu") is None else mb["mu"])
        self.tau, self.rho_c, self.beta = float(mb["tau"]), float(mb["rho_c"]), float(mb["beta"])
        self.gamma = float(case["drive"]["gamma"])
        if not self.c0_sq > 0:
            raise InputError(f"model_b.c0_sq = {self.c0_sq!r} is invalid; allowed: c0_sq > 0")
        if not self.mu >= 0:
            raise InputError(f"model_b.mu = {self.mu!r} is invalid; allowed: mu >= 0")
        if not self.tau > 0:
            raise InputError(f"model_b.tau = {self.tau!r} is invalid; allowed: tau > 0")
        if not self.rho_c > 0:
            raise InputError(f"model_b.rho_c = {self.rho_c!r} is invalid; allowed: rho_c > 0")
        if not 0 < self.beta <= 1:
            raise InputError(f"model_b.beta = {self.beta!r} is invalid; allowed: 0 < beta <= 1")
        if not self.gamma >= 0:
            raise InputError(f"drive.gamma = {self.gamma!r} is invalid; allowed: gamma >= 0")
        self.eos_params = np.array([self.c0_sq, 0.0])
        self.nu = self.mu
        self.chi = 0.0
        self.rho_max = math.inf

    # -- physics -------------------------------------------------------------------
    def V0(self, rho):
        """V0(ρ) = (ρc − ρ)^β θ(ρc − ρ); exactly 0 at and above ρc."""
        return np.maximum(self.rho_c - np.asarray(rho, float), 0.0) ** self.beta

    def V(self, rho, t: float):
        return self.V0(rho) * (-1.0 + self.gamma * math.sin(t))

    def body_force(self, t: float) -> tuple[float, float]:
        return 0.0, 0.0

    def rest_acceleration(self, rho):
        """At rest at t = 0 (sin 0 = 0): vz' = V(ρ, 0)/τ = −V0(ρ)/τ balances −(c0²/ρ)∂zρ."""
        return -self.V0(rho) / self.tau

    def relax(self, rho, vx, vz, t: float, h: float) -> None:
        """Exact update of vz over [t, t+h] for dvz/ds = (V(ρ, s) − vz)/τ at frozen ρ (vx unchanged)."""
        a, gain = relax_factors(float(t), float(h), self.tau, self.gamma)
        if a == 1.0 and gain == 0.0:
            return
        _relax_vz(rho, vz, self.rho_c, self.beta, a, gain)

    def check_initial(self, rho: np.ndarray) -> None:
        lo = float(np.min(rho))
        if lo >= self.rho_c:
            raise InputError(f"model_b.rho_c = {self.rho_c:g} is invalid for this fill: the initial density is "
                             f">= rho_c everywhere (min {lo:.4g}), the bed is locked; allowed: rho_c > {lo:.4g} "
                             f"or a smaller mean density")

    def describe(self) -> dict:
        return {**super().describe(), "c0_sq": self.c0_sq, "mu": self.mu, "tau": self.tau,
                "rho_c": self.rho_c, "beta": self.beta, "gamma": self.gamma}
