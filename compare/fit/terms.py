"""Every term of the models' momentum equation, evaluated on phase-resolved fields.

Multiplied through by ρ (so nothing is divided by a small density), the template every
model declaration (continuum.models) fills:

    ρ(∂t v + v·∇v) − ρ a(t) = −∇P(ρ) + ρν[∇²v + χ ∇(∇·v)] + ẑ ρ (V(ρ,t) − v_z)/τ

with a(t) the model's body force (model A: ẑ(Γ sin t − 1)), P its pressure law and, for a
model with relaxation (model B), V = V0(ρ)(−1 + Γ sin t).
The phase axis (ωt mod 2π, uniform bins of one period) gives ∂t spectrally; space
derivatives are second-order central differences, so only interior cells (not the
wall ring, whose one-sided differences would need the solver's ghost cells) with
ρ ≥ floor in their whole 3×3 neighbourhood enter the fit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from granconv.errors import InputError
from granconv.fields import FieldSet, Grid, velocity


@dataclass
class PhaseData:
    grid: Grid
    phase: np.ndarray            # (nph,) bin centres, rad
    rho: np.ndarray              # (nph, nz, nx)
    vx: np.ndarray
    vz: np.ndarray
    err: dict                    # name → stderr array (nph, nz, nx) or None
    gamma: float
    floor: float


def phase_data(fs: FieldSet, case: dict) -> PhaseData:
    """Phase-resolved ρ, v (from j/ρ when v is absent) of a field file, checked for the fit."""
    for n in ("rho",):
        if not fs.has("phase", n):
            raise InputError(f"{fs.path}: no phase/{n}; the fit needs phase-resolved fields")
    ph = np.asarray(fs.get("phase", "phase"), float)
    nph = ph.size
    if nph < 4:
        raise InputError(f"{fs.path}: phase/phase has {nph} bins; the fit needs at least 4 per cycle")
    steps = np.diff(ph)
    if np.ptp(steps) > 1e-6 * 2 * np.pi or abs(steps.mean() - 2 * np.pi / nph) > 1e-6:
        raise InputError(f"{fs.path}: phase/phase is not {nph} uniform bins over one period (2π)")
    rho = fs.get("phase", "rho")
    floor = float(case["cg"]["density_floor"])
    v = {}
    for c in ("x", "z"):
        if fs.has("phase", f"v{c}"):
            v[c] = np.asarray(fs.get("phase", f"v{c}"), float)
        elif fs.has("phase", f"j{c}"):
            v[c] = velocity(rho, fs.get("phase", f"j{c}"), floor)
        else:
            raise InputError(f"{fs.path}: no phase/v{c} nor phase/j{c}; the fit needs phase-resolved velocity")
    err = {n: fs.groups["phase"].get(f"{n}_stderr") for n in ("rho", "vx", "vz", "jx", "jz")}
    return PhaseData(fs.grid, ph, np.asarray(rho, float), v["x"], v["z"], err,
                     float(case["drive"]["gamma"]), floor)


def dt_spectral(f: np.ndarray) -> np.ndarray:
    """∂/∂t along axis 0 of a field sampled at uniform phases over one period (ω = 1)."""
    n = f.shape[0]
    k = np.fft.fftfreq(n, d=1.0 / n)
    if n % 2 == 0:
        k[n // 2] = 0.0  # the Nyquist mode has no defined derivative
    F = np.fft.fft(f, axis=0)
    return np.real(np.fft.ifft(1j * k.reshape((-1,) + (1,) * (f.ndim - 1)) * F, axis=0))


def _ddx(f, h):
    return np.gradient(f, h, axis=-1)


def _ddz(f, h):
    return np.gradient(f, h, axis=-2)


def _lap(f, dx, dz):
    out = np.zeros_like(f)
    out[..., 1:-1, 1:-1] = ((f[..., 1:-1, 2:] - 2 * f[..., 1:-1, 1:-1] + f[..., 1:-1, :-2]) / dx**2
                            + (f[..., 2:, 1:-1] - 2 * f[..., 1:-1, 1:-1] + f[..., :-2, 1:-1]) / dz**2)
    return out


def fit_mask(pd: PhaseData) -> np.ndarray:
    """Cells that enter the fit: interior, dense enough in the 3×3 neighbourhood, finite v."""
    ok = np.isfinite(pd.rho) & np.isfinite(pd.vx) & np.isfinite(pd.vz) & (pd.rho >= pd.floor)
    ok = ndimage.binary_erosion(ok, structure=np.ones((1, 3, 3)), border_value=0)
    ok[:, [0, -1], :] = False
    ok[:, :, [0, -1]] = False
    return ok


@dataclass
class Terms:
    mask: np.ndarray
    acc: dict        # ρ(∂t v + v·∇v), per component
    forcing: np.ndarray   # Γ sin t − 1 at each phase, broadcast to the field shape
    drho: dict       # ∂ρ per component
    lap: dict        # ρ ∇² v_c
    graddiv: dict    # ρ ∂_c (∇·v)
    rho: np.ndarray
    vz: np.ndarray
    phase: np.ndarray
    gamma: float
    grid: Grid


def momentum_terms(pd: PhaseData, mask: np.ndarray | None = None) -> Terms:
    g = pd.grid
    mask = fit_mask(pd) if mask is None else mask
    vx, vz, rho = (np.nan_to_num(a) for a in (pd.vx, pd.vz, pd.rho))
    acc, drho, lap, gd = {}, {}, {}, {}
    div = _ddx(vx, g.dx) + _ddz(vz, g.dz)
    for c, v in (("x", vx), ("z", vz)):
        adv = vx * _ddx(v, g.dx) + vz * _ddz(v, g.dz)
        acc[c] = rho * (dt_spectral(v) + adv)
        drho[c] = _ddx(rho, g.dx) if c == "x" else _ddz(rho, g.dz)
        lap[c] = rho * _lap(v, g.dx, g.dz)
        gd[c] = rho * (_ddx(div, g.dx) if c == "x" else _ddz(div, g.dz))
    forcing = np.broadcast_to((pd.gamma * np.sin(pd.phase) - 1.0)[:, None, None], rho.shape)
    return Terms(mask, acc, forcing, drho, lap, gd, rho, vz, pd.phase, pd.gamma, g)


def relaxation_drive(terms: Terms, v0: np.ndarray) -> np.ndarray:
    """ρ (V(ρ,t) − v_z) with V = V0(ρ)(−1 + Γ sin t), V0 the model's relaxation velocity at each cell."""
    return terms.rho * (v0 * terms.forcing - terms.vz)


