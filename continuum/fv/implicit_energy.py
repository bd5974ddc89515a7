"""Implicit transport substep of a model with an energy equation (the T of the IMEX step H(dt/2)·T(dt)·H(dt/2)).

With ρ fixed and the coefficients μ, λ, κ frozen (the model's `transport` through
`kernels_energy.padded_primitives`, the values the explicit kernel uses), a substep T(h) is
C(h/2)·M(h)·C(h/2), a symmetric split of

    M  momentum     ρ ∂v/∂t = ∇·τ(v)          E gains ∇·(τ·v)
    C  conduction   ρ ∂T/∂t = −∇·q,  q = −κ∇T  E gains −∇·q (interior faces only)

each linear in the frozen coefficients and solved with the two-stage L-stable SDIRK2 of
`continuum.fv.viscous` (γ = 1 − 1/√2: both stages solve with ρ − γhA). The matrices are the explicit
kernel's own discrete operator (`kernels_energy.face_flux`): face coefficients the mean of the two
cells' (the cell's own at a wall), compact normal derivatives, tangential ones the mean of the two
cells' centred differences, odd velocity ghosts (no slip), x periodic when the case is (tested equal
to the kernel's diffusive part to 1e-12). E is updated in flux form, E ← E + h Σ_s b_s div(F_s) with the
SDIRK2 weights b = (1 − γ, γ) and F_s the face fluxes of stage s, so that the total energy changes only
by round-off and T = E/ρ − |v|²/2 − e_c(ρ) is the solved temperature. The conductive wall flux (the
model's `wall_loss`) is NOT here: it stays explicit in H, at the MUSCL face states exactly as in the
explicit kernel, with its budget entry; the temperature floor after the substep is recorded in
`scheme.budget[3]` as after an explicit stage.

The coefficients are frozen at the step's midpoint, extrapolated (`midpoint_substep`); frozen at the
substep's start, or with M then C unsymmetrised, the step is first order in time (measured, MMS).

Cost: the matrices' sparsity pattern is fixed, so their entries are one sparse product with the face
coefficients (`_Pattern`), and they are banded (bandwidth 2nx + 3 for the momentum): LAPACK's banded LU,
factorised afresh every substep (SuperLU took 40–300 ms on 22 × 33 – 44 × 66 under load 6; an LU kept
over several substeps and refined iteratively needed ~5 solves per solve and was slower still).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

from continuum.fv.kernels_energy import padded_primitives
from continuum.fv.viscous import GAMMA


def _lift(nz: int, nx: int, periodic: bool) -> sp.csr_matrix:
    """P with (odd velocity on the padded grid) = P @ (cell values): the ghost rules of `padded_primitives`."""
    src = np.full((nz + 2, nx + 2), -1)
    sign = np.ones((nz + 2, nx + 2))
    src[1:-1, 1:-1] = np.arange(nz * nx).reshape(nz, nx)
    if periodic:
        src[1:-1, 0], src[1:-1, -1] = src[1:-1, nx], src[1:-1, 1]
    else:
        src[1:-1, 0], src[1:-1, -1] = src[1:-1, 1], src[1:-1, nx]
        sign[1:-1, 0] = sign[1:-1, -1] = -1.0
    src[0], sign[0] = src[1], -sign[1]
    src[-1], sign[-1] = src[nz], -sign[nz]
    npad = (nz + 2) * (nx + 2)
    return sp.csr_matrix((sign.ravel(), (np.arange(npad), src.ravel())), shape=(npad, nz * nx))


def _faces(nz: int, nx: int, periodic: bool, along_x: bool):
    """Padded (kL, iL, kR, iR) of the kernel's faces normal to x (or z), and which are walls."""
    if along_x:
        f = np.arange(nx if periodic else nx + 1)
        k, f = np.meshgrid(np.arange(1, nz + 1), f, indexing="ij")
        wall = np.zeros(k.shape, bool) if periodic else (f == 0) | (f == nx)
        return k.ravel(), f.ravel(), k.ravel(), f.ravel() + 1, wall.ravel()
    f, i = np.meshgrid(np.arange(nz + 1), np.arange(1, nx + 1), indexing="ij")
    wall = (f == 0) | (f == nz)
    return f.ravel(), i.ravel(), f.ravel() + 1, i.ravel(), wall.ravel()


