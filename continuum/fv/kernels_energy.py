"""The finite-volume right-hand side for a model with an energy equation (four conserved variables).

    U = (ρ, ρvx, ρvz, E),  E = ρ(T + |v|²/2)   (2D: internal energy per unit mass = T)
    L(U) = −∇·(F_hyp − F_diff) + (0, ρax, ρaz, ρv·a − D)

F_hyp = (ρv_n, ρv_n v + P n, (E + P)v_n): MUSCL in the primitives (ρ, v_n, v_t, T) with the MC
limiter and Rusanov fluxes, as the three-variable kernels (`kernels_numba`); wall faces carry
exactly (0, P(ρ_w, T_w) n, 0). F_diff = (0, τ·n, (τ·v)·n − q·n), τ = μ(∇v + ∇vᵀ − (∇·v)I) +
λ(∇·v)I, q = −κ∇T, with the coefficients from the model's `transport(ρ, T, p)` averaged onto the
face, normal derivatives compact across the face, tangential ones the mean of the two cells'
centred differences. Velocity ghosts are odd (no slip: v = 0 at every wall face, so τ·v and the
tangential derivatives vanish there); density and temperature ghosts are linearly extrapolated
and clipped (ρ: as `ghost_rho`; T: ≥ T0/2). The conductive flux through a wall face is the
model's `wall_loss(ρ_w, T_w, p)` (energy leaving the gas), not Fourier's law. D is the model's
`cooling(ρ, T, p)`.

`budget[0:3]` receives the domain integrals of the energy sources of this evaluation: the work
∫ρv·a, the bulk dissipation ∫D and the wall losses ∮q_w, so that the scheme can add them up
with the Runge–Kutta weights (the discrete energy budget, closed to round-off).

`temperature_floor` keeps T ≥ T_min (the model's `temperature_floor`) after every stage: a total-energy
scheme can make E − |ρv|²/2ρ < 0 where a cold bed moves fast (the internal energy is a small
difference there); the energy it adds is the budget's fourth term, reported, never hidden.

A model may store a cold (temperature-independent) part of its internal energy, e_c(ρ) per unit mass
(`cold_energy`; none: 0): E = ρ(T + e_c(ρ) + |v|²/2), so that a barotropic pressure P_c(ρ) with
de_c/dρ = P_c/ρ² exchanges its work with e_c, not with T (model C's elastic contacts).

The laws (eos, transport, cooling, wall_loss, cold_energy) are arguments (see `continuum.fv.jit`).
"""
from __future__ import annotations

import math

from granconv.numba_import import numba
import numpy as np

from continuum.fv.jit import kernel_eos, tolerant_cache
from continuum.fv.kernels_numba import ghost_rho, mc  # the mass-momentum kernels' limiter and wall ghost

_OPTS = dict(cache=True, error_model="numpy")


