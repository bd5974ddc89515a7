"""The finite-volume operators one by one (primitives, fluxes, viscous term, scan) as cached numba kernels.

Same scheme, same ghost rules and same floating-point formulas as `kernels_numpy`
(the straightforward version the benchmark compares against):

- MUSCL reconstruction of the primitives (ρ, v_n, v_t) with the MC limiter,
- Rusanov (local Lax–Friedrichs) flux at interior faces, wave-speed bound max(|v_n| + c) of the
  two adjacent cells (one sound speed per cell, not per face state),
- wall faces: exact no-penetration flux (0, P(ρ_wall), 0), ρ_wall reconstructed from inside,
- ghost cells: velocity odd (no slip), density linearly extrapolated and clipped to
  [ρ0/2, (ρ0 + ρmax)/2] (keeps the wall pressure second order and ρ positive / below ρmax),
- uniform body force ρ a and, optionally, the explicit viscous term ρν[∇²v + χ∇(∇·v)].

Arrays are [z, x] (rows up, columns across). `periodic` applies to x only.

The model's pressure law is an argument of the kernels (see `continuum.fv.jit`).
"""
from __future__ import annotations

import math

from granconv.numba_import import numba
import numpy as np

from continuum.fv.jit import kernel_eos, tolerant_cache


@numba.njit(inline="always")
def mc(dm, dp):
    if dm * dp <= 0.0:
        return 0.0
    s = 0.5 * (dm + dp)
    if dm > 0.0:
        return min(s, 2.0 * dm, 2.0 * dp)
    return max(s, 2.0 * dm, 2.0 * dp)

@numba.njit(inline="always")
def ghost_rho(r0, r1, rmax):
    g = 2.0 * r0 - r1
    lo = 0.5 * r0
    if g < lo:
        g = lo
    hi = 0.5 * (r0 + rmax)
    if g > hi:
        g = hi
    return g

@numba.njit(inline="always")
def rusanov(eos, rL, nL, tL, rR, nR, tR, a, p):
    """Rusanov flux for face states L, R with the wave-speed bound a (from the two cells)."""
    PL, _c2L = eos(rL, p)
    PR, _c2R = eos(rR, p)
    mL = rL * nL
    mR = rR * nR
    f0 = 0.5 * (mL + mR) - 0.5 * a * (rR - rL)
    f1 = 0.5 * (mL * nL + PL + mR * nR + PR) - 0.5 * a * (mR - mL)
    f2 = 0.5 * (mL * tL + mR * tR) - 0.5 * a * (rR * tR - rL * tL)
    return f0, f1, f2

@numba.njit(cache=True)
def primitives(eos, r, mx, mz, u, w, c, p):
    nz, nx = r.shape
    for k in range(nz):
        for i in range(nx):
            if not r[k, i] > 0.0:  # vacuum or NaN: flagged by `scan` as rho <= 0, never a ZeroDivisionError
                u[k, i] = math.nan
                w[k, i] = math.nan
                c[k, i] = math.nan
                continue
            inv = 1.0 / r[k, i]
            u[k, i] = mx[k, i] * inv
            w[k, i] = mz[k, i] * inv
            _P, c2 = eos(r[k, i], p)
            c[k, i] = math.sqrt(max(c2, 0.0))

@numba.njit(inline="always")
def slopes_x(r, u, w, k, nx, periodic, rmax, sr, su, sw):
    """Limited x-slopes of (ρ, u, w) in row k (ghosts: wall rule or periodic wrap)."""
    for i in range(nx):
        if periodic:
            il = (i - 1) % nx
            ir = (i + 1) % nx
            rl, ul, wl = r[k, il], u[k, il], w[k, il]
            rr, ur, wr = r[k, ir], u[k, ir], w[k, ir]
        else:
            if i == 0:
                rl, ul, wl = ghost_rho(r[k, 0], r[k, 1], rmax), -u[k, 0], -w[k, 0]
            else:
                rl, ul, wl = r[k, i - 1], u[k, i - 1], w[k, i - 1]
            if i == nx - 1:
                rr, ur, wr = ghost_rho(r[k, nx - 1], r[k, nx - 2], rmax), -u[k, nx - 1], -w[k, nx - 1]
            else:
                rr, ur, wr = r[k, i + 1], u[k, i + 1], w[k, i + 1]
        r0, u0, w0 = r[k, i], u[k, i], w[k, i]
        sr[i] = mc(r0 - rl, rr - r0)
        su[i] = mc(u0 - ul, ur - u0)
        sw[i] = mc(w0 - wl, wr - w0)