class _FaceSet:
    """The constant matrices of one direction's faces: normal/tangential gradients, means, divergence."""

    def __init__(self, grid, periodic: bool, along_x: bool, lift: sp.csr_matrix):
        nz, nx = grid.nz, grid.nx
        dn, dt = (grid.dx, grid.dz) if along_x else (grid.dz, grid.dx)
        kL, iL, kR, iR, wall = _faces(nz, nx, periodic, along_x)
        nf, npad, W = kL.size, (nz + 2) * (nx + 2), nx + 2
        dk, di = (1, 0) if along_x else (0, 1)   # the tangential direction's padded offsets
        rows = np.arange(nf)

        def pad(cols, vals):
            r = np.concatenate([rows] * len(cols))
            return sp.csr_matrix((np.concatenate(vals), (r, np.concatenate(cols))), shape=(nf, npad))

        L, R = kL * W + iL, kR * W + iR
        one = np.ones(nf)
        self.Gn = (pad([R, L], [one / dn, -one / dn]) @ lift).tocsr()
        q = one / (4.0 * dt)
        self.Gt = (pad([L + dk * W + di, L - dk * W - di, R + dk * W + di, R - dk * W - di], [q, -q, q, -q]) @ lift).tocsr()
        inner = (~wall).astype(float)
        self.M = (pad([L, R], [0.5 * inner, 0.5 * inner]) @ lift).tocsr()   # face mean of v, 0 on walls
        self.inner = inner
        # face coefficient from the cells: the mean of the two (periodic ghosts wrap), the cell's own at a wall
        cells = np.abs(lift).tocsr()
        cL, cR = cells[L].indices, cells[R].indices   # every padded position maps to one cell
        low = wall & ((iL == 0) if along_x else (kL == 0))
        wL = np.where(wall, np.where(low, 0.0, 1.0), 0.5)
        wR = np.where(wall, np.where(low, 1.0, 0.0), 0.5)
        n = nz * nx
        self.C = sp.csr_matrix((np.concatenate([wL, wR]), (np.concatenate([rows, rows]), np.concatenate([cL, cR]))),
                               shape=(nf, n))
        # divergence: the cell left of (below) the face gains +F/dn, the one right of (above) it −F/dn
        lo_ok, hi = ~low, wall & ~low   # a ghost side has no cell (a periodic wrap face has two)
        d_rows = np.concatenate([cL[lo_ok], cR[~hi]])
        d_cols = np.concatenate([rows[lo_ok], rows[~hi]])
        d_vals = np.concatenate([np.full(lo_ok.sum(), 1.0 / dn), np.full((~hi).sum(), -1.0 / dn)])
        self.D = sp.csr_matrix((d_vals, (d_rows, d_cols)), shape=(n, nf))


def _triples(D, G, row_off, col_off, coef_off):
    """The entries of D diag(c) G as (row, column, coefficient index, value): the term's share of the pattern."""
    Dc, G = D.tocoo(), G.tocsr()
    starts = G.indptr[Dc.col]
    counts = G.indptr[Dc.col + 1] - starts
    rep = np.repeat(np.arange(Dc.nnz), counts)
    gi = starts[rep] + np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return Dc.row[rep] + row_off, G.indices[gi] + col_off, Dc.col[rep] + coef_off, Dc.data[rep] * G.data[gi]


class _Pattern:
    """A sparse matrix Σ_j D_j diag(c_j) G_j + diag(d) whose entries are B @ [c_1, …, d] (B built once)."""

    def __init__(self, terms, size: int, n_coef: int, diag_off: int, diag_period: int):
        parts = [_triples(*t) for t in terms]
        i = np.arange(size)
        parts.append((i, i, diag_off + i % diag_period, np.ones(size)))
        r, c, k, v = (np.concatenate(x) for x in zip(*parts))
        keys, pos = np.unique(r * size + c, return_inverse=True)
        self.B = sp.csr_matrix((v, (pos, k)), shape=(keys.size, n_coef))
        rows, self.indices = keys // size, (keys % size).astype(np.int32)
        self.indptr = np.searchsorted(rows, np.arange(size + 1)).astype(np.int32)
        self.size = size

    def matrix(self, coef: np.ndarray) -> sp.csr_matrix:
        return sp.csr_matrix((self.B @ coef, self.indices, self.indptr), shape=(self.size, self.size))


class _BandLU:
    """LAPACK's banded LU (gbtrf/gbtrs) of a `_Pattern`'s matrices, in the unknowns' order with the smallest
    bandwidth among `orders` (each maps an unknown to its position). On these grids (22 × 33: bandwidth ~47)
    it factorises in ~1 ms and solves in ~30 µs, where SuperLU took 12–40 ms and ~0.5 ms."""

    def __init__(self, pattern, orders):
        rows = np.repeat(np.arange(pattern.size), np.diff(pattern.indptr))
        best = None
        for pos in orders:
            r, c = pos[rows], pos[pattern.indices]
            kl, ku = int(max(np.max(r - c), 0)), int(max(np.max(c - r), 0))
            if best is None or kl + ku < best[1] + best[2]:
                best = (pos, kl, ku, r, c)
        self.pos, self.kl, self.ku, r, c = best
        self.old = np.argsort(self.pos)   # the unknown at each position
        self.shape = (2 * self.kl + self.ku + 1, pattern.size)
        self.at = (self.kl + self.ku + r - c, c)

    def factor(self, M):
        ab = np.zeros(self.shape)
        ab[self.at] = M.data
        lu, piv, info = lapack.dgbtrf(ab, self.kl, self.ku, overwrite_ab=1)
        if info < 0:
            raise ValueError(f"dgbtrf: argument {-info} invalid")
        return lu, piv

    def solve(self, f, b):
        xb, info = lapack.dgbtrs(f[0], self.kl, self.ku, b[self.old], f[1])
        x = np.empty_like(b)
        x[self.old] = xb
        return x


