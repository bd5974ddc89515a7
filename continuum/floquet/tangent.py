"""Tangent-linear kernels of model A about the 1D base state, for perturbations ~ exp(iqx).

Perturbation (real form): rho = rho0 + r(z,t) cos qx, w = w0 + w1(z,t) cos qx, u = u1(z,t) sin qx
(u1 carries the phase i). Linearised model A:
    r_t  = -q rho0 u1 - d_z(rho0 w1 + r w0)
    u1_t = -w0 d_z u1 + q P'(rho0) r/rho0 + nu[d_zz u1 - q^2 u1] - nu chi q (q u1 + d_z w1)
    w1_t = -d_z(w0 w1) - [d_z(P' r) - P0_z r/rho0]/rho0 + nu[d_zz w1 - q^2 w1] + nu chi d_z(q u1 + d_z w1)
P is the model's own numba `eos(rho, params)` (P and P' = c²), passed to the kernels.
The z-discretisation is the exact Jacobian of `base_state.base_rhs` (same staggered grid: r and u1 in
cells, w1 on faces, u1 = w1 = 0 on the walls via odd ghosts / wall faces), the x-derivative is exact
(Fourier), and RK4 is linearised stage by stage using the stored base stages, so at q = 0 the
propagator over a period is exactly the derivative of the discrete period map (Newton uses it).
Blocks: arrays (nz, m) / (nz+1, m) hold m perturbations at once (`lin_period`, the first kernel, kept
as the reference); `period_map` runs `lin_period_rows`: coefficients of the base state precomputed once,
vectors as rows (m, nz), one q per row.
"""
from __future__ import annotations

import math

import numpy as np
from granconv.numba_import import njit


@njit(cache=True)
def lin_rhs(y0, n, q, dz, eos, p, nu, chi, R, W, U, dR, dW, dU):
    """Linear RHS for a block; y0 = base stage state (rho0[n], w0[n+1])."""
    m = R.shape[1]
    inv = 1.0 / dz
    inv2 = inv * inv
    for i in range(n):
        r0 = y0[i]
        cs2r = eos(r0, p)[1] / r0
        wc = 0.5 * (y0[n + i] + y0[n + i + 1])
        for k in range(m):
            um = U[i - 1, k] if i > 0 else -U[0, k]
            up = U[i + 1, k] if i < n - 1 else -U[n - 1, k]
            uc = U[i, k]
            div = q * uc + (W[i + 1, k] - W[i, k]) * inv
            dU[i, k] = (-wc * (up - um) * 0.5 * inv + q * cs2r * R[i, k]
                        + nu * ((up - 2.0 * uc + um) * inv2 - q * q * uc) - nu * chi * q * div)
            dR[i, k] = -q * r0 * uc
    for j in range(1, n):
        rb = 0.5 * (y0[j - 1] + y0[j])
        wj = y0[n + j]
        for k in range(m):
            F = (W[j, k] * rb + wj * 0.5 * (R[j - 1, k] + R[j, k])) * inv
            dR[j - 1, k] -= F
            dR[j, k] += F
    for k in range(m):
        dW[0, k] = 0.0
        dW[n, k] = 0.0
    for j in range(1, n):
        rl = y0[j - 1]
        rr = y0[j]
        rb = 0.5 * (rl + rr)
        Pr, a = eos(rr, p)
        Pl, c = eos(rl, p)
        dP0 = Pr - Pl
        wm = y0[n + j - 1]
        wp = y0[n + j + 1]
        for k in range(m):
            pres = -(a * R[j, k] - c * R[j - 1, k]) * inv / rb + dP0 * inv / (rb * rb) * 0.5 * (R[j - 1, k] + R[j, k])
            adv = -(wp * W[j + 1, k] - wm * W[j - 1, k]) * 0.5 * inv
            lap = (W[j + 1, k] - 2.0 * W[j, k] + W[j - 1, k]) * inv2
            ddiv = (q * (U[j, k] - U[j - 1, k]) + (W[j + 1, k] - 2.0 * W[j, k] + W[j - 1, k]) * inv) * inv
            dW[j, k] = pres + adv + nu * (lap - q * q * W[j, k]) + nu * chi * ddiv


