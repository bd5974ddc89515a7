"""Initial state: the bed at rest in hydrostatic balance (before the drive starts), given mass.

Solves dP(ρ)/dz = ρ a_rest(ρ) (model's pressure law — isothermal at the initial temperature for a
model with an energy equation — and rest acceleration) on a fine
grid, shoots on ρ(0) so that the mean over the box equals the case's mean density,
and takes cell averages. The shots are quadratures, z(ln ρ) = ∫ ds/(−F(s)) with F = a_rest/c² (the
ODE is autonomous), in numpy alone; a profile the quadrature cannot certify to round-off (a slope
vanishing in the bed, as model B's at ρ_c; an underflowing vacuum; a panel that will not converge)
is shot with scipy's DOP853 as before (`reference_hydrostatic_profile`, which also words the errors). An optional smooth perturbation (deterministic, seeded)
breaks the symmetry for roll-onset runs; the mean is kept exactly.
"""
from __future__ import annotations

import math

import numpy as np

from granconv.errors import InputError


GL_X, GL_W = np.polynomial.legendre.leggauss(16)
GL8_X, GL8_W = np.polynomial.legendre.leggauss(8)
# g at the 16 nodes -> its Legendre coefficients (exact for degree <= 15): (G * w) @ V * (2n + 1)/2
TO_LEGENDRE = np.polynomial.legendre.legvander(GL_X, 15) * GL_W[:, None] * (np.arange(16) + 0.5)
PANEL = 0.05          # width of a quadrature panel in ln ρ
Y_FLOOR = -740.0      # ln ρ below which exp underflows: such profiles are left to the reference
MAX_PANELS = 4096     # panels the certification may split into before it leaves the profile to the reference
CERTIFY = 1e-13       # largest relative difference of a panel's 16- and 8-point integrals the quadrature accepts


class Uncertified(Exception):
    """The quadrature cannot vouch for this profile (a zero or non-finite slope, a steep panel, underflow)."""


def _slope(model, y):
    """F(y) = d ln ρ/dz = a_rest(ρ)/c²(ρ) at ρ = e^y (an array); Uncertified unless finite and < 0."""
    rho = np.exp(y)
    with np.errstate(all="ignore"):
        F = np.asarray(model.rest_acceleration(rho), float) / np.asarray(model.rest_c2(rho), float) + 0.0 * y
    if not np.all(np.isfinite(F)) or not np.all(F < 0):
        raise Uncertified("slope")  # F = 0: a density the rest state holds constant (model B above ρ_c)
    return F


def _g(model, a, b, x):
    """g = 1/(−F) at the nodes x of panels [b, a]."""
    return -1.0 / _slope(model, 0.5 * (a + b)[:, None] + 0.5 * (a - b)[:, None] * x)


def _certified(model, a, b, depth=0):
    """Panels [b, a] (a > b) split in halves until their 16- and 8-point integrals of g = 1/(−F) agree
    to CERTIFY; returns (a, b, g at the 16 nodes, integral), ordered from the top of ln ρ down."""
    g = _g(model, a, b, GL_X)
    h16, h8 = 0.5 * (a - b) * (g @ GL_W), 0.5 * (a - b) * (_g(model, a, b, GL8_X) @ GL8_W)
    ok = np.abs(h16 - h8) <= CERTIFY * np.abs(h16)
    if ok.all():
        return a, b, g, h16
    if depth > 60 or a.size > MAX_PANELS:
        raise Uncertified("steep panel")
    m = 0.5 * (a[~ok] + b[~ok])
    split = _certified(model, np.concatenate((a[~ok], m)), np.concatenate((m, b[~ok])), depth + 1)
    A, B, G, H = (np.concatenate(p) for p in zip((a[ok], b[ok], g[ok], h16[ok]), split))
    order = np.argsort(-A, kind="stable")
    return A[order], B[order], G[order], H[order]