@numba.njit(**_OPTS)
def padded_primitives(eos, transport, cold, U, p, rmax, periodic, Q):
    """Q[0..8] = ρ, vx, vz, T, P, c, μ, λ, κ on the (nz+2, nx+2) grid with wall / periodic ghosts
    (T = E/ρ − |v|²/2 − e_c(ρ), the model's cold energy e_c)."""
    nz, nx = U.shape[1], U.shape[2]
    for k in range(nz):
        for i in range(nx):
            r = U[0, k, i]
            u = U[1, k, i] / r
            w = U[2, k, i] / r
            T = U[3, k, i] / r - 0.5 * (u * u + w * w) - cold(r, p)
            Q[0, k + 1, i + 1] = r
            Q[1, k + 1, i + 1] = u
            Q[2, k + 1, i + 1] = w
            Q[3, k + 1, i + 1] = T
    for k in range(1, nz + 1):  # x-ghosts of the grid rows
        if periodic:
            for v in range(4):
                Q[v, k, 0] = Q[v, k, nx]
                Q[v, k, nx + 1] = Q[v, k, 1]
        else:
            Q[0, k, 0] = ghost_rho(Q[0, k, 1], Q[0, k, 2], rmax)
            Q[0, k, nx + 1] = ghost_rho(Q[0, k, nx], Q[0, k, nx - 1], rmax)
            Q[3, k, 0] = ghost_rho(Q[3, k, 1], Q[3, k, 2], math.inf)
            Q[3, k, nx + 1] = ghost_rho(Q[3, k, nx], Q[3, k, nx - 1], math.inf)
            for v in (1, 2):
                Q[v, k, 0] = -Q[v, k, 1]
                Q[v, k, nx + 1] = -Q[v, k, nx]
    for i in range(nx + 2):  # z-ghost rows (odd velocities also at the corners)
        for kg, k0, k1 in ((0, 1, 2), (nz + 1, nz, nz - 1)):
            Q[0, kg, i] = ghost_rho(Q[0, k0, i], Q[0, k1, i], rmax)
            Q[3, kg, i] = ghost_rho(Q[3, k0, i], Q[3, k1, i], math.inf)
            Q[1, kg, i] = -Q[1, k0, i]
            Q[2, kg, i] = -Q[2, k0, i]
    for k in range(nz + 2):
        for i in range(nx + 2):
            r, T = Q[0, k, i], Q[3, k, i]
            P, c2 = eos(r, T, p)
            mu, lam, kap = transport(r, T, p)
            Q[4, k, i] = P
            Q[5, k, i] = math.sqrt(max(c2, 0.0))
            Q[6, k, i] = mu
            Q[7, k, i] = lam
            Q[8, k, i] = kap


@numba.njit(inline="always")
def rusanov4(rL, nL, tL, TL, PL, cL, rR, nR, tR, TR, PR, cR, a):
    """Rusanov flux (mass, normal and tangential momentum, energy) of face states L, R (c: cold energies)."""
    mL = rL * nL
    mR = rR * nR
    EL = rL * (TL + cL + 0.5 * (nL * nL + tL * tL))
    ER = rR * (TR + cR + 0.5 * (nR * nR + tR * tR))
    f0 = 0.5 * (mL + mR) - 0.5 * a * (rR - rL)
    f1 = 0.5 * (mL * nL + PL + mR * nR + PR) - 0.5 * a * (mR - mL)
    f2 = 0.5 * (mL * tL + mR * tR) - 0.5 * a * (rR * tR - rL * tL)
    f3 = 0.5 * ((EL + PL) * nL + (ER + PR) * nR) - 0.5 * a * (ER - EL)
    return f0, f1, f2, f3