@njit(cache=True)
def _axpy_stage(R, W, U, h, kR, kW, kU, sR, sW, sU, aR, aW, aU, c):
    """s = y + h k;  a += c k  (fused loops, no temporaries)."""
    n, m = R.shape
    for i in range(n):
        for k in range(m):
            sR[i, k] = R[i, k] + h * kR[i, k]
            sU[i, k] = U[i, k] + h * kU[i, k]
            aR[i, k] += c * kR[i, k]
            aU[i, k] += c * kU[i, k]
    for i in range(n + 1):
        for k in range(m):
            sW[i, k] = W[i, k] + h * kW[i, k]
            aW[i, k] += c * kW[i, k]


@njit(cache=True)
def lin_period(stages, n, q, dz, eos, p, nu, chi, dt, R, W, U):
    """Advance the block (R, W, U) over the stored steps (one period) with linearised RK4, in place."""
    nsteps = stages.shape[0]
    m = R.shape[1]
    kR = np.empty((n, m)); kW = np.empty((n + 1, m)); kU = np.empty((n, m))
    sR = np.empty((n, m)); sW = np.empty((n + 1, m)); sU = np.empty((n, m))
    aR = np.empty((n, m)); aW = np.empty((n + 1, m)); aU = np.empty((n, m))
    for k in range(m):
        W[0, k] = 0.0
        W[n, k] = 0.0
    h = 0.5 * dt
    for s in range(nsteps):
        aR[:, :] = 0.0; aW[:, :] = 0.0; aU[:, :] = 0.0
        lin_rhs(stages[s, 0], n, q, dz, eos, p, nu, chi, R, W, U, kR, kW, kU)
        _axpy_stage(R, W, U, h, kR, kW, kU, sR, sW, sU, aR, aW, aU, 1.0)
        lin_rhs(stages[s, 1], n, q, dz, eos, p, nu, chi, sR, sW, sU, kR, kW, kU)
        _axpy_stage(R, W, U, h, kR, kW, kU, sR, sW, sU, aR, aW, aU, 2.0)
        lin_rhs(stages[s, 2], n, q, dz, eos, p, nu, chi, sR, sW, sU, kR, kW, kU)
        _axpy_stage(R, W, U, dt, kR, kW, kU, sR, sW, sU, aR, aW, aU, 2.0)
        lin_rhs(stages[s, 3], n, q, dz, eos, p, nu, chi, sR, sW, sU, kR, kW, kU)
        c = dt / 6.0
        for i in range(n):
            for k in range(m):
                R[i, k] += c * (aR[i, k] + kR[i, k])
                U[i, k] += c * (aU[i, k] + kU[i, k])
        for i in range(n + 1):
            for k in range(m):
                W[i, k] += c * (aW[i, k] + kW[i, k])


def nvec(n: int) -> int:
    """Length of one perturbation vector: r (n cells), w1 (n-1 interior faces), u1 (n cells)."""
    return 3 * n - 1


def unpack(V: np.ndarray, n: int):
    """Vectors (3n-1,) or (3n-1, m) → blocks R (n,m), W (n+1,m) with zero wall faces, U (n,m)."""
    V = V.reshape(V.shape[0], -1)
    m = V.shape[1]
    R = np.array(V[:n], dtype=float, order="C", copy=True)
    W = np.zeros((n + 1, m))
    W[1:n] = V[n:2 * n - 1]
    U = np.array(V[2 * n - 1:], dtype=float, order="C", copy=True)
    return R, W, U


def pack(R, W, U) -> np.ndarray:
    n = R.shape[0]
    return np.concatenate([R, W[1:n], U], axis=0)