@numba.njit(inline="always")
def slopes_z(r, u, w, k, nz, nx, rmax, sr, su, sw):
    """Limited z-slopes of (ρ, u, w) in row k (walls at the bottom and the top)."""
    for i in range(nx):
        if k == 0:
            rl, ul, wl = ghost_rho(r[0, i], r[1, i], rmax), -u[0, i], -w[0, i]
        else:
            rl, ul, wl = r[k - 1, i], u[k - 1, i], w[k - 1, i]
        if k == nz - 1:
            rr, ur, wr = ghost_rho(r[nz - 1, i], r[nz - 2, i], rmax), -u[nz - 1, i], -w[nz - 1, i]
        else:
            rr, ur, wr = r[k + 1, i], u[k + 1, i], w[k + 1, i]
        r0, u0, w0 = r[k, i], u[k, i], w[k, i]
        sr[i] = mc(r0 - rl, rr - r0)
        su[i] = mc(u0 - ul, ur - u0)
        sw[i] = mc(w0 - wl, wr - w0)

@numba.njit(cache=True)
def hyperbolic(eos, r, u, w, c, out_r, out_x, out_z, dx, dz, ax, az, p, rmax, periodic):
    """out = −∇·F + ρ a (overwrites out); u, w, c from `primitives`."""
    nz, nx = r.shape
    idx = 1.0 / dx
    idz = 1.0 / dz
    sr = np.empty(nx)
    su = np.empty(nx)
    sw = np.empty(nx)
    for k in range(nz):
        for i in range(nx):
            out_r[k, i] = 0.0
            out_x[k, i] = r[k, i] * ax
            out_z[k, i] = r[k, i] * az
    # ---- x faces: face f between cells f-1 and f (a periodic 1D column has none that act)
    for k in range(nz if not (periodic and nx == 1) else 0):
        slopes_x(r, u, w, k, nx, periodic, rmax, sr, su, sw)
        if periodic:
            f_lo = 0
        else:
            f_lo = 1
            Pw, _c = eos(r[k, 0] - 0.5 * sr[0], p)
            out_x[k, 0] += Pw * idx
            Pw, _c = eos(r[k, nx - 1] + 0.5 * sr[nx - 1], p)
            out_x[k, nx - 1] -= Pw * idx
        for f in range(f_lo, nx):
            a = f - 1
            if a < 0:
                a += nx
            b = f
            sp = max(abs(u[k, a]) + c[k, a], abs(u[k, b]) + c[k, b])
            f0, f1, f2 = rusanov(eos, r[k, a] + 0.5 * sr[a], u[k, a] + 0.5 * su[a], w[k, a] + 0.5 * sw[a],
                                 r[k, b] - 0.5 * sr[b], u[k, b] - 0.5 * su[b], w[k, b] - 0.5 * sw[b], sp, p)
            out_r[k, a] -= f0 * idx
            out_x[k, a] -= f1 * idx
            out_z[k, a] -= f2 * idx
            out_r[k, b] += f0 * idx
            out_x[k, b] += f1 * idx
            out_z[k, b] += f2 * idx
    # ---- z faces: walls at the bottom and the top; slopes of two rows kept
    ra = np.empty(nx)
    ua = np.empty(nx)
    wa = np.empty(nx)
    slopes_z(r, u, w, 0, nz, nx, rmax, ra, ua, wa)
    for i in range(nx):
        Pw, _c = eos(r[0, i] - 0.5 * ra[i], p)
        out_z[0, i] += Pw * idz
    for f in range(1, nz):
        a = f - 1
        b = f
        slopes_z(r, u, w, b, nz, nx, rmax, sr, su, sw)
        for i in range(nx):
            sp = max(abs(w[a, i]) + c[a, i], abs(w[b, i]) + c[b, i])
            f0, f1, f2 = rusanov(eos, r[a, i] + 0.5 * ra[i], w[a, i] + 0.5 * wa[i], u[a, i] + 0.5 * ua[i],
                                 r[b, i] - 0.5 * sr[i], w[b, i] - 0.5 * sw[i], u[b, i] - 0.5 * su[i], sp, p)
            out_r[a, i] -= f0 * idz
            out_z[a, i] -= f1 * idz
            out_x[a, i] -= f2 * idz
            out_r[b, i] += f0 * idz
            out_z[b, i] += f1 * idz
            out_x[b, i] += f2 * idz
        for i in range(nx):
            ra[i] = sr[i]
            ua[i] = su[i]
            wa[i] = sw[i]
    for i in range(nx):
        Pw, _c = eos(r[nz - 1, i] + 0.5 * ra[i], p)
        out_z[nz - 1, i] -= Pw * idz