@numba.njit(inline="always")
def face_flux(eos, wall_loss, cold, Q, S, kL, iL, kR, iR, dn, dt_, n_is_x, wall, p):
    """Total flux (ρ, normal mom., tangential mom., E) through the face between cells L and R (padded
    indices), normal along x (n_is_x) or z. S holds the limited slopes along the normal, [4, nz+2, nx+2].
    `wall` = −1: L is a ghost (wall on the low side), +1: R is a ghost, 0: interior."""
    vn, vt = (1, 2) if n_is_x else (2, 1)
    rL = Q[0, kL, iL] + 0.5 * S[0, kL, iL]
    nL = Q[vn, kL, iL] + 0.5 * S[vn, kL, iL]
    tL = Q[vt, kL, iL] + 0.5 * S[vt, kL, iL]
    TL = Q[3, kL, iL] + 0.5 * S[3, kL, iL]
    rR = Q[0, kR, iR] - 0.5 * S[0, kR, iR]
    nR = Q[vn, kR, iR] - 0.5 * S[vn, kR, iR]
    tR = Q[vt, kR, iR] - 0.5 * S[vt, kR, iR]
    TR = Q[3, kR, iR] - 0.5 * S[3, kR, iR]
    # diffusive part: normal derivatives across the face, tangential ones averaged over L and R
    if n_is_x:
        dk, di = 1, 0
    else:
        dk, di = 0, 1
    dnn = (Q[vn, kR, iR] - Q[vn, kL, iL]) / dn
    dtn = (Q[vt, kR, iR] - Q[vt, kL, iL]) / dn
    dnt = (Q[vn, kL + dk, iL + di] - Q[vn, kL - dk, iL - di] + Q[vn, kR + dk, iR + di]
           - Q[vn, kR - dk, iR - di]) / (4.0 * dt_)
    dtt = (Q[vt, kL + dk, iL + di] - Q[vt, kL - dk, iL - di] + Q[vt, kR + dk, iR + di]
           - Q[vt, kR - dk, iR - di]) / (4.0 * dt_)
    if wall == 0:
        mu = 0.5 * (Q[6, kL, iL] + Q[6, kR, iR])
        lam = 0.5 * (Q[7, kL, iL] + Q[7, kR, iR])
    elif wall < 0:
        mu, lam = Q[6, kR, iR], Q[7, kR, iR]
    else:
        mu, lam = Q[6, kL, iL], Q[7, kL, iL]
    div = dnn + dtt
    tnn = 2.0 * mu * dnn + (lam - mu) * div
    tnt = mu * (dtn + dnt)
    if wall != 0:  # the wall face: no mass, no convected momentum or energy; v = 0, the wall's heat flux
        if wall < 0:
            Pw, _c = eos(rR, TR, p)
            qn = -wall_loss(rR, TR, p)  # energy flows towards −n, out through the low wall
        else:
            Pw, _c = eos(rL, TL, p)
            qn = wall_loss(rL, TL, p)
        return 0.0, Pw - tnn, -tnt, qn, abs(qn)
    a = max(abs(Q[vn, kL, iL]) + Q[5, kL, iL], abs(Q[vn, kR, iR]) + Q[5, kR, iR])
    PL, _c = eos(rL, TL, p)
    PR, _c = eos(rR, TR, p)
    f0, f1, f2, f3 = rusanov4(rL, nL, tL, TL, PL, cold(rL, p), rR, nR, tR, TR, PR, cold(rR, p), a)
    vnf = 0.5 * (Q[vn, kL, iL] + Q[vn, kR, iR])
    vtf = 0.5 * (Q[vt, kL, iL] + Q[vt, kR, iR])
    kap = 0.5 * (Q[8, kL, iL] + Q[8, kR, iR])
    qn = -kap * (Q[3, kR, iR] - Q[3, kL, iL]) / dn
    return f0, f1 - tnn, f2 - tnt, f3 - (tnn * vnf + tnt * vtf) + qn, 0.0


@numba.njit(**_OPTS)
def limited_slopes(Q, S, n_is_x, periodic):
    """MC slopes of (ρ, vx, vz, T) along x or z for every grid cell (padded indices)."""
    nz, nx = Q.shape[1] - 2, Q.shape[2] - 2
    dk, di = (0, 1) if n_is_x else (1, 0)
    for v in range(4):
        for k in range(1, nz + 1):
            for i in range(1, nx + 1):
                q0 = Q[v, k, i]
                S[v, k, i] = mc(q0 - Q[v, k - dk, i - di], Q[v, k + dk, i + di] - q0)
    if n_is_x and periodic:  # the ghosts' slopes are the wrapped cells' (for the wrap face)
        for v in range(4):
            for k in range(1, nz + 1):
                S[v, k, 0] = S[v, k, nx]
                S[v, k, nx + 1] = S[v, k, 1]