def coefficients(base) -> np.ndarray:
    """The base state's `stage_coefficients`, computed on first use and kept on it (about one matvec's work)."""
    if base.coef is None:
        m, g = base.model, base.grid
        base.coef = stage_coefficients(base.stages, g.nz, g.dz, m.eos, m.eos_params)
    return base.coef


def period_map(base, q, V: np.ndarray) -> np.ndarray:
    """Monodromy operator applied to V (3n-1,) or (3n-1, m): perturbations after one period.

    q: one wavenumber, or one per column of V (several modes advanced in one pass)."""
    m, g = base.model, base.grid
    n = g.nz
    V = np.asarray(V, dtype=float)
    B = V.reshape(V.shape[0], -1)
    qs = np.broadcast_to(np.asarray(q, dtype=float), (B.shape[1],)).copy()
    R = np.ascontiguousarray(B[:n].T)
    W = np.zeros((B.shape[1], n + 1))
    W[:, 1:n] = B[n:2 * n - 1].T
    U = np.ascontiguousarray(B[2 * n - 1:].T)
    lin_period_rows(base.stages, coefficients(base), n, qs, g.dz, m.nu, m.chi, base.dt, R, W, U)
    return np.concatenate([R, W[:, 1:n], U], axis=1).T.reshape(V.shape)


def period_map_columns(base, q: float, V: np.ndarray) -> np.ndarray:
    """The same map through the first kernel (`lin_period`: columns, one q, pressure law in the loop)."""
    m, g = base.model, base.grid
    R, W, U = unpack(np.asarray(V, dtype=float), g.nz)
    lin_period(base.stages, g.nz, float(q), g.dz, m.eos, m.eos_params, m.nu, m.chi, base.dt, R, W, U)
    return pack(R, W, U).reshape(np.shape(V))


def tangent_period_q0(m, grid, nsteps, stages, v: np.ndarray) -> np.ndarray:
    """Derivative of the discrete 1D period map applied to a base-state vector v = (rho[n], w[n+1])."""
    n = grid.nz
    R = np.array(v[:n], dtype=float).reshape(n, 1).copy()
    W = np.array(v[n:], dtype=float).reshape(n + 1, 1).copy()
    U = np.zeros((n, 1))
    lin_period(stages, n, 0.0, grid.dz, m.eos, m.eos_params, m.nu, m.chi, 2.0 * math.pi / nsteps, R, W, U)
    return np.concatenate([R[:, 0], W[:, 0]])


def lin_rhs_numpy(y0, n, q, dz, eos, p, nu, chi, R, W, U):
    """Straightforward numpy version of `lin_rhs` (same scheme; reference for tests and the bench)."""
    rho0, w0 = y0[:n, None], y0[n:, None]
    P0, dP = eos(np.ascontiguousarray(rho0), p)
    Ug = np.concatenate([-U[:1], U, -U[-1:]], axis=0)          # odd ghosts: u1 = 0 on the walls
    wc = 0.5 * (w0[:-1] + w0[1:])
    div = q * U + (W[1:] - W[:-1]) / dz
    dU = (-wc * (Ug[2:] - Ug[:-2]) / (2 * dz) + q * dP / rho0 * R
          + nu * ((Ug[2:] - 2 * U + Ug[:-2]) / dz**2 - q * q * U) - nu * chi * q * div)
    rb = 0.5 * (rho0[:-1] + rho0[1:])
    F = np.zeros_like(W)
    F[1:-1] = W[1:-1] * rb + w0[1:-1] * 0.5 * (R[:-1] + R[1:])
    dR = -q * rho0 * U - (F[1:] - F[:-1]) / dz
    dW = np.zeros_like(W)
    pres = -(dP[1:] * R[1:] - dP[:-1] * R[:-1]) / (dz * rb) + (P0[1:] - P0[:-1]) / (dz * rb**2) * 0.5 * (R[:-1] + R[1:])
    adv = -(w0[2:] * W[2:] - w0[:-2] * W[:-2]) / (2 * dz)
    lap = (W[2:] - 2 * W[1:-1] + W[:-2]) / dz**2
    ddiv = (div[1:] - div[:-1]) / dz
    dW[1:-1] = pres + adv + nu * (lap - q * q * W[1:-1]) + nu * chi * ddiv
    return dR, dW, dU


