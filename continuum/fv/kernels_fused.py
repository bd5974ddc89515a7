"""One Runge–Kutta stage of the finite-volume scheme as ONE compiled pass over the grid.

    out = (a·U0 + b·(Us + dt·L(Us))) / d,   L = −∇·F + ρ(ax, az) [+ ρν(∇²v + χ∇(∇·v))] [+ S]

The scheme is the one of `kernels_numpy` (the reference) and `kernels_numba` (the operators
one by one): MUSCL in the primitives with the MC limiter, Rusanov fluxes with the cell wave
speeds, exact wall fluxes (0, P(ρ_wall), 0), odd velocity ghosts, clipped linear density ghosts.

How it runs: rows are swept bottom to top. Each row's primitives (ρ, vx, vz, c) are computed
once, into a ring of four ghost-padded rows (the ghosts — walls, periodic wrap, the ghost rows
below the floor and above the lid — are ordinary entries, so every inner loop is branch-free
and vectorises). Each face flux is computed once: the x-faces of a row into a row buffer, the
z-face above a row is kept for the row above. The update, the viscous stencil and the RK
combination are applied in the same row loop, so the only full-grid traffic is reading Us and
U0 and writing out (72 B per cell). `fused_stage_rows` runs blocks of rows on the cores
(`prange`); a block recomputes the two rows of primitives below it.

A 1D column (periodic x, nx = 1) is not handled here (see `Scheme.stage`).
"""
from __future__ import annotations

import math

from granconv.numba_import import numba
import numpy as np

from continuum.fv.jit import tolerant_cache

# contract: a·b + c may become one fused multiply-add (differences of round-off size only)
_FM = {"contract"}
_OPTS = dict(cache=True, error_model="numpy", boundscheck=False, fastmath=_FM)


@numba.njit(inline="always", fastmath=_FM)
def mc(dm, dp):
    """MC-limited slope, branch-free (selects): 0 at extrema, else minmod-like of (½(dm+dp), 2dm, 2dp)."""
    s = 0.5 * (dm + dp)
    pos = min(min(s, 2.0 * dm), 2.0 * dp)
    neg = max(max(s, 2.0 * dm), 2.0 * dp)
    lim = pos if dm > 0.0 else neg
    return lim if dm * dp > 0.0 else 0.0


@numba.njit(inline="always", fastmath=_FM)
def ghost_rho(r0, r1, rmax):
    return min(max(2.0 * r0 - r1, 0.5 * r0), 0.5 * (r0 + rmax))


@numba.njit(inline="always", fastmath=_FM)
def _fill_row(eos, Us, kk, R, V, W, C, j, p, nx, periodic):
    """Primitives of grid row kk into ring slot j (cells at 1..nx, x-ghosts at 0 and nx+1)."""
    for i in range(nx):
        r = Us[0, kk, i]
        inv = 1.0 / r
        u = Us[1, kk, i] * inv
        w = Us[2, kk, i] * inv
        _P, c2 = eos(r, p)
        c = math.sqrt(max(c2, 0.0))
        ok = r > 0.0
        R[j, i + 1] = r
        V[j, i + 1] = u if ok else math.nan
        W[j, i + 1] = w if ok else math.nan
        C[j, i + 1] = c if ok else math.nan


@numba.njit(inline="always", fastmath=_FM)
def _x_ghosts(R, V, W, C, j, nx, periodic, rmax):
    if periodic:
        R[j, 0], V[j, 0], W[j, 0], C[j, 0] = R[j, nx], V[j, nx], W[j, nx], C[j, nx]
        R[j, nx + 1], V[j, nx + 1], W[j, nx + 1], C[j, nx + 1] = R[j, 1], V[j, 1], W[j, 1], C[j, 1]
    else:
        R[j, 0] = ghost_rho(R[j, 1], R[j, 2], rmax)
        V[j, 0], W[j, 0], C[j, 0] = -V[j, 1], -W[j, 1], C[j, 1]
        R[j, nx + 1] = ghost_rho(R[j, nx], R[j, nx - 1], rmax)
        V[j, nx + 1], W[j, nx + 1], C[j, nx + 1] = -V[j, nx], -W[j, nx], C[j, nx]


