"""Model C: kinetic-theory granular hydrodynamics of inelastic hard disks (2D), in the box frame.

Mass, momentum and granular temperature, with no free constant beyond the grains' own
(restitution e, wall restitution e_w, diameter σ; all from the case's [grains] table):

    ∂t ρ   + ∇·(ρv)                         = 0
    ∂t ρv  + ∇·(ρv⊗v + P I − τ)             = ρ a(t),          a = ẑ(Γ sin t − 1)
    ∂t E   + ∇·((E + P)v − τ·v + q)         = ρ v·a(t) − D,     E = ρ(T + |v|²/2)

T is the granular temperature per unit mass and per degree of freedom (2D: internal energy
per unit mass = T), τ = μ(∇v + ∇vᵀ − (∇·v)I) + λ(∇·v)I, q = −κ∇T. The solver's density ρ is the
case's solid (volume) fraction; the disks' area fraction is ν = kν·ρ (kν from the slab geometry,
`resolve`). Closures (σ = grain diameter, ρ/ν the disks' material density, g0 = χ):

- the contact value g0 of disks with jamming (Torquato, PRE 51, 3170 (1995), his 2D form):
  Henderson's (1975) g0 = (1 − 7ν/16)/(1 − ν)² up to the freezing point ν_f = 0.69, then
  g0(ν_f)(ν_c − ν_f)/(ν_c − ν), diverging at random close packing of disks ν_c = 0.82;
- pressure (Jenkins & Richman, Phys. Fluids 28, 3485 (1985), 2D):  P = ρT[1 + (1 + e)ν g0];
- shear viscosity  μ = (ρ/ν)σ√T·(√π/8)[1/g0 + 2ν + (1 + 8/π)ν² g0],
  bulk viscosity   λ = (ρ/ν)σ√T·(1 + e)ν² g0/√π,
  conductivity     κ = (ρ/ν)σ√T·(√π/2)[1/g0 + 3ν + (9/4 + 4/π)ν² g0]
  (Enskog disks: Gass, J. Chem. Phys. 54, 1898 (1971); Jenkins & Richman 1985; the e-dependences
  of Garzó & Dufty, PRE 59, 5895 (1999) at d = 2 beyond the (1 + e) factors are left out, as in
  Eshuis et al. PRL 104, 038001 (2010) and Shukla & Alam JFM 672, 147 (2011));
- collisional cooling  D = (4/√π)(1 − e²)ν g0 ρ T^{3/2}/σ   (Haff: T = T0/(1 + t/t0)²,
  t0 = 2/(k√T0), k = D/(ρT^{3/2}));
- walls (floor, side walls, lid; all with the grains' wall restitution e_w): no penetration,
  no slip (as models A, B), and an energy flux into the wall q_w = (1 − e_w²) g0 ρ T^{3/2}/√(2π)
  (smooth flat wall, Maxwellian normal velocities; Jenkins, J. Appl. Mech. 59, 120 (1992)).

Energy input from the vibrating plate — the choice: the box frame, as for A and B. The plate is
the floor at rest, the vibration is the uniform pseudo-force ρ a(t); a grain hitting the plate
has the same relative velocity before and after in either frame, so the floor is a dissipative
wall with e_w, and all the energy the plate injects is the work ∫ρ v·a of the pseudo-force on
the bouncing bed, turned into T in the impact fronts (the total-energy form makes the shock
heating exact, Rankine–Hugoniot). Nothing is double counted and no parameter is added.
Alternatives (not implemented): (i) the lab frame with the moving plate (exact too, needs a moving
boundary); (ii) the high-frequency "hot plate" limit used by Eshuis et al. 2010, Shukla & Alam
2011 and Vega Reyes et al. (arXiv:1707.04225): no modulation, a fixed floor with an energy influx
∝ ρ(Aω)²√T (sawtooth/symmetric vibration; Kumaran, JFM 364, 163 (1998)), valid for amplitudes
below a mean free path — not the DEM cases here (A ≈ d); (iii) a floor temperature T_w ∝ (Aω)²
(Bougie et al., PRE 66, 051301 (2002) discuss both against MD).

Regularisation of the near vacuum (stated, not fitted): where the mean free path ℓ ∝ σ/ν exceeds
the box, Navier–Stokes transport is meaningless and its kinematic diffusivities μ/ρ, κ/ρ ∝ 1/ρ
would stop any explicit step; μ and κ are limited harmonically to their values at ℓ = ℓmax
(`mfp_max`, default the box's smaller side): 1/μ' = 1/μ + 1/(√(2/π) ℓmax ρ√T), κ likewise (×4,
the dilute 2D ratio κ/μ). In the bed (ℓ ~ σ) the change is < 1e-2 relative.

The grains' density does not enter (every term is per unit mass); it converts stresses to SI.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granconv.errors import InputError
from granconv.schema import parameter

NAME = "C"
SECTION = "model_c"
TITLE = "model C: granular hydrodynamics of inelastic disks (Enskog closures, temperature equation)"
ENERGY = True  # a fourth conserved variable E = ρ(T + |v|²/2) (see continuum.models.base)
PARAMETERS = {
    "restitution": parameter(None, 0.05, 1.0, optional=True, units="1",
                             doc="grain-grain restitution e (default: grains.restitution)"),
    "wall_restitution": parameter(None, 0.05, 1.0, optional=True, units="1",
                                  doc="grain-wall restitution e_w (default: grains.wall_restitution)"),
    "diameter": parameter(None, 0.0, 1e6, lo_open=True, optional=True, units="g/ω²",
                          doc="grain diameter σ in paper units (default: grains.diameter_mm)"),
    "area_fraction_per_density": parameter(None, 0.0, 10.0, lo_open=True, optional=True, units="1",
                                           doc="disk area fraction ν per solid fraction ρ (default: slab geometry)"),
    "mfp_max": parameter(None, 0.0, 1e9, lo_open=True, optional=True, units="g/ω²",
                         doc="mean free path beyond which transport is limited (default: smaller box side)"),
    "T_initial": parameter(None, 0.0, 1e6, lo_open=True, optional=True, units="(g/ω)²",
                           doc="temperature of the initial bed at rest (default: Γ²/2, 1 at Γ = 0)"),
}

# indices into the parameter array p
E, EW, SIGMA, KNU, LCAP = 0, 1, 2, 3, 4
SQRT_PI = math.sqrt(math.pi)
NU_F, NU_C = 0.69, 0.82  # disks: freezing and random close packing (Torquato 1995)
G0_F = (1.0 - 7.0 / 16.0 * NU_F) / ((1.0 - NU_F) * (1.0 - NU_F))  # Henderson's g0 at ν_f


def area_fraction_per_density(case: dict) -> float:
    """ν/ρ: a monolayer of spheres in a gap G has disk area fraction (3G/2d)(1 + s²/3)/(1 + s²) per
    solid fraction (the mean disk area over the mean sphere volume); a thicker slab is taken as 1."""
    g, gap = case["grains"], case["box"]["gap_mm"]
    d, s = g["diameter_mm"], g["size_spread"]
    if gap >= 2 * d * (1 + s):
        return 1.0
    return 1.5 * gap / d * (1 + s * s / 3) / (1 + s * s)


def resolve(values: dict, case: dict) -> dict:
    """Defaults from the case: the grains' restitutions and diameter, the slab geometry, the box."""
    g, d = case.get("grains", {}), case.get("derived", {})
    out = dict(values)
    if out["restitution"] is None:
        out["restitution"] = g.get("restitution", 0.9)
    if out["wall_restitution"] is None:
        out["wall_restitution"] = g.get("wall_restitution", 0.9)
    if out["diameter"] is None:
        out["diameter"] = g.get("diameter_mm", 1.0) * 1e-3 / d.get("unit_length_m", 1.0)
    if out["area_fraction_per_density"] is None:
        out["area_fraction_per_density"] = area_fraction_per_density(case) if "box" in case else 1.0
    if out["mfp_max"] is None:
        out["mfp_max"] = min(d.get("continuum_width", 1.0), d.get("continuum_height", 1.0))
    if out["T_initial"] is None:
        gamma = float(case.get("drive", {}).get("gamma", 0.0))
        out["T_initial"] = 0.5 * gamma * gamma if gamma > 0 else 1.0
    return {k: float(v) for k, v in out.items()}