def lin_period_numpy(stages, n, q, dz, eos, p, nu, chi, dt, R, W, U):
    """Straightforward numpy version of `lin_period` (bench reference)."""
    W[0] = 0.0
    W[n] = 0.0
    for s in range(stages.shape[0]):
        k1 = lin_rhs_numpy(stages[s, 0], n, q, dz, eos, p, nu, chi, R, W, U)
        k2 = lin_rhs_numpy(stages[s, 1], n, q, dz, eos, p, nu, chi, *(a + 0.5 * dt * k for a, k in zip((R, W, U), k1)))
        k3 = lin_rhs_numpy(stages[s, 2], n, q, dz, eos, p, nu, chi, *(a + 0.5 * dt * k for a, k in zip((R, W, U), k2)))
        k4 = lin_rhs_numpy(stages[s, 3], n, q, dz, eos, p, nu, chi, *(a + dt * k for a, k in zip((R, W, U), k3)))
        for a, c1, c2, c3, c4 in zip((R, W, U), k1, k2, k3, k4):
            a += dt / 6.0 * (c1 + 2 * c2 + 2 * c3 + c4)


# ----------------------------------------------------------------------------------------------
# The production kernel: base-state coefficients computed once per base state (the pressure law and
# every division move out of the matvec), vectors stored as rows (m, n) so the loops over z are
# contiguous and branch-free (they vectorise), and one q per vector (several q in one pass).

@njit(cache=True)
def stage_coefficients(stages, n, dz, eos, p):
    """(nsteps, 4, 3, n+1): per RK stage, c²(rho0)/rho0 in cells [0] and the coefficients of R_j [1] and
    R_{j-1} [2] in the linearised pressure term of face j (see `lin_rhs`)."""
    ns = stages.shape[0]
    C = np.zeros((ns, 4, 3, n + 1))
    for s in range(ns):
        for st in range(4):
            y0 = stages[s, st]
            for i in range(n):
                C[s, st, 0, i] = eos(y0[i], p)[1] / y0[i]
            for j in range(1, n):
                rl = y0[j - 1]
                rr = y0[j]
                rb = 0.5 * (rl + rr)
                Pr, a = eos(rr, p)
                Pl, c = eos(rl, p)
                h = 0.5 * (Pr - Pl) / (dz * rb * rb)
                C[s, st, 1, j] = -a / (dz * rb) + h
                C[s, st, 2, j] = c / (dz * rb) + h
    return C


@njit(cache=True, inline="always")
def _flux(y0, n, r, w, j, inv):
    """Linearised mass flux through interior face j: (w1 rho0_f + w0 r_f)/dz."""
    return (w[j] * 0.5 * (y0[j - 1] + y0[j]) + y0[n + j] * 0.5 * (r[j - 1] + r[j])) * inv


@njit(cache=True, inline="always")
def _u_rate(y0, cf, n, i, qk, r, w, u, um, up, h, nu2, cu, cw):
    wc = 0.5 * (y0[n + i] + y0[n + i + 1])
    return (nu2 - wc * h) * up + (nu2 + wc * h) * um + cu * u[i] + qk * cf[0, i] * r[i] + cw * (w[i] - w[i + 1])