def field_noise(pd: PhaseData) -> dict | None:
    """Standard errors of ρ, vx, vz per cell and phase from the fields (v from v_stderr or j_stderr/ρ)."""
    out = {}
    for c in ("x", "z"):
        e = pd.err.get(f"v{c}")
        if e is None and pd.err.get(f"j{c}") is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                e = pd.err[f"j{c}"] / pd.rho
        if e is None:
            return None
        out[f"v{c}"] = np.nan_to_num(np.asarray(e, float))
    r = pd.err.get("rho")
    out["rho"] = np.zeros_like(pd.rho) if r is None else np.nan_to_num(np.asarray(r, float))
    return out


def perturbed(pd: PhaseData, noise: dict, rng) -> PhaseData:
    """A copy of the phase data with Gaussian noise of the given standard errors added."""
    return PhaseData(pd.grid, pd.phase,
                     pd.rho + noise["rho"] * rng.standard_normal(pd.rho.shape),
                     pd.vx + noise["vx"] * rng.standard_normal(pd.vx.shape),
                     pd.vz + noise["vz"] * rng.standard_normal(pd.vz.shape), pd.err, pd.gamma, pd.floor)


def row_sigma(pd: PhaseData, terms: Terms) -> dict | None:
    """Standard error of each equation's left-hand side from the field error bars, or None.

    Dominant noise term: ρ ∂t v, whose spectral derivative multiplies the velocity noise by the
    rms wavenumber of the retained modes, sqrt(mean k²); v errors come from v_stderr or j_stderr/ρ.
    """
    n = pd.phase.size
    k = np.fft.fftfreq(n, d=1.0 / n)
    if n % 2 == 0:
        k[n // 2] = 0
    krms = float(np.sqrt(np.mean(k**2)))
    noise = field_noise(pd)
    if noise is None:
        return None
    return {c: np.abs(pd.rho) * noise[f"v{c}"] * max(krms, 1.0) for c in ("x", "z")}