@numba.njit(inline="always")
def slope_col(q, k, n, odd, rmax, is_rho):
    """Limited z-slope of a column variable q at cell k (wall ghosts)."""
    if k == 0:
        if is_rho:
            ql = ghost_rho(q[0], q[1], rmax)
        else:
            ql = -q[0]
    else:
        ql = q[k - 1]
    if k == n - 1:
        if is_rho:
            qr = ghost_rho(q[n - 1], q[n - 2], rmax)
        else:
            qr = -q[n - 1]
    else:
        qr = q[k + 1]
    return mc(q[k] - ql, qr - q[k])

@numba.njit(cache=True)
def hyperbolic_column(eos, r, u, w, c, out_r, out_x, out_z, dz, ax, az, p, rmax):
    """The same scheme for a periodic 1D column (nx = 1, 1D arrays): only z faces act."""
    nz = r.shape[0]
    idz = 1.0 / dz
    for k in range(nz):
        out_r[k] = 0.0
        out_x[k] = r[k] * ax
        out_z[k] = r[k] * az
    sra = slope_col(r, 0, nz, True, rmax, True)
    sua = slope_col(u, 0, nz, True, rmax, False)
    swa = slope_col(w, 0, nz, True, rmax, False)
    Pw, _c = eos(r[0] - 0.5 * sra, p)
    out_z[0] += Pw * idz
    for b in range(1, nz):
        a = b - 1
        srb = slope_col(r, b, nz, True, rmax, True)
        sub = slope_col(u, b, nz, True, rmax, False)
        swb = slope_col(w, b, nz, True, rmax, False)
        sp = max(abs(w[a]) + c[a], abs(w[b]) + c[b])
        f0, f1, f2 = rusanov(eos, r[a] + 0.5 * sra, w[a] + 0.5 * swa, u[a] + 0.5 * sua,
                             r[b] - 0.5 * srb, w[b] - 0.5 * swb, u[b] - 0.5 * sub, sp, p)
        out_r[a] -= f0 * idz
        out_z[a] -= f1 * idz
        out_x[a] -= f2 * idz
        out_r[b] += f0 * idz
        out_z[b] += f1 * idz
        out_x[b] += f2 * idz
        sra, sua, swa = srb, sub, swb
    Pw, _c = eos(r[nz - 1] + 0.5 * sra, p)
    out_z[nz - 1] -= Pw * idz