@numba.njit(inline="always", fastmath=_FM)
def _load_row(eos, Us, kk, R, V, W, C, p, nx, nz, periodic, rmax):
    """Ring slot of row kk (−1 ≤ kk ≤ nz): a grid row, or a ghost row below the floor / above the lid."""
    j = (kk + 4) & 3
    if 0 <= kk < nz:
        _fill_row(eos, Us, kk, R, V, W, C, j, p, nx, periodic)
        _x_ghosts(R, V, W, C, j, nx, periodic, rmax)
        return
    k0, k1 = (0, 1) if kk < 0 else (nz - 1, nz - 2)
    _fill_row(eos, Us, k0, R, V, W, C, j, p, nx, periodic)
    _x_ghosts(R, V, W, C, j, nx, periodic, rmax)
    for i in range(nx + 2):  # odd in z (and, through the x-ghosts, odd in both at the corners)
        V[j, i] = -V[j, i]
        W[j, i] = -W[j, i]
    for i in range(nx):
        R[j, i + 1] = ghost_rho(Us[0, k0, i], Us[0, k1, i], rmax)


@numba.njit(inline="always", fastmath=_FM)
def _z_slopes(R, V, W, kk, SR, SU, SW, s, nx):
    """Limited z-slopes of (ρ, vx, vz) of grid row kk into slope slot s (needs ring rows kk−1..kk+1)."""
    jm, j0, jp = (kk + 3) & 3, (kk + 4) & 3, (kk + 5) & 3
    rm, r0, rp, vm, v0, vp, wm, w0, wp = R[jm], R[j0], R[jp], V[jm], V[j0], V[jp], W[jm], W[j0], W[jp]
    sr, su, sw = SR[s], SU[s], SW[s]
    for i in range(1, nx + 1):
        sr[i] = mc(r0[i] - rm[i], rp[i] - r0[i])
        su[i] = mc(v0[i] - vm[i], vp[i] - v0[i])
        sw[i] = mc(w0[i] - wm[i], wp[i] - w0[i])


@numba.njit(inline="always", fastmath=_FM)
def _rusanov(rL, nL, tL, PL, rR, nR, tR, PR, a):
    """Rusanov flux (mass, normal, tangential momentum) of face states L, R with pressures PL, PR.

    The pressures are evaluated by the caller, in the loop itself: a law called here would
    stay an out-of-line call (LLVM's inliner declines the bigger body) and block vectorisation.
    """
    mL = rL * nL
    mR = rR * nR
    f0 = 0.5 * (mL + mR) - 0.5 * a * (rR - rL)
    f1 = 0.5 * (mL * nL + PL + mR * nR + PR) - 0.5 * a * (mR - mL)
    f2 = 0.5 * (mL * tL + mR * tR) - 0.5 * a * (rR * tR - rL * tL)
    return f0, f1, f2


@numba.njit(inline="always", fastmath=_FM)
def _z_faces(eos, R, V, W, C, SR, SU, SW, kk, s, FZ, p, nx, nz):
    """Flux through the z-face above grid row kk (slopes of kk in slot s, of kk+1 in 1−s) into FZ.

    Fluxes are stored interleaved, FZ[3i + component] (a constant stride: LLVM vectorises the stores).
    """
    j0 = (kk + 4) & 3
    if kk == nz - 1:  # the lid: no mass, no convected momentum, the wall pressure
        for i in range(1, nx + 1):
            Pw, _c = eos(R[j0, i] + 0.5 * SR[s, i], p)
            FZ[3 * i + 0] = 0.0
            FZ[3 * i + 1] = Pw
            FZ[3 * i + 2] = 0.0
        return
    jp = (kk + 5) & 3
    t = 1 - s
    r0, v0, w0, c0, rp, vp, wp, cp = R[j0], V[j0], W[j0], C[j0], R[jp], V[jp], W[jp], C[jp]
    sr0, su0, sw0, srp, sup, swp = SR[s], SU[s], SW[s], SR[t], SU[t], SW[t]
    for i in range(1, nx + 1):
        a = max(abs(w0[i]) + c0[i], abs(wp[i]) + cp[i])
        rL = r0[i] + 0.5 * sr0[i]
        rR = rp[i] - 0.5 * srp[i]
        PL, _c = eos(rL, p)
        PR, _c = eos(rR, p)
        f0, f1, f2 = _rusanov(rL, w0[i] + 0.5 * sw0[i], v0[i] + 0.5 * su0[i], PL,
                              rR, wp[i] - 0.5 * swp[i], vp[i] - 0.5 * sup[i], PR, a)
        FZ[3 * i + 0] = f0
        FZ[3 * i + 1] = f1  # normal (z) momentum
        FZ[3 * i + 2] = f2  # tangential (x) momentum