class ImplicitTransport:
    """The implicit transport substep (module doc) for one scheme (energy model, grid, periodicity)."""

    def __init__(self, scheme):
        g = scheme.grid
        self.s, self.n, self.shape = scheme, g.nx * g.nz, (g.nz, g.nx)
        lift = _lift(g.nz, g.nx, scheme.periodic)
        self.fx = fx = _FaceSet(g, scheme.periodic, True, lift)
        self.fz = fz = _FaceSet(g, scheme.periodic, False, lift)
        n, ax, az = self.n, fx.D.shape[1], fz.D.shape[1]
        # momentum coefficients, in this order: x faces μ+λ, λ−μ, μ; z faces μ, μ+λ, λ−μ; then ρ (the diagonal)
        o = np.cumsum([0, ax, ax, ax, az, az, az])
        self.mom = _Pattern([(fx.D, fx.Gn, 0, 0, o[0]), (fz.D, fz.Gn, 0, 0, o[3]),          # u from u
                             (fx.D, fx.Gt, 0, n, o[1]), (fz.D, fz.Gt, 0, n, o[3]),          # u from w
                             (fx.D, fx.Gt, n, 0, o[2]), (fz.D, fz.Gt, n, 0, o[5]),          # w from u
                             (fx.D, fx.Gn, n, n, o[2]), (fz.D, fz.Gn, n, n, o[4])],         # w from w
                            2 * n, o[6] + n, o[6], n)
        self.cond = _Pattern([(fx.D, fx.Gn, 0, 0, 0), (fz.D, fz.Gn, 0, 0, ax)], n, ax + az + n, ax + az, n)
        cells = [np.arange(n), np.arange(n).reshape(g.nz, g.nx).T.ravel().argsort()]  # x fastest, z fastest
        self.band_mom = _BandLU(self.mom, [np.concatenate([2 * c, 2 * c + 1]) for c in cells])
        self.band_cond = _BandLU(self.cond, cells)
        self.Q = np.zeros((9, g.nz + 2, g.nx + 2))
        self.solves = 0
        self._dE, self._h, self.extrapolate = None, 1.0, True

    def coefficients(self, U):
        """(μ, λ, κ) of the cells, flattened, as the explicit kernel computes them."""
        s, ek = self.s, self.s.ek
        padded_primitives(ek.eos, ek.transport, ek.cold, U, s.p, s.rmax, s.periodic, self.Q)
        return [self.Q[j, 1:-1, 1:-1].ravel().copy() for j in (6, 7, 8)]

    def face_coefficients(self, mu, lam, kap):
        """Per direction: (μ, λ, κ on interior faces only) on the faces."""
        return [(f.C @ mu, f.C @ lam, (f.C @ kap) * f.inner) for f in (self.fx, self.fz)]

    def stresses(self, u, w, fc):
        """(τnn, τnt) on the x faces and on the z faces for velocities u, w (flattened)."""
        (mx, lx, _), (mz, lz, _) = fc
        fx, fz = self.fx, self.fz
        x = ((mx + lx) * (fx.Gn @ u) + (lx - mx) * (fx.Gt @ w), mx * (fx.Gn @ w + fx.Gt @ u))
        z = ((mz + lz) * (fz.Gn @ w) + (lz - mz) * (fz.Gt @ u), mz * (fz.Gn @ u + fz.Gt @ w))
        return x, z

    def momentum_rhs(self, u, w, fc):
        """(d(ρu)/dt, d(ρw)/dt, dE/dt) of the viscous stress: the explicit kernel's viscous terms."""
        (xnn, xnt), (znn, znt) = self.stresses(u, w, fc)
        fx, fz = self.fx, self.fz
        power = fx.D @ (xnn * (fx.M @ u) + xnt * (fx.M @ w)) + fz.D @ (znt * (fz.M @ u) + znn * (fz.M @ w))
        return fx.D @ xnn + fz.D @ znt, fx.D @ xnt + fz.D @ znn, power

    def momentum_matrix(self, fc, scale: float = 1.0, rho=None) -> sp.csr_matrix:
        """scale·A + diag(ρ) with ρ d[u; w]/dt = A [u; w] (ρ None: A alone), the matrix of `momentum_rhs`."""
        (mx, lx, _), (mz, lz, _) = fc
        d = np.zeros(self.n) if rho is None else rho
        return self.mom.matrix(np.concatenate([scale * c for c in (mx + lx, lx - mx, mx, mz, mz + lz, lz - mz)] + [d]))

    def conduction_matrix(self, fc, scale: float = 1.0, rho=None) -> sp.csr_matrix:
        """scale·K + diag(ρ), K with ρ dT/dt = K T = dE/dt (interior faces; the wall flux is the explicit
        `wall_loss`)."""
        (_, _, kx), (_, _, kz) = fc
        return self.cond.matrix(np.concatenate([scale * kx, scale * kz, np.zeros(self.n) if rho is None else rho]))

    def _momentum(self, U, h, fc):
        rho, n, band = U[0].ravel(), self.n, self.band_mom
        A = self.momentum_matrix(fc)
        lu = band.factor(self.momentum_matrix(fc, -GAMMA * h, rho))
        b = np.concatenate([U[1].ravel(), U[2].ravel()])
        y1 = band.solve(lu, b)
        y2 = band.solve(lu, b + (1.0 - GAMMA) * h * (A @ y1))
        *_, p1 = self.momentum_rhs(y1[:n], y1[n:], fc)
        *_, p2 = self.momentum_rhs(y2[:n], y2[n:], fc)
        U[1] = (rho * y2[:n]).reshape(self.shape)
        U[2] = (rho * y2[n:]).reshape(self.shape)
        U[3] += (h * ((1.0 - GAMMA) * p1 + GAMMA * p2)).reshape(self.shape)

    def _conduction(self, U, h, fc, K, lu=None):
        """The conduction over h with K (`conduction_matrix`); returns the LU of ρ − γhK (reused by a second
        call with the same h)."""
        rho, band = U[0].ravel(), self.band_cond
        if lu is None:
            lu = band.factor(self.conduction_matrix(fc, -GAMMA * h, rho))
        T = (U[3] / U[0] - 0.5 * (U[1] ** 2 + U[2] ** 2) / U[0] ** 2 - self.s.model.cold_energy_of(U[0])).ravel()
        z1 = band.solve(lu, rho * T)
        k1 = K @ z1
        z2 = band.solve(lu, rho * T + (1.0 - GAMMA) * h * k1)
        U[3] += (h * ((1.0 - GAMMA) * k1 + GAMMA * (K @ z2))).reshape(self.shape)
        return lu

    def substep(self, U, h: float, coefficients_of=None):
        """U (modified in place) after the transport over h, C(h/2)·M(h)·C(h/2) (conduction, momentum: a
        symmetric split, second order), with the coefficients of `coefficients_of` (default U itself) for
        all three; the floor energy goes into the scheme's budget."""
        if h == 0.0:
            return U
        fc = self.face_coefficients(*self.coefficients(U if coefficients_of is None else coefficients_of))
        K = self.conduction_matrix(fc)
        lu = self._conduction(U, 0.5 * h, fc, K)
        self._momentum(U, h, fc)
        self._conduction(U, 0.5 * h, fc, K, lu)
        s = self.s
        added, count = s.ek.floor(U, s.t_min, s.p)
        s.budget[3] += added * s.grid.dx * s.grid.dz
        s.floor_cells += count
        self.solves += 1
        return U

    def midpoint_substep(self, U, h: float):
        """The transport over h in the middle of a Strang step H(h/2)·T(h)·H(h/2) (U, after the first H half,
        modified in place). Its coefficients are those of U with the internal energy the previous substep's
        transport gave each cell added for half of this one (the coefficients at the step's midpoint to
        O(h²), so that the step is second order in time; frozen at U alone it is first order, measured), the
        temperature change limited to [−T/2, +T]."""
        V = U
        if self._dE is not None and self.extrapolate:
            V = U.copy()
            # the change in T, limited to a factor 2 either way (T > 0: a strong transient, or a step redone
            # at a fraction of the last one, could extrapolate the dense cold bed to T < 0, measured)
            T = self._internal(U) / U[0] - self.s.model.cold_energy_of(U[0])
            dT = np.clip(0.5 * min(h / self._h, 2.0) * self._dE / U[0], -0.5 * T, T)
            V[3] += U[0] * dT
        before = self._internal(U)
        self.substep(U, h, coefficients_of=V)
        self._dE, self._h = self._internal(U) - before, h
        return U

    @staticmethod
    def _internal(U):
        return U[3] - 0.5 * (U[1] ** 2 + U[2] ** 2) / U[0]