@numba.njit(**_OPTS)
def energy_rhs(eos, transport, cooling, wall_loss, cold, U, out, budget, Q, S, dx, dz, ax, az, p, rmax, periodic):
    """out = L(U) (overwrites), budget[0:3] = (∫ρv·a, ∫D, ∮ wall losses); Q [9, nz+2, nx+2], S [4, …] scratch."""
    nz, nx = U.shape[1], U.shape[2]
    padded_primitives(eos, transport, cold, U, p, rmax, periodic, Q)
    work = 0.0
    diss = 0.0
    for k in range(nz):
        for i in range(nx):
            r, u, w, T = Q[0, k + 1, i + 1], Q[1, k + 1, i + 1], Q[2, k + 1, i + 1], Q[3, k + 1, i + 1]
            d = cooling(r, T, p)
            pw = r * (u * ax + w * az)
            out[0, k, i] = 0.0
            out[1, k, i] = r * ax
            out[2, k, i] = r * az
            out[3, k, i] = pw - d
            work += pw
            diss += d
    walls = 0.0
    # ---- x faces: face f (0..nx) between padded cells f and f+1
    limited_slopes(Q, S, True, periodic)
    for k in range(1, nz + 1):
        for f in range(0, nx + 1):
            wall = 0
            if not periodic:
                wall = -1 if f == 0 else (1 if f == nx else 0)
            elif f == nx:
                continue  # the wrap face is face 0, counted at both ends
            f0, fn, ft, fe, lost = face_flux(eos, wall_loss, cold, Q, S, k, f, k, f + 1, dx, dz, True, wall, p)
            walls += lost * dz
            for c, sgn in ((f - 1, 1.0), (f, -1.0)):  # cell left of the face (grid index f-1), right (f)
                cc = c
                if periodic:
                    cc = c % nx
                elif c < 0 or c >= nx:
                    continue
                out[0, k - 1, cc] -= sgn * f0 / dx
                out[1, k - 1, cc] -= sgn * fn / dx
                out[2, k - 1, cc] -= sgn * ft / dx
                out[3, k - 1, cc] -= sgn * fe / dx
    # ---- z faces: face f (0..nz) between padded rows f and f+1 (walls at the floor and the lid)
    limited_slopes(Q, S, False, periodic)
    for f in range(0, nz + 1):
        wall = -1 if f == 0 else (1 if f == nz else 0)
        for i in range(1, nx + 1):
            f0, fn, ft, fe, lost = face_flux(eos, wall_loss, cold, Q, S, f, i, f + 1, i, dz, dx, False, wall, p)
            walls += lost * dx
            if f >= 1:
                out[0, f - 1, i - 1] -= f0 / dz
                out[2, f - 1, i - 1] -= fn / dz
                out[1, f - 1, i - 1] -= ft / dz
                out[3, f - 1, i - 1] -= fe / dz
            if f < nz:
                out[0, f, i - 1] += f0 / dz
                out[2, f, i - 1] += fn / dz
                out[1, f, i - 1] += ft / dz
                out[3, f, i - 1] += fe / dz
    budget[0] = work * dx * dz
    budget[1] = diss * dx * dz
    budget[2] = walls


@numba.njit(**_OPTS)
def energy_scan(eos, transport, cooling, cold, U, p, rmax, idx, idz, periodic, C):
    """(advective + cooling rate, diffusive rate, the operator's diffusive rate, k, i, bad code) of a state;
    codes as `Scheme.scan`, 4: T ≤ 0. C is (nz, nx) scratch.

    Advective: (|vx| + c)/dx + (|vz| + c)/dz plus the cooling rate D/(ρT) (keeps T positive under the
    explicit sink); diffusive: 4(1/dx² + 1/dz²)·max((2μ + λ)/ρ, κ/ρ), the explicit viscous bound's rate
    with the cell's own coefficients; the operator's: the same with the largest face coefficient
    (the mean of the two cells', as `face_flux`; the cell's own at a wall) over the cell's ρ — the
    Gershgorin bound of the discrete diffusion, larger where a dilute cell borders a hot dense one."""
    nz, nx = U.shape[1], U.shape[2]
    best = 0.0
    diff = 0.0
    kb = 0
    ib = 0
    lap = 4.0 * (idx * idx + idz * idz)
    for k in range(nz):
        for i in range(nx):
            r = U[0, k, i]
            if r <= 0.0:
                return best, diff, diff, k, i, 2
            u = U[1, k, i] / r
            w = U[2, k, i] / r
            T = U[3, k, i] / r - 0.5 * (u * u + w * w) - cold(r, p)
            if not (math.isfinite(r) and math.isfinite(u) and math.isfinite(w) and math.isfinite(T)):
                return best, diff, diff, k, i, 1
            if r >= rmax:
                return best, diff, diff, k, i, 3
            if T <= 0.0:
                return best, diff, diff, k, i, 4
            _P, c2 = eos(r, T, p)
            cc = math.sqrt(max(c2, 0.0))
            rate = (abs(u) + cc) * idx + (abs(w) + cc) * idz + cooling(r, T, p) / (r * T)
            mu, lam, kap = transport(r, T, p)
            C[k, i] = max(2.0 * mu + lam, kap)
            dr = lap * C[k, i] / r
            if not (math.isfinite(rate) and math.isfinite(dr)):
                return best, diff, diff, k, i, 1
            diff = max(diff, dr)
            if rate > best:
                best = rate
                kb = k
                ib = i
    return best, diff, face_diffusion(U, C, lap, periodic, idx == 0.0), kb, ib, 0