@numba.njit(inline="always", fastmath=_FM)
def _floor_faces(eos, R, SR, FZ, p, nx):
    """The floor face below row 0 (slopes of row 0 in slot 0)."""
    j0 = 0 & 3
    for i in range(1, nx + 1):
        Pw, _c = eos(R[j0, i] - 0.5 * SR[0, i], p)
        FZ[3 * i + 0] = 0.0
        FZ[3 * i + 1] = Pw
        FZ[3 * i + 2] = 0.0


@numba.njit(inline="always", fastmath=_FM)
def _x_faces(eos, R, V, W, C, kk, XR, XU, XW, FX, p, nx, periodic):
    """x-slopes of grid row kk and the fluxes through its nx+1 x-faces (face f left of cell f).

    The face loop runs over the left cell g (face g + 1): indexing with `f - 1` from a loop starting
    at 2 kept LLVM from proving the index non-negative, so every load carried numba's wraparound
    select and the loop stayed scalar (7× slower, measured)."""
    j = (kk + 4) & 3
    r_, v_, w_, c_ = R[j], V[j], W[j], C[j]
    for i in range(1, nx + 1):
        XR[i] = mc(r_[i] - r_[i - 1], r_[i + 1] - r_[i])
        XU[i] = mc(v_[i] - v_[i - 1], v_[i + 1] - v_[i])
        XW[i] = mc(w_[i] - w_[i - 1], w_[i + 1] - w_[i])
    for g in range(1, nx):  # interior faces f = g + 1, between padded cells g and g + 1
        f = g + 1
        a = max(abs(v_[g]) + c_[g], abs(v_[f]) + c_[f])
        rL = r_[g] + 0.5 * XR[g]
        rR = r_[f] - 0.5 * XR[f]
        PL, _c = eos(rL, p)
        PR, _c = eos(rR, p)
        f0, f1, f2 = _rusanov(rL, v_[g] + 0.5 * XU[g], w_[g] + 0.5 * XW[g], PL,
                              rR, v_[f] - 0.5 * XU[f], w_[f] - 0.5 * XW[f], PR, a)
        FX[3 * f + 0] = f0
        FX[3 * f + 1] = f1
        FX[3 * f + 2] = f2
    if periodic:  # the face between the last and the first cell, counted at both ends
        a = max(abs(V[j, nx]) + C[j, nx], abs(V[j, 1]) + C[j, 1])
        rL = R[j, nx] + 0.5 * XR[nx]
        rR = R[j, 1] - 0.5 * XR[1]
        PL, _c = eos(rL, p)
        PR, _c = eos(rR, p)
        f0, f1, f2 = _rusanov(rL, V[j, nx] + 0.5 * XU[nx], W[j, nx] + 0.5 * XW[nx], PL,
                              rR, V[j, 1] - 0.5 * XU[1], W[j, 1] - 0.5 * XW[1], PR, a)
        FX[3 * 1 + 0], FX[3 * 1 + 1], FX[3 * 1 + 2] = f0, f1, f2
        FX[3 * (nx + 1) + 0], FX[3 * (nx + 1) + 1], FX[3 * (nx + 1) + 2] = f0, f1, f2
    else:
        PL, _c = eos(R[j, 1] - 0.5 * XR[1], p)
        PR, _c = eos(R[j, nx] + 0.5 * XR[nx], p)
        FX[3 * 1 + 0], FX[3 * 1 + 1], FX[3 * 1 + 2] = 0.0, PL, 0.0
        FX[3 * (nx + 1) + 0], FX[3 * (nx + 1) + 1], FX[3 * (nx + 1) + 2] = 0.0, PR, 0.0


