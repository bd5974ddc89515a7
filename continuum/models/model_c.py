"""Model C: kinetic-theory granular hydrodynamics of inelastic hard disks (2D), in the box frame.

Mass, momentum and granular temperature, with no free constant beyond the grains' own
(restitution e, wall restitution e_w, diameter σ; all from the case's [grains] table):

    ∂t ρ   + ∇·(ρv)                         = 0
    ∂t ρv  + ∇·(ρv⊗v + P I − τ)             = ρ a(t),          a = ẑ(Γ sin t − 1)
    ∂t E   + ∇·((E + P)v − τ·v + q)         = ρ v·a(t) − D,     E = ρ(T + e_c(ρ) + |v|²/2)

T is the granular temperature per unit mass and per degree of freedom (2D: internal energy
per unit mass = T), τ = μ(∇v + ∇vᵀ − (∇·v)I) + λ(∇·v)I, q = −κ∇T. The solver's density ρ is the
case's solid (volume) fraction; the disks' area fraction is ν = kν·ρ (kν from the slab geometry,
`resolve`). Closures (σ = grain diameter, ρ/ν the disks' material density, g0 = χ):

- the contact value g0 of disks with jamming (Torquato, PRE 51, 3170 (1995), his 2D form):
  Henderson's (1975) H(ν) = (1 − 7ν/16)/(1 − ν)² up to the freezing point ν_f = 0.69, then
  H(ν_f)(ν_J − ν_f)/(ν_J − ν), his pole moved from the disks' random close packing ν_c = 0.82 to
  the slab's jamming fraction ν_J (below) and softened by the collisional overlap of soft grains
  (`contact_value`; rigid grains keep the pole);
- pressure (Jenkins & Richman, Phys. Fluids 28, 3485 (1985), 2D):  P = ρT[1 + (1 + e)ν g0] + P_c(ρ);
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

Enduring contacts (jammed grains): the elastic pressure of the case's own Hertz contacts (LIGGGHTS'
`gran model hertz`, E* = E/2(1 − ν_p²), R* = d/4), barotropic, P_c = (Z_J/π) K ρ x^{3/2},
x = max(ν − ν_J, 0)/(2ν_J), K = E*/(ρ_s (g/ω)²): the Love–Weber stress of Z_J = 4 contacts per grain
(isostatic frictionless disks) each overlapping by the affine δ/d = x, in the monolayer (ν d/G = 3ρ/2;
p ∝ (ν − ν_J)^{α−1}, α = 5/2, as O'Hern et al., PRE 68, 011306 (2003) find for jammed Hertz spheres).
Its elastic energy per unit mass e_c(ρ) = ∫P_c/ρ² dρ is part of E = ρ(T + e_c + |v|²/2)
(`cold_energy`), so compression work against P_c is stored in the contacts, not turned into T.
ν_J: disks jam at ν_c = 0.82; spheres in a gap G < 2d pushed to opposite walls by each compressed
contact touch at the projected distance √(d² − (G − d)²), so ν_J = ν_c/(1 − ((G − d)/d)²) (0.854 at
G = 1.2d). Rigid hard disks would make g0 diverge at ν_J and with it the sound speed of a cold bed
(c² ∼ P²/T at fixed load, the stall of the model without contacts); soft grains overlap in a
collision at relative normal speed² 2T by δ_T/d = ((5π/16)T/K)^{2/5} (Hertz), i.e. a packing
compression Δν_T = 2ν_J δ_T/d, and the pole's distance ν_J − ν is replaced by the smooth
h + (d + √(d² + h²))/2 with h = Δν_T, d = ν_J − ν (≥ h; → ν_J − ν + h for ν ≪ ν_J): g0 stays finite at
and beyond ν_J, and P_kin = ρT(1 + (1 + e)ν g0) ∝ T^{3/5} vanishes as a jammed bed cools. No constant
is added: E, ν_p, ρ_s, d, G from the case (0 for `contact_modulus`: rigid disks, the former model).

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

The grains' density enters only through the contact stiffness K = E*/(ρ_s (g/ω)²); otherwise every term
is per unit mass, and ρ_s converts stresses to SI.
"""
from __future__ import annotations

import math

import numpy as np

from granconv.errors import InputError
from granconv.schema import parameter

from continuum.models.base import law

