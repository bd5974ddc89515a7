"""Model A (Hayakawa & Hong), in the box frame and the paper's units:

    ∂t ρ + ∇·(ρv) = 0
    ∂t v + (v·∇)v = ẑ(Γ sin t − 1) − ∇P/ρ + (1/R)[∇²v + χ∇(∇·v)],   P = Tρ/(1 − bρ)

The one declaration of model A: its parameters live in the case's [continuum] table
(continuum.T, .R, .chi, .b; the drive Γ is drive.gamma).
"""
from __future__ import annotations

import math

import numpy as np

from granconv.errors import InputError
from granconv.schema import parameter, invalid

from continuum.models.base import law

NAME = "A"
SECTION = "continuum"
TITLE = "model A: isothermal excluded-volume gas, P = Tρ/(1 − bρ)"
PARAMETERS = {
    "T": parameter(10.0, 0.0, 1e6, lo_open=True, units="(g/ω)²", doc="model A temperature (g/ω)²",
                   fitted=True, role="pressure"),
    "R": parameter(10.0, 0.0, 1e9, lo_open=True, units="1", doc="model A Reynolds number g²/(ω³ν)",
                   fitted=True, role="inverse_viscosity"),
    "chi": parameter(0.0, 0.0, 100.0, units="1", doc="bulk-viscosity factor χ", role="bulk_ratio"),
    "b": parameter(0.0, 0.0, 100.0, units="1", doc="excluded-volume constant of P = Tρ/(1 − bρ)",
                   fit_range=lambda rho_data_max: (0.0, 0.95 / max(rho_data_max, 1e-9))),  # keeps bρ < 1
}


@law
def eos(rho, params):
    """P = T ρ / (1 − b ρ), c² = dP/dρ = T / (1 − b ρ)²  (params = [T, b])."""
    q = 1.0 / (1.0 - params[1] * rho)
    return params[0] * rho * q, params[0] * q * q


def eos_parameters(values: dict) -> np.ndarray:
    return np.array([values["T"], values["b"]], dtype=np.float64)


def viscosity(values: dict) -> tuple[float, float]:
    """(ν, χ) of the viscous term ν[∇²v + χ∇(∇·v)]."""
    return 1.0 / values["R"], values["chi"]


def body_force(t: float, gamma: float) -> tuple[float, float]:
    """Acceleration (ax, az) in the box frame: gravity plus the vibration, Γ sin t − 1."""
    return 0.0, gamma * math.sin(t) - 1.0


def rho_max(values: dict) -> float:
    """The density at which the pressure diverges, 1/b."""
    return 1.0 / values["b"] if values["b"] > 0 else math.inf


def check_case(values: dict, case: dict) -> None:
    """The mean density must stay below 1/b."""
    mean = case["derived"]["mean_density"]
    if values["b"] * mean >= 1:
        raise invalid(f"{SECTION}.b", values["b"], why=f"allowed: b * mean_density < 1 (mean_density = {mean:.4g})")


def check_initial(rho: np.ndarray, values: dict) -> None:
    """The initial (hydrostatic) density must stay below 1/b."""
    top = float(np.max(rho))
    b = values["b"]
    if b * top >= 1:
        raise InputError(f"{SECTION}.b = {b:g} is invalid: b * rho_max = {b * top:.4g} in the "
                         f"initial (hydrostatic) state; allowed: b < {1 / top:.4g}")