class Panels:
    """z(ln ρ) = ∫_y^{y0} ds/(−F(s)) on certified panels from y0 down to where z passes `height`,
    with g = 1/(−F) as a Legendre series on each panel (degree 15, from its 16 Gauss nodes)."""

    def __init__(self, model, y0: float, height: float):
        top, bottom, g, h, n = [], [], [], [], 64
        edge, Z = y0, 0.0
        while Z < height:
            e = edge - PANEL * np.arange(1, n + 1)
            if e[-1] < Y_FLOOR:
                raise Uncertified("underflow")
            for acc, part in zip((top, bottom, g, h), _certified(model, np.concatenate(([edge], e[:-1])), e)):
                acc.append(part)
            edge, Z, n = e[-1], Z + h[-1].sum(), 2 * n
        self.top, self.bottom, self.g, self.h = (np.concatenate(p) for p in (top, bottom, g, h))
        self.Z = np.concatenate(([0.0], np.cumsum(self.h)))  # z at each panel's top edge (and the last bottom)
        self.coef = self.g @ TO_LEGENDRE
        self.anti = np.polynomial.legendre.legint(self.coef, lbnd=1.0, axis=1)  # Q(x) = ∫_1^x g dx'

    def _panel(self, z):
        j = np.clip(np.searchsorted(self.Z, z, side="right") - 1, 0, len(self.h) - 1)
        return j, 0.5 * (self.top[j] + self.bottom[j]), 0.5 * (self.top[j] - self.bottom[j])

    def invert(self, z):
        """ln ρ at the heights z: Newton in each panel's local x on Z(x) = Z_j − half·Q(x)."""
        legval = np.polynomial.legendre.legval
        j, mid, half = self._panel(z)
        c, q = self.coef[j].T, self.anti[j].T
        x = 1.0 - 2.0 * (z - self.Z[j]) / self.h[j]  # the guess: g constant on the panel
        tol = 1e-13 * max(float(np.max(z)), 1e-300)
        for _ in range(10):
            r = self.Z[j] - half * legval(x, q, tensor=False) - z
            if np.all(np.abs(r) <= 0.01 * tol):
                break
            x = np.clip(x + r / (half * legval(x, c, tensor=False)), -1.0, 1.0)  # dZ/dx = −half·g
        if not np.all(np.abs(r) <= tol):
            raise Uncertified("Newton")
        return mid + half * x

    def mean(self, height: float) -> float:
        """(1/H) ∫_0^H ρ dz = (1/H) ∫ e^s g(s) ds over the panels, the last one up to z = H."""
        (k,), (mid,), (half,) = self._panel(np.array([height]))
        yt = float(self.invert(np.array([height]))[0])
        s = 0.5 * (self.top + self.bottom)[:k, None] + 0.5 * (self.top - self.bottom)[:k, None] * GL_X
        full = (0.5 * (self.top - self.bottom)[:k] * ((self.g[:k] * np.exp(s)) @ GL_W)).sum()
        a = self.top[k]
        sp = 0.5 * (a + yt) + 0.5 * (a - yt) * GL_X
        gk = np.polynomial.legendre.legval((sp - mid) / half, self.coef[k])
        return (full + 0.5 * (a - yt) * ((gk * np.exp(sp)) @ GL_W)) / height


def quadrature_profile(model, r0, z):
    """ρ(z) at rest from ρ(0) = r0: the ODE is autonomous, so z(ln ρ) = ∫ ds/(−F(s)) is a quadrature,
    inverted by Newton; accurate to round-off wherever it does not raise Uncertified."""
    return np.exp(Panels(model, math.log(r0), float(z[-1])).invert(z))


def _brent(f, xpre, xcur, xtol=1e-15, rtol=1e-14, maxiter=200):
    """The root of f between xpre and xcur (a sign change): scipy's brentq (its C code), line by line."""
    fpre, fcur = f(xpre), f(xcur)
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    if math.copysign(1, fpre) == math.copysign(1, fcur):
        raise ValueError("f(a) and f(b) must have different signs")
    xblk = fblk = spre = scur = 0.0
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and math.copysign(1, fpre) != math.copysign(1, fcur):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:  # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:  # extrapolate (inverse quadratic)
                dpre, dblk = (fpre - fcur) / (xpre - xcur), (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            spre, scur = (scur, stry) if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta) else (sbis, sbis)
        else:
            spre = scur = sbis
        xpre, fpre = xcur, fcur
        xcur += scur if abs(scur) > delta else (delta if sbis > 0 else -delta)
        fcur = f(xcur)
    raise RuntimeError("no convergence")


def fast_hydrostatic_profile(model, height: float, mean_density: float, nfine: int = 4001):
    """As `reference_hydrostatic_profile` without scipy: shots by quadrature, Brent on the exact mean
    (bracket [m, 2^k m]: a falling profile's mean is below its foot), then Brent on the trapezoid mean of
    the fine profile near that root (the reference's definition of the mean)."""
    z = np.linspace(0.0, height, nfine)
    hi = min(model.rho_max * (1 - 1e-12), 1e6) if math.isfinite(model.rho_max) else mean_density * 1e6

    def exact(r0):
        rho = np.array([r0])
        if np.asarray(model.rest_acceleration(rho), float)[0] == 0.0:  # held constant (model B above ρ_c)
            return r0 - mean_density
        return Panels(model, math.log(r0), height).mean(height) - mean_density

    def trapezoid(r0):
        return np.trapezoid(quadrature_profile(model, r0, z), z) / height - mean_density

    up = 2.0 * mean_density
    while exact(up) < 0:
        up *= 2.0
        if up > hi:
            raise Uncertified("heavy")  # the reference says why (a one-line InputError)
    r = _brent(exact, mean_density, up)
    lo, up = r * (1 - 1e-4), min(r * (1 + 1e-4), hi)  # the trapezoid's error: ~(dz/scale height)²/12
    if trapezoid(lo) * trapezoid(up) >= 0:
        raise Uncertified("trapezoid bracket")
    return z, quadrature_profile(model, _brent(trapezoid, lo, up), z)


def hydrostatic_profile(model, height: float, mean_density: float, nfine: int = 4001):
    """(z, ρ(z)) on a fine grid with ∫ρ dz / H = mean_density: the quadrature where it certifies the
    profile (no scipy import), else the reference ODE shooting."""
    try:
        with np.errstate(all="ignore"):
            return fast_hydrostatic_profile(model, height, mean_density, nfine)
    except (Uncertified, ArithmeticError, ValueError, RuntimeError):
        return reference_hydrostatic_profile(model, height, mean_density, nfine)


def reference_hydrostatic_profile(model, height: float, mean_density: float, nfine: int = 4001):
    """(z, ρ(z)) by shooting on ρ(0) with scipy (DOP853, rtol 1e-11; brentq): the reference."""
    from scipy.integrate import solve_ivp  # 0.5 s of imports: only where the quadrature cannot certify
    from scipy.optimize import brentq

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