@numba.njit(**_OPTS)
def face_diffusion(U, C, lap, periodic, column):
    """max over cells of lap·(largest face coefficient)/ρ, C the cells' coefficients (a wall face has the
    cell's own, a periodic x face wraps; a column, idx = 0, has no x faces)."""
    nz, nx = C.shape
    out = 0.0
    for k in range(nz):
        for i in range(nx):
            c = C[k, i]
            f = c
            if k > 0:
                f = max(f, 0.5 * (c + C[k - 1, i]))
            if k < nz - 1:
                f = max(f, 0.5 * (c + C[k + 1, i]))
            if not column:
                if i > 0 or periodic:
                    f = max(f, 0.5 * (c + C[k, (i - 1) % nx]))
                if i < nx - 1 or periodic:
                    f = max(f, 0.5 * (c + C[k, (i + 1) % nx]))
            out = max(out, lap * f / U[0, k, i])
    return out


@numba.njit(**_OPTS)
def temperature_floor(cold, U, t_min, p):
    """Raise E where T < t_min to ρ(t_min + e_c(ρ) + |v|²/2) (in place); returns the energy added (sum over cells)
    and the number of cells raised. Cells with ρ ≤ 0 or NaN are left for the state scan to report."""
    nz, nx = U.shape[1], U.shape[2]
    added = 0.0
    count = 0
    for k in range(nz):
        for i in range(nx):
            r = U[0, k, i]
            if not r > 0.0:
                continue
            kin = 0.5 * (U[1, k, i] ** 2 + U[2, k, i] ** 2) / r
            e_min = r * (t_min + cold(r, p)) + kin
            if U[3, k, i] < e_min:
                added += e_min - U[3, k, i]
                U[3, k, i] = e_min
                count += 1
    return added, count


for _kernel in (padded_primitives, limited_slopes, energy_rhs, energy_scan, face_diffusion, temperature_floor):
    tolerant_cache(_kernel)


class EnergyKernels:
    """The energy-model kernels bound to one model's laws (eos, transport, cooling, wall_loss, cold energy)."""

    def __init__(self, model, grid):
        self.eos = kernel_eos(model.eos)
        self.transport = kernel_eos(model.transport)
        self.cooling = kernel_eos(model.cooling)
        self.wall_loss = kernel_eos(model.wall_loss)
        self.cold = kernel_eos(model.cold_energy)
        self.Q = np.zeros((9, grid.nz + 2, grid.nx + 2))
        self.S = np.zeros((4, grid.nz + 2, grid.nx + 2))
        self.C = np.zeros((grid.nz, grid.nx))

    def rhs(self, U, out, budget, dx, dz, ax, az, p, rmax, periodic):
        energy_rhs(self.eos, self.transport, self.cooling, self.wall_loss, self.cold, U, out, budget, self.Q, self.S,
                   dx, dz, ax, az, p, rmax, periodic)

    def floor(self, U, t_min, p):
        return temperature_floor(self.cold, U, t_min, p)

    def scan(self, U, p, rmax, idx, idz, periodic):
        return energy_scan(self.eos, self.transport, self.cooling, self.cold, U, p, rmax, idx, idz, periodic, self.C)