@numba.njit(inline="always", fastmath=_FM)
def _update_row(U0, Us, out, src, has_src, kk, R, V, W, FX, FZL, FZH, a0, b, d, dt, idx, idz, ax, az,
                nu, chi, ix2, iz2, ixz, nx):
    """out[:, kk] = (a·U0 + b·(Us + dt·L)) / d for grid row kk (fluxes in FX, FZL below, FZH above)."""
    jm, j0, jp = (kk + 3) & 3, (kk + 4) & 3, (kk + 5) & 3
    r_, vm, v0, vp, wm, w0, wp = R[j0], V[jm], V[j0], V[jp], W[jm], W[j0], W[jp]
    a0r, a0x, a0z, usr, usx, usz = U0[0, kk], U0[1, kk], U0[2, kk], Us[0, kk], Us[1, kk], Us[2, kk]
    o_r, o_x, o_z = out[0, kk], out[1, kk], out[2, kk]
    for c in range(nx):  # cell c is padded entry i = c + 1; its x-faces are FX[3i..] and FX[3i + 3..]
        i = c + 1
        r = r_[i]
        lr = -(FX[3 * i + 3 + 0] - FX[3 * i + 0]) * idx + -(FZH[3 * i + 0] - FZL[3 * i + 0]) * idz
        lx = r * ax + -(FX[3 * i + 3 + 1] - FX[3 * i + 1]) * idx + -(FZH[3 * i + 2] - FZL[3 * i + 2]) * idz
        lz = r * az + -(FX[3 * i + 3 + 2] - FX[3 * i + 2]) * idx + -(FZH[3 * i + 1] - FZL[3 * i + 1]) * idz
        if nu != 0.0:
            u0 = v0[i]
            ww = w0[i]
            uxx = (v0[c] - 2.0 * u0 + v0[i + 1]) * ix2
            uzz = (vm[i] - 2.0 * u0 + vp[i]) * iz2
            wxx = (w0[c] - 2.0 * ww + w0[i + 1]) * ix2
            wzz = (wm[i] - 2.0 * ww + wp[i]) * iz2
            vx = uxx + uzz
            vz = wxx + wzz
            if chi != 0.0:
                wxz = (wp[i + 1] - wp[c] - wm[i + 1] + wm[c]) * ixz
                uxz = (vp[i + 1] - vp[c] - vm[i + 1] + vm[c]) * ixz
                vx = vx + chi * (uxx + wxz)
                vz = vz + chi * (wzz + uxz)
            lx = lx + r * nu * vx
            lz = lz + r * nu * vz
        if has_src:
            lr = lr + src[0, kk, c]
            lx = lx + src[1, kk, c]
            lz = lz + src[2, kk, c]
        o_r[c] = (a0 * a0r[c] + b * (usr[c] + dt * lr)) / d
        o_x[c] = (a0 * a0x[c] + b * (usx[c] + dt * lx)) / d
        o_z[c] = (a0 * a0z[c] + b * (usz[c] + dt * lz)) / d


@numba.njit(**_OPTS)
def stage_block(eos, U0, Us, out, src, has_src, k_lo, k_hi, a0, b, d, dt, dx, dz, ax, az, p, rmax,
                nu, chi, periodic, scan, rowscan, relax, rcoef, post):
    """The stage for grid rows k_lo ≤ k < k_hi (reads Us rows k_lo−2 … k_hi+1). Each output row, while in
    cache: with `post`, the model's relaxation with the coefficients rcoef (`_relax_row`); with `scan`, its scan
    (`scan_row` into rowscan[k])."""
    nz, nx = Us.shape[1], Us.shape[2]
    idx, idz = 1.0 / dx, 1.0 / dz
    ix2, iz2, ixz = 1.0 / (dx * dx), 1.0 / (dz * dz), 0.25 / (dx * dz)
    R = np.empty((4, nx + 2))
    V = np.empty((4, nx + 2))
    W = np.empty((4, nx + 2))
    C = np.empty((4, nx + 2))
    SR = np.empty((2, nx + 2))
    SU = np.empty((2, nx + 2))
    SW = np.empty((2, nx + 2))
    XR = np.empty(nx + 2)
    XU = np.empty(nx + 2)
    XW = np.empty(nx + 2)
    FX = np.empty(3 * (nx + 2))
    FZL = np.empty(3 * (nx + 2))  # the z-face below the current row
    FZH = np.empty(3 * (nx + 2))  # and above it
    RB = np.empty(nx)  # the scan's rates and codes of one row
    CB = np.empty(nx)
    # prologue: ring rows k_lo−1 … k_lo+1, the slopes of row k_lo, the z-face below it
    if k_lo == 0:
        for kk in (-1, 0, 1):
            _load_row(eos, Us, kk, R, V, W, C, p, nx, nz, periodic, rmax)
        _z_slopes(R, V, W, 0, SR, SU, SW, 0, nx)
        _floor_faces(eos, R, SR, FZL, p, nx)
    else:
        for kk in range(k_lo - 2, k_lo + 2):
            _load_row(eos, Us, kk, R, V, W, C, p, nx, nz, periodic, rmax)
        _z_slopes(R, V, W, k_lo - 1, SR, SU, SW, 1, nx)
        _z_slopes(R, V, W, k_lo, SR, SU, SW, 0, nx)
        _z_faces(eos, R, V, W, C, SR, SU, SW, k_lo - 1, 1, FZL, p, nx, nz)
    s = 0  # slope slot of the current row
    for kk in range(k_lo, k_hi):
        if kk + 2 <= nz:
            _load_row(eos, Us, kk + 2, R, V, W, C, p, nx, nz, periodic, rmax)
        if kk + 1 < nz:
            _z_slopes(R, V, W, kk + 1, SR, SU, SW, 1 - s, nx)
        _z_faces(eos, R, V, W, C, SR, SU, SW, kk, s, FZH, p, nx, nz)
        _x_faces(eos, R, V, W, C, kk, XR, XU, XW, FX, p, nx, periodic)
        _update_row(U0, Us, out, src, has_src, kk, R, V, W, FX, FZL, FZH, a0, b, d, dt, idx, idz, ax, az,
                    nu, chi, ix2, iz2, ixz, nx)
        if post:
            _relax_row(relax, out, out, kk, rcoef, False, nx)
        if scan:
            scan_row(eos, out, kk, RB, CB, rowscan, p, rmax, idx, idz, nx)
        s = 1 - s
        FZL, FZH = FZH, FZL


