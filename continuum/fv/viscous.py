"""Implicit viscous step for the velocity: ∂t v = ν[∇²v + χ∇(∇·v)], v = 0 on the walls.

The discrete operator is the one the explicit kernels apply (5-point Laplacian,
4-point mixed derivative, odd ghost cells = exact no-slip at the faces; x may be
periodic). It does not involve ρ, so the implicit step is a linear solve with a
constant matrix. The step is the two-stage, L-stable, second-order SDIRK method
(Alexander, γ = 1 − 1/√2): both stages solve with (I − γhA), so one factorisation
serves a whole step.

- χ = 0: the components decouple and A is diagonal in the sine (walls) / Fourier
  (periodic) basis, so the solve is two fast transforms (`SpectralViscous`).
- χ > 0: A couples the components; a sparse LU (`SparseViscous`), cached per h.
"""
from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
import scipy.fft
import scipy.sparse as sp
import scipy.sparse.linalg as spla

GAMMA = 1.0 - 1.0 / math.sqrt(2.0)


def _eig_dirichlet(n: int, h: float) -> np.ndarray:
    k = np.arange(1, n + 1)
    return -(2.0 * np.sin(np.pi * k / (2 * n)) / h) ** 2


def _eig_periodic(n: int, h: float) -> np.ndarray:
    k = np.arange(n)
    return -(2.0 * np.sin(np.pi * k / n) / h) ** 2


def sdirk2_factor(z):
    """Stability function of the SDIRK2 step for eigenvalue h·λ = z (vectorised)."""
    d = 1.0 - GAMMA * z
    y1 = 1.0 / d
    return (1.0 + (1.0 - GAMMA) * z * y1) / d


class SpectralViscous:
    """Exact SDIRK2 step of the decoupled (χ = 0) operator in the sine/Fourier basis."""

    def __init__(self, grid, nu: float, periodic: bool):
        self.nu, self.periodic = nu, periodic
        lz = _eig_dirichlet(grid.nz, grid.dz)
        lx = _eig_periodic(grid.nx, grid.dx) if periodic else _eig_dirichlet(grid.nx, grid.dx)
        self.lam = lz[:, None] + lx[None, :]
        self._h = None
        self._fac = None
        self._facs: dict = {}

    def _fwd(self, v):
        if self.periodic and v.shape[-1] == 1:
            return scipy.fft.dst(v, type=2, axis=-2)
        if self.periodic:
            return scipy.fft.fft(scipy.fft.dst(v, type=2, axis=-2), axis=-1)
        return scipy.fft.dstn(v, type=2, axes=(-2, -1))

    def _inv(self, V):
        if self.periodic and V.shape[-1] == 1:
            return scipy.fft.idst(V, type=2, axis=-2)
        if self.periodic:
            return scipy.fft.idst(scipy.fft.ifft(V, axis=-1).real, type=2, axis=-2)
        return scipy.fft.idstn(V, type=2, axes=(-2, -1))

    def step(self, u: np.ndarray, w: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        if h != self._h:
            fac = self._facs.get(h)
            if fac is None:
                if len(self._facs) > 64:
                    self._facs.clear()
                fac = self._facs[h] = sdirk2_factor(h * self.nu * self.lam)
            self._fac, self._h = fac, h
        out = self._inv(self._fac * self._fwd(np.stack([u, w])))
        return out[0], out[1]


def _d2(n: int, h: float, periodic: bool) -> sp.csr_matrix:
    main = -2.0 * np.ones(n)
    off = np.ones(n - 1)
    m = sp.diags([off, main, off], [-1, 0, 1], shape=(n, n), format="lil")
    if periodic:
        if n == 1:
            m[0, 0] = 0.0
        else:
            m[0, n - 1] += 1.0
            m[n - 1, 0] += 1.0
    else:
        m[0, 0] -= 1.0
        m[n - 1, n - 1] -= 1.0
    return (m / h**2).tocsr()


def _d1(n: int, h: float, periodic: bool) -> sp.csr_matrix:
    off = np.ones(n - 1)
    m = sp.diags([-off, off], [-1, 1], shape=(n, n), format="lil")
    if periodic:
        if n == 1:
            m[0, 0] = 0.0
        else:
            m[0, n - 1] -= 1.0
            m[n - 1, 0] += 1.0
    else:
        m[0, 0] += 1.0      # ghost v[-1] = -v[0]:  (v1 - v_{-1})/2h → (v1 + v0)/2h
        m[n - 1, n - 1] -= 1.0
    return (m / (2.0 * h)).tocsr()


def operator_matrix(grid, nu: float, chi: float, periodic: bool) -> sp.csr_matrix:
    """A with d/dt [u; w] = A [u; w] (flattened [z, x] in C order), the explicit kernels' operator."""
    Ix, Iz = sp.identity(grid.nx), sp.identity(grid.nz)
    Dxx = sp.kron(Iz, _d2(grid.nx, grid.dx, periodic))
    Dzz = sp.kron(_d2(grid.nz, grid.dz, False), Ix)
    Dxz = sp.kron(_d1(grid.nz, grid.dz, False), _d1(grid.nx, grid.dx, periodic))
    L = Dxx + Dzz
    A = sp.bmat([[L + chi * Dxx, chi * Dxz], [chi * Dxz, L + chi * Dzz]])
    return (nu * A).tocsc()


class SparseViscous:
    """SDIRK2 step with a sparse LU of (I − γhA); a few factorisations are cached by h."""

    def __init__(self, grid, nu: float, chi: float, periodic: bool, cache: int = 4):
        self.A = operator_matrix(grid, nu, chi, periodic)
        self.n = grid.nx * grid.nz
        self.shape = (grid.nz, grid.nx)
        self._lu: OrderedDict = OrderedDict()
        self._cache = cache

    def _solver(self, h: float):
        lu = self._lu.get(h)
        if lu is None:
            M = (sp.identity(2 * self.n, format="csc") - GAMMA * h * self.A).tocsc()
            lu = spla.factorized(M)
            self._lu[h] = lu
            while len(self._lu) > self._cache:
                self._lu.popitem(last=False)
        else:
            self._lu.move_to_end(h)
        return lu

    def step(self, u: np.ndarray, w: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        solve = self._solver(h)
        v = np.concatenate([u.ravel(), w.ravel()])
        y1 = solve(v)
        y2 = solve(v + (1.0 - GAMMA) * h * (self.A @ y1))
        return y2[: self.n].reshape(self.shape), y2[self.n:].reshape(self.shape)


def make_viscous(grid, nu: float, chi: float, periodic: bool):
    if nu == 0.0:
        return None
    if chi == 0.0:
        return SpectralViscous(grid, nu, periodic)
    return SparseViscous(grid, nu, chi, periodic)