@njit(cache=True)
def _rhs_rows(y0, cf, n, q, dz, nu, chi, R, W, U, dR, dW, dU):
    """`lin_rhs` for rows: R, U (m, n), W (m, n+1); q[k] is row k's wavenumber. The loops over the
    interior cells and faces carry no branch (the wall cells are done apart), so they vectorise."""
    m = R.shape[0]
    inv = 1.0 / dz
    h = 0.5 * inv
    nu2 = nu * inv * inv
    cl = nu * (1.0 + chi) * inv * inv
    for k in range(m):
        qk = q[k]
        r, w, u = R[k], W[k], U[k]
        a, b, c = dR[k], dW[k], dU[k]
        cu = -2.0 * nu2 - nu * (1.0 + chi) * qk * qk    # coefficient of u_i: Laplacian, -q², chi q²
        cw = nu * chi * qk * inv                         # of w_i - w_{i+1}: chi q d_z w
        c[0] = _u_rate(y0, cf, n, 0, qk, r, w, u, -u[0], u[1], h, nu2, cu, cw)
        c[n - 1] = _u_rate(y0, cf, n, n - 1, qk, r, w, u, u[n - 2], -u[n - 1], h, nu2, cu, cw)
        for i in range(1, n - 1):
            c[i] = _u_rate(y0, cf, n, i, qk, r, w, u, u[i - 1], u[i + 1], h, nu2, cu, cw)
        a[0] = -qk * y0[0] * u[0] - _flux(y0, n, r, w, 1, inv)
        a[n - 1] = -qk * y0[n - 1] * u[n - 1] + _flux(y0, n, r, w, n - 1, inv)
        for i in range(1, n - 1):
            a[i] = -qk * y0[i] * u[i] - (_flux(y0, n, r, w, i + 1, inv) - _flux(y0, n, r, w, i, inv))
        b[0] = 0.0
        b[n] = 0.0
        cq = nu * qk * qk
        cx = nu * chi * qk * inv
        for j in range(1, n):
            b[j] = (cf[1, j] * r[j] + cf[2, j] * r[j - 1] - (y0[n + j + 1] * w[j + 1] - y0[n + j - 1] * w[j - 1]) * h
                    + cl * (w[j + 1] - 2.0 * w[j] + w[j - 1]) - cq * w[j] + cx * (u[j] - u[j - 1]))


@njit(cache=True)
def _combine(Y, K, S, A, hs, ca):
    """S = Y + hs K;  A += ca K (rows)."""
    m, n = Y.shape
    for k in range(m):
        for i in range(n):
            S[k, i] = Y[k, i] + hs * K[k, i]
            A[k, i] += ca * K[k, i]


@njit(cache=True)
def lin_period_rows(stages, coef, n, q, dz, nu, chi, dt, R, W, U):
    """`lin_period` with precomputed coefficients, vectors as rows and one q per row, in place."""
    m = R.shape[0]
    kR = np.empty((m, n)); kW = np.empty((m, n + 1)); kU = np.empty((m, n))
    sR = np.empty((m, n)); sW = np.empty((m, n + 1)); sU = np.empty((m, n))
    aR = np.empty((m, n)); aW = np.empty((m, n + 1)); aU = np.empty((m, n))
    W[:, 0] = 0.0
    W[:, n] = 0.0
    hstep = (0.5 * dt, 0.5 * dt, dt)
    for s in range(stages.shape[0]):
        aR[:, :] = 0.0; aW[:, :] = 0.0; aU[:, :] = 0.0
        _rhs_rows(stages[s, 0], coef[s, 0], n, q, dz, nu, chi, R, W, U, kR, kW, kU)
        for st in range(1, 4):
            hs, ca = hstep[st - 1], (1.0 if st == 1 else 2.0)
            _combine(R, kR, sR, aR, hs, ca); _combine(W, kW, sW, aW, hs, ca); _combine(U, kU, sU, aU, hs, ca)
            _rhs_rows(stages[s, st], coef[s, st], n, q, dz, nu, chi, sR, sW, sU, kR, kW, kU)
        c = dt / 6.0
        for k in range(m):
            for i in range(n):
                R[k, i] += c * (aR[k, i] + kR[k, i])
                U[k, i] += c * (aU[k, i] + kU[k, i])
            for i in range(n + 1):
                W[k, i] += c * (aW[k, i] + kW[k, i])