@numba.njit(**_OPTS)
def fused_stage(eos, U0, Us, out, src, has_src, a0, b, d, dt, dx, dz, ax, az, p, rmax, nu, chi, periodic,
                scan, rowscan, relax, rcoef, post):
    """One RK stage on one core: out = (a0·U0 + b·(Us + dt·L(Us))) / d (then relaxed and scanned, see
    `stage_block`)."""
    stage_block(eos, U0, Us, out, src, has_src, 0, Us.shape[1], a0, b, d, dt, dx, dz, ax, az, p, rmax,
                nu, chi, periodic, scan, rowscan, relax, rcoef, post)


def prefer_openmp() -> str:
    """Ask numba for its OpenMP thread pool, if the pool has not started yet; returns the layer in use or asked.

    Why: with numba's default order (TBB first, when the tbb package is installed, as here) the two
    bands of `fused_stage_rows` ran one after the other on ONE thread (measured with a cycle counter
    per band: same thread id, the second band starting when the first ended; 2 threads / 1 thread
    0.74–0.86×). OpenMP's static schedule runs band q on thread q, every stage, so each core keeps its
    band in its own cache. A layer the user names (NUMBA_THREADING_LAYER) is kept."""
    import os
    from numba.np.ufunc import parallel
    if parallel._is_initialized:
        return numba.threading_layer()
    if str(numba.config.THREADING_LAYER).lower() != "default":
        return str(numba.config.THREADING_LAYER)
    order = ["omp", "tbb", "workqueue"]
    os.environ["NUMBA_THREADING_LAYER_PRIORITY"] = " ".join(order)  # numba re-reads its config from the environment
    numba.config.THREADING_LAYER_PRIORITY = order
    return "omp"


@numba.njit(parallel=True, **_OPTS)
def fused_stage_rows(eos, U0, Us, out, src, has_src, a0, b, d, dt, dx, dz, ax, az, p, rmax, nu, chi, periodic,
                     scan, rowscan, relax, rcoef, post, blocks):
    """The same stage with the rows split into `blocks` bands run in parallel (prange)."""
    nz = Us.shape[1]
    for q in numba.prange(blocks):
        stage_block(eos, U0, Us, out, src, has_src, q * nz // blocks, (q + 1) * nz // blocks, a0, b, d, dt,
                    dx, dz, ax, az, p, rmax, nu, chi, periodic, scan, rowscan, relax, rcoef, post)


@numba.njit(inline="always", fastmath=_FM)
def cell_rate(eos, rho, m1, m2, p, idx, idz):
    """(|vx|+c)/dx + (|vz|+c)/dz of one cell, and its vx, vz."""
    inv = 1.0 / rho
    u = m1 * inv
    w = m2 * inv
    _P, c2 = eos(rho, p)
    cc = math.sqrt(max(c2, 0.0))
    return (abs(u) + cc) * idx + (abs(w) + cc) * idz, u, w