def eos_parameters(values: dict) -> np.ndarray:
    """[e, e_w, σ, ν/ρ, √(2/π)·ℓmax] (indices E, EW, SIGMA, KNU, LCAP)."""
    return np.array([values["restitution"], values["wall_restitution"], values["diameter"],
                     values["area_fraction_per_density"], math.sqrt(2 / math.pi) * values["mfp_max"]],
                    dtype=np.float64)


def viscosity(values: dict) -> tuple[float, float]:
    """No constant viscosity: μ, λ, κ depend on the state (`transport`)."""
    return 0.0, 0.0


def body_force(t: float, gamma: float) -> tuple[float, float]:
    """Box frame: gravity plus the vibration, Γ sin t − 1 (as models A)."""
    return 0.0, gamma * math.sin(t) - 1.0


def rho_max(values: dict) -> float:
    """Random close packing of the law: ν = ν_c (g0 diverges)."""
    return NU_C / values["area_fraction_per_density"]


def resolution(model, width: float, height: float) -> tuple[int, int]:
    """`--grid auto`: the case's own continuum grid (nothing is fitted, so no fitted viscosity sets a
    Stokes layer; the case's grid is the coarse-graining's, and the fields are compared cell by cell)."""
    c = model.case["continuum"]
    return int(c["nx"]), int(c["nz"])


def initial_temperature(values: dict) -> float:
    return values["T_initial"]


def temperature_floor(values: dict) -> float:
    """The scheme keeps T ≥ 1e-6 T_initial (a numerical floor; the energy it adds is reported)."""
    return 1e-6 * values["T_initial"]