NU_F, NU_C = 0.69, 0.82  # disks: freezing and random close packing (Torquato 1995)
NAME = "C"
SECTION = "model_c"
TITLE = "model C: granular hydrodynamics of inelastic disks (Enskog closures, temperature equation)"
ENERGY = True  # a fourth conserved variable E = ρ(T + e_c + |v|²/2) (see continuum.models.base)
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
    "jamming_fraction": parameter(None, NU_F, 1.0, lo_open=True, hi_open=True, optional=True, units="1",
                                  doc="projected area fraction ν_J where the grains jam (default: the slab's, `jamming_fraction`)"),
    "contact_modulus": parameter(None, 0.0, 1e15, optional=True, units="(g/ω)²",
                                 doc="Hertz contact stiffness E*/(ρ_s (g/ω)²) (default: grains.youngs_modulus_pa, "
                                     "poisson_ratio, density_kg_m3; 0: rigid disks, no contact pressure)"),
    "T_initial": parameter(None, 0.0, 1e6, lo_open=True, optional=True, units="(g/ω)²",
                           doc="temperature of the initial bed at rest (default: Γ²/2, 1 at Γ = 0)"),
}

# indices into the parameter array p
E, EW, SIGMA, KNU, LCAP, NUJ, KC, IKC = 0, 1, 2, 3, 4, 5, 6, 7
SQRT_PI = math.sqrt(math.pi)
G0_F = (1.0 - 7.0 / 16.0 * NU_F) / ((1.0 - NU_F) * (1.0 - NU_F))  # Henderson's g0 at ν_f
Z_J = 4.0  # contacts per grain at the isostatic jamming point of frictionless disks (O'Hern et al. 2003)
X_SERIES = 0.025  # below this compression the elastic energy is summed as its series (no cancellation)


def area_fraction_per_density(case: dict) -> float:
    """ν/ρ: a monolayer of spheres in a gap G has disk area fraction (3G/2d)(1 + s²/3)/(1 + s²) per
    solid fraction (the mean disk area over the mean sphere volume); a thicker slab is taken as 1."""
    g, gap = case["grains"], case["box"]["gap_mm"]
    d, s = g["diameter_mm"], g["size_spread"]
    if gap >= 2 * d * (1 + s):
        return 1.0
    return 1.5 * gap / d * (1 + s * s / 3) / (1 + s * s)


def jamming_fraction(case: dict) -> float:
    """ν_J of the slab in projection: disks jam at ν_c; spheres in a gap G < 2d jam with each compressed
    contact pushed to opposite walls, at the projected distance √(d² − (G − d)²): ν_J = ν_c/(1 − ((G − d)/d)²)."""
    if "box" not in case or area_fraction_per_density(case) == 1.0:
        return NU_C
    w = case["box"]["gap_mm"] / case["grains"]["diameter_mm"] - 1.0
    return NU_C / (1.0 - w * w)


def contact_modulus(case: dict) -> float:
    """K = E*/(ρ_s (g/ω)²), E* = E/(2(1 − ν_p²)): the Hertz contact of two equal grains in paper units
    (0 without grains in the case: rigid disks)."""
    g, d = case.get("grains", {}), case.get("derived", {})
    if "youngs_modulus_pa" not in g or "unit_velocity_m_per_s" not in d:
        return 0.0
    e_star = g["youngs_modulus_pa"] / (2.0 * (1.0 - g["poisson_ratio"] ** 2))
    return e_star / (g["density_kg_m3"] * d["unit_velocity_m_per_s"] ** 2)


def resolve(values: dict, case: dict) -> dict:
    """Defaults from the case: the grains' restitutions, diameter and stiffness, the slab geometry, the box."""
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
    if out["jamming_fraction"] is None:
        out["jamming_fraction"] = jamming_fraction(case)
    if out["contact_modulus"] is None:
        out["contact_modulus"] = contact_modulus(case)
    return {k: float(v) for k, v in out.items()}


def eos_parameters(values: dict) -> np.ndarray:
    """[e, e_w, σ, ν/ρ, √(2/π)·ℓmax, ν_J, K, 1/K] (indices E … IKC; 1/K = 0 for rigid grains)."""
    k = values["contact_modulus"]
    return np.array([values["restitution"], values["wall_restitution"], values["diameter"],
                     values["area_fraction_per_density"], math.sqrt(2 / math.pi) * values["mfp_max"],
                     values["jamming_fraction"], k, 1.0 / k if k > 0 else 0.0], dtype=np.float64)


def viscosity(values: dict) -> tuple[float, float]:
    """No constant viscosity: μ, λ, κ depend on the state (`transport`)."""
    return 0.0, 0.0