@numba.njit(inline="always", fastmath=_FM)
def scan_cell(eos, rho, m1, m2, p, rmax, idx, idz):
    """(rate, bad code) of one cell; codes as `Scheme.scan`, first failing test wins."""
    rate, u, w = cell_rate(eos, rho, m1, m2, p, idx, idz)
    finite = math.isfinite(rho) and math.isfinite(u) and math.isfinite(w)
    code = 2.0 if rho <= 0.0 else (1.0 if not finite else (3.0 if rho >= rmax else
                                                          (0.0 if math.isfinite(rate) else 1.0)))
    return rate, code


@numba.njit(error_model="numpy", boundscheck=False, fastmath=_FM)
def row_rates(eos, u0, u1, u2, RB, p, rmax, idx, idz, nx):
    """RB[i] = the rate of each cell of a row; returns how many cells are not plainly good (0 < ρ < rmax and a
    finite rate, which implies finite vx, vz: such a cell has code 0).

    A function of its own, NOT inlined: inlined into the kernels this loop stayed scalar (5.3–6.4 against
    1.4–1.6 ns a cell, measured; LLVM vectorises it only when compiled alone)."""
    nbad = 0
    for i in range(nx):
        rho = u0[i]
        rate, _u, _w = cell_rate(eos, rho, u1[i], u2[i], p, idx, idz)
        RB[i] = rate
        nbad += 0 if (rho > 0.0) & (rho < rmax) & (rate < math.inf) else 1
    return nbad


@numba.njit(error_model="numpy", boundscheck=False, fastmath={"nnan", "ninf", "nsz", "reassoc", "contract"})
def row_max(RB, nx):
    """max(0, RB[:nx]) of finite rates (a max is exact in any order, so the reduction may be vectorised)."""
    m = 0.0
    for i in range(nx):
        r = RB[i]
        m = r if r > m else m
    return m


@numba.njit(inline="always", fastmath=_FM)
def scan_row(eos, U, kk, RB, CB, rowscan, p, rmax, idx, idz, nx):
    """rowscan[kk] = (largest rate, its first i, 0) of row kk, or (rate so far, i, code) of its first bad cell.

    A row of plainly good cells (the rule) costs one vectorised pass for the rates, a max and a search for its
    first index; a row with a suspect cell gets the cell-by-cell codes (the first failing test wins)."""
    u0, u1, u2 = U[0, kk], U[1, kk], U[2, kk]
    if row_rates(eos, u0, u1, u2, RB, p, rmax, idx, idz, nx) == 0:
        best = row_max(RB, nx)
        ib = 0
        for i in range(nx):
            if RB[i] == best:
                ib = i
                break
        rowscan[kk, 0], rowscan[kk, 1], rowscan[kk, 2] = best, ib, 0.0
        return
    for i in range(nx):
        RB[i], CB[i] = scan_cell(eos, u0[i], u1[i], u2[i], p, rmax, idx, idz)
    best, ib, code = 0.0, 0, 0.0
    for i in range(nx):
        if CB[i] != 0.0:
            ib, code = i, CB[i]
            break
        if RB[i] > best:
            best, ib = RB[i], i
    rowscan[kk, 0], rowscan[kk, 1], rowscan[kk, 2] = best, ib, code


@numba.njit(**_OPTS)
def reduce_scan(rowscan):
    """(rate, k, i, code) of the whole grid from the row scans: the first bad row, else the largest rate."""
    best, kb, ib = 0.0, 0, 0
    for k in range(rowscan.shape[0]):
        if rowscan[k, 2] != 0.0:
            return best, k, int(rowscan[k, 1]), int(rowscan[k, 2])
        if rowscan[k, 0] > best:
            best, kb, ib = rowscan[k, 0], k, int(rowscan[k, 1])
    return best, kb, ib, 0


@numba.njit(**_OPTS)
def scan_state(eos, U, p, rmax, idx, idz):
    """(largest (|vx|+c)/dx + (|vz|+c)/dz, its k, i, bad code) straight from the state; codes as `Scheme.scan`."""
    nz, nx = U.shape[1], U.shape[2]
    rowscan = np.empty((nz, 3))
    RB = np.empty(nx)
    CB = np.empty(nx)
    for k in range(nz):
        scan_row(eos, U, k, RB, CB, rowscan, p, rmax, idx, idz, nx)
        if rowscan[k, 2] != 0.0:
            break
    return reduce_scan(rowscan[:k + 1])