@numba.njit(cache=True)
def viscous(r, u, w, out_x, out_z, dx, dz, nu, chi, periodic):
    """out += ρ ν [∇²v + χ∇(∇·v)] with odd (no-slip) ghosts; adds, does not overwrite."""
    nz, nx = r.shape
    ix2 = 1.0 / (dx * dx)
    iz2 = 1.0 / (dz * dz)
    ixz = 0.25 / (dx * dz)
    for k in range(nz):
        for i in range(nx):
            u0 = u[k, i]
            w0 = w[k, i]
            # x neighbours
            if periodic:
                il = (i - 1) % nx
                ir = (i + 1) % nx
                uw = u[k, il]
                ue = u[k, ir]
                ww = w[k, il]
                we = w[k, ir]
            else:
                if i > 0:
                    uw = u[k, i - 1]
                    ww = w[k, i - 1]
                else:
                    uw = -u0
                    ww = -w0
                if i < nx - 1:
                    ue = u[k, i + 1]
                    we = w[k, i + 1]
                else:
                    ue = -u0
                    we = -w0
            if k > 0:
                us = u[k - 1, i]
                ws = w[k - 1, i]
            else:
                us = -u0
                ws = -w0
            if k < nz - 1:
                un = u[k + 1, i]
                wn = w[k + 1, i]
            else:
                un = -u0
                wn = -w0
            uxx = (uw - 2.0 * u0 + ue) * ix2
            uzz = (us - 2.0 * u0 + un) * iz2
            wxx = (ww - 2.0 * w0 + we) * ix2
            wzz = (ws - 2.0 * w0 + wn) * iz2
            lx = uxx + uzz
            lz = wxx + wzz
            if chi != 0.0:
                # mixed derivatives from the four diagonal neighbours (odd ghosts in each direction)
                s_u = 0.0
                s_w = 0.0
                for dk in (-1, 1):
                    for di in (-1, 1):
                        kk = k + dk
                        ii = i + di
                        sg = 1.0
                        if kk < 0 or kk > nz - 1:
                            kk = k
                            sg = -sg
                        if periodic:
                            ii = ii % nx
                        elif ii < 0 or ii > nx - 1:
                            ii = i
                            sg = -sg
                        uv = sg * u[kk, ii]  # odd reflection across each wall crossed
                        wv = sg * w[kk, ii]
                        s_u += dk * di * uv
                        s_w += dk * di * wv
                lx += chi * (uxx + s_w * ixz)
                lz += chi * (wzz + s_u * ixz)
            out_x[k, i] += r[k, i] * nu * lx
            out_z[k, i] += r[k, i] * nu * lz

@numba.njit(cache=True)
def scan(r, u, w, c, p, rmax, idx, idz):
    """Largest advective rate (|u|+c)/dx + (|w|+c)/dz and its cell; first bad cell and why.

    bad: 0 ok, 1 not finite, 2 ρ ≤ 0, 3 ρ ≥ ρmax.
    """
    nz, nx = r.shape
    best = 0.0
    kb = 0
    ib = 0
    for k in range(nz):
        for i in range(nx):
            rho = r[k, i]
            if rho <= 0.0:
                return best, k, i, 2
            if not (math.isfinite(rho) and math.isfinite(u[k, i]) and math.isfinite(w[k, i])):
                return best, k, i, 1
            if rho >= rmax:
                return best, k, i, 3
            cc = c[k, i]
            rate = (abs(u[k, i]) + cc) * idx + (abs(w[k, i]) + cc) * idz
            if not math.isfinite(rate):
                return best, k, i, 1
            if rate > best:
                best = rate
                kb = k
                ib = i
    return best, kb, ib, 0



for _kernel in (primitives, hyperbolic, hyperbolic_column, viscous, scan):
    tolerant_cache(_kernel)

class NumbaKernels:
    """The compiled kernels bound to one pressure law (same interface as `NumpyKernels`)."""
    name = "numba"

    def __init__(self, eos):
        self.eos = kernel_eos(eos)

    def primitives(self, r, mx, mz, u, w, c, p):
        primitives(self.eos, r, mx, mz, u, w, c, p)

    def hyperbolic(self, r, u, w, c, out_r, out_x, out_z, dx, dz, ax, az, p, rmax, periodic):
        if periodic and r.shape[1] == 1:
            hyperbolic_column(self.eos, r[:, 0], u[:, 0], w[:, 0], c[:, 0], out_r[:, 0], out_x[:, 0],
                              out_z[:, 0], dz, ax, az, p, rmax)
        else:
            hyperbolic(self.eos, r, u, w, c, out_r, out_x, out_z, dx, dz, ax, az, p, rmax, periodic)

    def viscous(self, r, u, w, out_x, out_z, dx, dz, nu, chi, periodic):
        viscous(r, u, w, out_x, out_z, dx, dz, nu, chi, periodic)

    def scan(self, r, u, w, c, p, rmax, idx, idz):
        return scan(r, u, w, c, p, rmax, idx, idz)