def body_force(t: float, gamma: float) -> tuple[float, float]:
    """Box frame: gravity plus the vibration, Γ sin t − 1 (as models A)."""
    return 0.0, gamma * math.sin(t) - 1.0


def rho_max(values: dict) -> float:
    """Rigid grains: the jamming fraction (g0 diverges there); soft grains: a projected area fraction of 1."""
    top = values["jamming_fraction"] if values["contact_modulus"] == 0.0 else 1.0
    return top / values["area_fraction_per_density"]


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


@law
def soft_gap(T, p):
    """Δν_T = 2ν_J·δ_T/d, δ_T/d = ((5π/16) T/K)^{2/5}: the Hertz overlap of a collision at relative normal
    speed² 2T, as a compression of the packing (affine, δ/d = Δν/2ν_J); 0 for rigid grains (1/K = 0)."""
    return 2.0 * p[NUJ] * (5.0 * math.pi / 16.0 * np.maximum(T, 0.0) * p[IKC]) ** 0.4


@law
def contact_value(nu, T, p):
    """(g0, ∂g0/∂ν, T ∂g0/∂T): Henderson's H(ν) up to ν_f, then Torquato's pole at the slab's ν_J, softened by
    the collisional overlap h = `soft_gap`: H(ν_f)·D(ν_f)/D(ν), D = h + (d + √(d² + h²))/2, d = ν_J − ν,
    written as h + max(d, 0) + s, s = h²/2(√(d² + h²) + |d|), so that rigid grains (h = 0) get Torquato's
    pole bit for bit. Branch-free (numbers and arrays)."""
    lo, hi = np.minimum(nu, NU_F), np.maximum(nu, NU_F)
    below = (nu <= NU_F) * 1.0
    h = soft_gap(T, p)
    a, d = p[NUJ] - NU_F, p[NUJ] - hi
    ra, rd = np.sqrt(a * a + h * h), np.sqrt(d * d + h * h)
    sa, sd = 0.5 * h * h / (ra + a), 0.5 * h * h / np.maximum(rd + np.abs(d), 1e-300)
    num, den = a + h + sa, np.maximum(d, 0.0) + h + sd
    hen = (1.0 - 7.0 / 16.0 * lo) / ((1.0 - lo) * (1.0 - lo))
    g = hen * num / den
    pos = (d >= 0.0) * 1.0
    q = sd / np.maximum(rd, 1e-300)
    dden = pos * (1.0 - q) + (1.0 - pos) * q  # −∂D/∂ν = (1 + d/√(d² + h²))/2
    slope = (below * (2.0 - 7.0 / 16.0 - 7.0 / 16.0 * lo) / ((1.0 - lo) * (1.0 - lo) * (1.0 - lo))
             + (1.0 - below) * G0_F * num * dden / (den * den))
    dh = 0.4 * h  # T dh/dT
    t_slope = g * dh * ((1.0 + 0.5 * h / ra) / num - (1.0 + 0.5 * h / np.maximum(rd, 1e-300)) / den)
    return g, slope, t_slope


@law
def g0(nu, T, p):
    """Contact value of the grains (see `contact_value`)."""
    return contact_value(nu, T, p)[0]


@law
def contact_pressure(rho, p):
    """(P_c, dP_c/dρ): the elastic pressure of jammed Hertz grains, P_c = (Z_J/π) K ρ x^{3/2},
    x = max(ν − ν_J, 0)/(2ν_J) (the affine overlap δ/d of the compressed slab; see the module notes)."""
    x = np.maximum(p[KNU] * rho - p[NUJ], 0.0) / (2.0 * p[NUJ])
    s = np.sqrt(x)
    a = Z_J / math.pi * p[KC]
    return a * rho * x * s, a * (x * s + 1.5 * rho * s * p[KNU] / (2.0 * p[NUJ]))


@law
def cold_energy(rho, p):
    """Elastic energy per unit mass e_c(ρ) = ∫ P_c/ρ² dρ from ν_J: with A = (Z_J/π)K, x as `contact_pressure`,
    e_c = A[(2/3)x^{3/2} − √x + arctan(√(2x))/√2] = 2A x^{5/2} Σ_k (−2x)^k/(k + 5/2) (the series below X_SERIES)."""
    x = np.maximum(p[KNU] * rho - p[NUJ], 0.0) / (2.0 * p[NUJ])
    a = Z_J / math.pi * p[KC]
    xs, xc = np.minimum(x, X_SERIES), np.maximum(x, X_SERIES)
    total = 0.0 * xs
    term = 1.0 + 0.0 * xs
    for k in range(12):
        total = total + term / (k + 2.5)
        term = term * (-2.0 * xs)
    series = 2.0 * a * xs * xs * np.sqrt(xs) * total
    sc = np.sqrt(xc)
    closed = a * (2.0 / 3.0 * xc * sc - sc + np.arctan(math.sqrt(2.0) * sc) / math.sqrt(2.0))
    use = (x < X_SERIES) * 1.0
    return use * series + (1.0 - use) * closed