@numba.njit(error_model="numpy", boundscheck=False, fastmath=_FM)
def _relax_row(relax, S, out, kk, rcoef, copy, nx):
    """out[:, kk] = S[:, kk] after the model's stiff relaxation: its `relax_momentum` with the coefficients
    rcoef, in place on out's row (ρ and ρvx kept; with `copy`, S's row is copied there first, else out is S).
    Not inlined (see `row_rates`)."""
    if copy:
        for v in range(3):
            for i in range(nx):
                out[v, kk, i] = S[v, kk, i]
    relax(out[0, kk:kk + 1], out[2, kk:kk + 1], rcoef)


@numba.njit(**_OPTS)
def relax_block(relax, U, out, k_lo, k_hi, rcoef, copy, eos, scan, rowscan, p, rmax, idx, idz):
    """Rows k_lo ≤ k < k_hi of out = U after a model's stiff relaxation over h, row by row in one pass
    (`_relax_row`; with `scan`, each row scanned as `stage_block` does); `copy` = out is not U."""
    nx = U.shape[2]
    RB = np.empty(nx)
    CB = np.empty(nx)
    for k in range(k_lo, k_hi):
        _relax_row(relax, U, out, k, rcoef, copy, nx)
        if scan:
            scan_row(eos, out, k, RB, CB, rowscan, p, rmax, idx, idz, nx)


@numba.njit(**_OPTS)
def relax_state(relax, U, out, rcoef, copy, eos, scan, rowscan, p, rmax, idx, idz):
    """The whole grid of `relax_block` on one core."""
    relax_block(relax, U, out, 0, U.shape[1], rcoef, copy, eos, scan, rowscan, p, rmax, idx, idz)


@numba.njit(parallel=True, **_OPTS)
def relax_state_rows(relax, U, out, rcoef, copy, eos, scan, rowscan, p, rmax, idx, idz, blocks):
    """The same with the rows split into `blocks` bands run in parallel (rows are independent: no halo)."""
    nz = U.shape[1]
    for q in numba.prange(blocks):
        relax_block(relax, U, out, q * nz // blocks, (q + 1) * nz // blocks, rcoef, copy, eos, scan, rowscan, p,
                    rmax, idx, idz)


@numba.njit(inline="always", error_model="numpy", boundscheck=False)
def _trapezoid_block(integral, U, Un, h, k_lo, k_hi):
    """integral += h·(U + Un) on rows k_lo ≤ k < k_hi (no fastmath: rounded as numpy rounds it)."""
    for v in range(U.shape[0]):
        for k in range(k_lo, k_hi):
            a, u, w = integral[v, k], U[v, k], Un[v, k]
            for i in range(U.shape[2]):
                a[i] += h * (u[i] + w[i])


@numba.njit(cache=True, error_model="numpy", boundscheck=False)
def trapezoid_add(integral, U, Un, h):
    """integral += h·(U + Un) in one pass, rounded as numpy rounds `integral += h * (U + Un)` (no fastmath,
    so no fused multiply-add: the time loop's averages stay bitwise those of the numpy expression, which
    made two temporaries of the state and three passes over it: 9 % of a step at 128², measured)."""
    _trapezoid_block(integral, U, Un, h, 0, U.shape[1])


@numba.njit(parallel=True, cache=True, error_model="numpy", boundscheck=False)
def trapezoid_add_rows(integral, U, Un, h, blocks):
    """`trapezoid_add` with the rows split into `blocks` bands run in parallel (the same operations per element,
    so the same bits): on two threads it would otherwise be a serial part of every step."""
    nz = U.shape[1]
    for q in numba.prange(blocks):
        _trapezoid_block(integral, U, Un, h, q * nz // blocks, (q + 1) * nz // blocks)


@numba.njit(cache=True)
def no_relax(rho, mz, c):
    """The relaxation argument of the stage for a model without one (`post` is then False: never called)."""
    return


for _kernel in (fused_stage, fused_stage_rows, scan_state, reduce_scan, relax_state, relax_state_rows,
                trapezoid_add, trapezoid_add_rows):
    tolerant_cache(_kernel)