@numba.njit(cache=True)
def g0(nu):
    """Contact value of disks: Henderson's up to ν_f, then ∝ 1/(ν_c − ν) (Torquato 1995); branch-free,
    so that it takes arrays as well as numbers: H(min(ν, ν_f))·(ν_c − ν_f)/(ν_c − max(ν, ν_f))."""
    lo = np.minimum(nu, NU_F)
    return (1.0 - 7.0 / 16.0 * lo) / ((1.0 - lo) * (1.0 - lo)) * (NU_C - NU_F) / (NU_C - np.maximum(nu, NU_F))


@numba.njit(cache=True)
def g0_slope(nu):
    """dg0/dν: (2 − 7/16 − 7ν/16)/(1 − ν)³ below ν_f, g0(ν_f)(ν_c − ν_f)/(ν_c − ν)² above."""
    below = (nu <= NU_F) * 1.0
    lo, hi = np.minimum(nu, NU_F), np.maximum(nu, NU_F)
    return (below * (2.0 - 7.0 / 16.0 - 7.0 / 16.0 * lo) / ((1.0 - lo) * (1.0 - lo) * (1.0 - lo))
            + (1.0 - below) * G0_F * (NU_C - NU_F) / ((NU_C - hi) * (NU_C - hi)))


@numba.njit(cache=True)
def pressure_slope(rho, T, p):
    """∂P/∂ρ at fixed T = T[Z + (1 + e)ν(g0 + ν g0')], Z = 1 + (1 + e)ν g0."""
    nu = p[KNU] * rho
    g = g0(nu)
    z = 1.0 + (1.0 + p[E]) * nu * g
    return T * (z + (1.0 + p[E]) * nu * (g + nu * g0_slope(nu)))


@numba.njit(cache=True)
def eos(rho, T, p):
    """(P, c²): P = ρT[1 + (1 + e)ν g0(ν)], c² = ∂P/∂ρ|_T + T Z² (the adiabatic sound speed, c_v = 1)."""
    nu = p[KNU] * rho
    g = g0(nu)
    z = 1.0 + (1.0 + p[E]) * nu * g
    c2 = T * (z + (1.0 + p[E]) * nu * (g + nu * g0_slope(nu)) + z * z)
    return rho * T * z, c2


@numba.njit(cache=True)
def transport(rho, T, p):
    """(μ, λ, κ): shear and bulk viscosity, conductivity (Enskog disks, mean free path limited)."""
    nu = p[KNU] * rho
    g = g0(nu)
    s = np.sqrt(T)
    scale = p[SIGMA] * s / p[KNU]  # (ρ/ν) σ √T
    mu = scale * (SQRT_PI / 8.0) * (1.0 / g + 2.0 * nu + (1.0 + 8.0 / math.pi) * nu * nu * g)
    lam = scale * (1.0 + p[E]) * nu * nu * g / SQRT_PI
    kap = scale * (SQRT_PI / 2.0) * (1.0 / g + 3.0 * nu + (9.0 / 4.0 + 4.0 / math.pi) * nu * nu * g)
    cap = p[LCAP] * rho * s  # ρ√T·√(2/π)ℓmax: the dilute μ at ℓ = ℓmax
    mu = mu * cap / (mu + cap)
    kap = kap * 4.0 * cap / (kap + 4.0 * cap)
    return mu, lam, kap


@numba.njit(cache=True)
def cooling(rho, T, p):
    """Collisional dissipation D = (4/√π)(1 − e²) ν g0 ρ T^{3/2}/σ (energy per area and time)."""
    nu = p[KNU] * rho
    return 4.0 / SQRT_PI * (1.0 - p[E] * p[E]) * nu * g0(nu) * rho * T * np.sqrt(T) / p[SIGMA]


@numba.njit(cache=True)
def wall_loss(rho, T, p):
    """Energy flux into a wall, (1 − e_w²) g0 ρ T^{3/2}/√(2π) (wall-face density and temperature)."""
    return (1.0 - p[EW] * p[EW]) * g0(p[KNU] * rho) * rho * T * np.sqrt(T) / math.sqrt(2.0 * math.pi)


def haff_time(rho: float, T0: float, values: dict) -> float:
    """t0 of Haff's law T = T0/(1 + t/t0)² for a homogeneous gas at ρ, T0: t0 = 2/(k√T0)."""
    k = cooling.py_func(rho, 1.0, eos_parameters(values)) / rho
    return 2.0 / (k * math.sqrt(T0))


def check_initial(rho: np.ndarray, values: dict) -> None:
    top = float(np.max(rho)) * values["area_fraction_per_density"]
    if top >= NU_C:
        raise InputError(f"{SECTION}.T_initial = {values['T_initial']:g} is invalid for this fill: the bed at rest "
                         f"reaches area fraction {top:.4g} >= {NU_C}; allowed: a larger T_initial")