@law
def pressure_slope(rho, T, p):
    """∂P/∂ρ at fixed T = T[Z + (1 + e)ν(g0 + ν ∂g0/∂ν)] + dP_c/dρ, Z = 1 + (1 + e)ν g0."""
    nu = p[KNU] * rho
    g, gn, _gt = contact_value(nu, T, p)
    z = 1.0 + (1.0 + p[E]) * nu * g
    return T * (z + (1.0 + p[E]) * nu * (g + nu * gn)) + contact_pressure(rho, p)[1]


@law
def eos(rho, T, p):
    """(P, c²): P = ρT[1 + (1 + e)ν g0(ν, T)] + P_c(ρ); c² = ∂P/∂ρ|_T + T Z(Z + T ∂Z/∂T), the adiabatic
    sound speed of e = T + e_c(ρ) (along a path dT = (P − P_c)dρ/ρ², as the energy equation has it)."""
    nu = p[KNU] * rho
    g, gn, gt = contact_value(nu, T, p)
    q = (1.0 + p[E]) * nu
    z = 1.0 + q * g
    pc, dpc = contact_pressure(rho, p)
    c2 = T * (z + q * (g + nu * gn) + z * (z + q * gt)) + dpc
    return rho * T * z + pc, c2


@law
def transport(rho, T, p):
    """(μ, λ, κ): shear and bulk viscosity, conductivity (Enskog disks, mean free path limited)."""
    nu = p[KNU] * rho
    g = g0(nu, T, p)
    s = np.sqrt(T)
    scale = p[SIGMA] * s / p[KNU]  # (ρ/ν) σ √T
    mu = scale * (SQRT_PI / 8.0) * (1.0 / g + 2.0 * nu + (1.0 + 8.0 / math.pi) * nu * nu * g)
    lam = scale * (1.0 + p[E]) * nu * nu * g / SQRT_PI
    kap = scale * (SQRT_PI / 2.0) * (1.0 / g + 3.0 * nu + (9.0 / 4.0 + 4.0 / math.pi) * nu * nu * g)
    cap = p[LCAP] * rho * s  # ρ√T·√(2/π)ℓmax: the dilute μ at ℓ = ℓmax
    mu = mu * cap / (mu + cap)
    kap = kap * 4.0 * cap / (kap + 4.0 * cap)
    return mu, lam, kap


@law
def cooling(rho, T, p):
    """Collisional dissipation D = (4/√π)(1 − e²) ν g0 ρ T^{3/2}/σ (energy per area and time)."""
    nu = p[KNU] * rho
    return 4.0 / SQRT_PI * (1.0 - p[E] * p[E]) * nu * g0(nu, T, p) * rho * T * np.sqrt(T) / p[SIGMA]


@law
def wall_loss(rho, T, p):
    """Energy flux into a wall, (1 − e_w²) g0 ρ T^{3/2}/√(2π) (wall-face density and temperature)."""
    return (1.0 - p[EW] * p[EW]) * g0(p[KNU] * rho, T, p) * rho * T * np.sqrt(T) / math.sqrt(2.0 * math.pi)


def haff_time(rho: float, T0: float, values: dict) -> float:
    """t0 of Haff's law T = T0/(1 + t/t0)² for a homogeneous gas at ρ, T0: t0 = 2/(k√T0)."""
    k = cooling.py_func(rho, 1.0, eos_parameters(values)) / rho
    return 2.0 / (k * math.sqrt(T0))


def check_initial(rho: np.ndarray, values: dict) -> None:
    top = float(np.max(rho))
    if top >= rho_max(values):
        nu = top * values["area_fraction_per_density"]
        raise InputError(f"{SECTION}.T_initial = {values['T_initial']:g} is invalid for this fill: the bed at rest "
                         f"reaches area fraction {nu:.4g}, beyond what the law allows "
                         f"({rho_max(values) * values['area_fraction_per_density']:.4g}); allowed: a larger T_initial")
