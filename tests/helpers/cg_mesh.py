"""The fine-mesh route to coarse-grained fields, measured against the exact deposit (make bench).

Each grain is assigned to the 4 nodes of a fine mesh (cloud in cell, spacing h = dx/m, nodes on the
padded grid's cell corners) and the fine histogram is convolved once with the kernel: node n adds
H_n φ(C − X_n)/s(X_n) to every cell centre C, s(X) = Σ_C φ(C − X) dA being the exact normalisation of
a grain sitting on the node. So every node, and every grain, puts exactly its amount on the grid
(mass to round-off), and the field of a grain is the bilinear interpolation, between the 4 nodes
around it, of the exactly normalised kernel — error ~ (h/c)². Linear in the grains: the histogram of
many frames can be summed first and convolved once (a bin mean). Walls: the padded grid and the fold
of the exact route (`Depositor.fold`), unchanged.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from coarse_grain.kernels import Depositor


@nb.njit(cache=True, fastmath=True, nogil=True)
def cic(px, pz, a, hist, x0, z0, hx, hz):
    """hist[l, j, f] += bilinear (cloud-in-cell) assignment of a[i, f] at (px[i], pz[i]) to the mesh nodes
    (fields last: the 4 nodes of a grain are 2 runs of 2·nf adjacent doubles)."""
    nf = a.shape[1]
    for i in range(px.shape[0]):
        u = (px[i] - x0) / hx
        v = (pz[i] - z0) / hz
        j = int(math.floor(u))
        l = int(math.floor(v))
        tx = u - j
        tz = v - l
        w00 = (1.0 - tx) * (1.0 - tz)
        w01 = tx * (1.0 - tz)
        w10 = (1.0 - tx) * tz
        w11 = tx * tz
        for f in range(nf):
            af = a[i, f]
            hist[l, j, f] += af * w00
            hist[l, j + 1, f] += af * w01
            hist[l + 1, j, f] += af * w10
            hist[l + 1, j + 1, f] += af * w11


@nb.njit(inline="always")
def _lagrange4(t, w):
    """Weights of the cubic Lagrange interpolation at t in [0, 1) from the nodes −1, 0, 1, 2 (sum 1)."""
    w[0] = -t * (t - 1.0) * (t - 2.0) / 6.0
    w[1] = (t + 1.0) * (t - 1.0) * (t - 2.0) / 2.0
    w[2] = -(t + 1.0) * t * (t - 2.0) / 2.0
    w[3] = (t + 1.0) * t * (t - 1.0) / 6.0


@nb.njit(cache=True, fastmath=True, nogil=True)
def cubic(px, pz, a, hist, x0, z0, hx, hz):
    """`cic` with the 4 × 4 nodes of a cubic Lagrange interpolation: the field of a grain is then the
    cubic interpolation of the normalised kernel between the nodes (error ~ h³ where the kernel is C²)."""
    nf = a.shape[1]
    wx = np.empty(4)
    wz = np.empty(4)
    for i in range(px.shape[0]):
        u = (px[i] - x0) / hx
        v = (pz[i] - z0) / hz
        j = int(math.floor(u))
        l = int(math.floor(v))
        _lagrange4(u - j, wx)
        _lagrange4(v - l, wz)
        for p in range(4):
            for q in range(4):
                wpq = wz[p] * wx[q]
                for f in range(nf):
                    hist[l - 1 + p, j - 1 + q, f] += a[i, f] * wpq


@nb.njit(cache=True, fastmath=True, nogil=True)
def convolve(hist, stencils, out, m, K):
    """out[f] (padded coarse grid) += Σ_nodes hist[node, f] · stencils[node mod m]: the node's normalised kernel.

    stencils: (m, m, 2K+1, 2K+1), entry [b, a, r, s] for a node (l, j) with l mod m = b, j mod m = a, at
    coarse cell (l // m − K + r, j // m − K + s); cells off the padded grid carry zero weight and are skipped.
    """
    LZ, LX, nf = hist.shape
    NZ = out.shape[1]
    NX = out.shape[2]
    S = 2 * K + 1
    for f in range(nf):
        for l in range(LZ):
            for j in range(LX):
                h = hist[l, j, f]
                if h == 0.0:
                    continue
                st = stencils[l % m, j % m]
                r0 = l // m - K
                s0 = j // m - K
                for r in range(max(0, -r0), min(S, NZ - r0)):
                    row = out[f, r0 + r]
                    for s in range(max(0, -s0), min(S, NX - s0)):
                        row[s0 + s] += h * st[r, s]


class MeshDepositor:
    """The mesh route on the geometry of an exact `Depositor` (same padded grid, same fold)."""

    def __init__(self, dep: Depositor, m: int, order: int = 2):
        g = dep.grid
        self.dep, self.m = dep, int(m)
        self.assign = {2: cic, 4: cubic}[order]  # nodes per axis a grain is assigned to
        self.hx, self.hz = g.dx / m, g.dz / m
        nz, nx = dep.shape_padded[1:]
        self.shape_fine = (m * nz + 3, m * nx + 3, len(dep.names))
        self.K = int(math.ceil(dep.c / min(g.dx, g.dz))) + 1
        self.stencils = self._stencils()

    def _stencils(self) -> np.ndarray:
        """The normalised kernel of a grain on each node class, on the (2K+1)² cells around it."""
        g, m, K, c = self.dep.grid, self.m, self.K, self.dep.c
        off = np.arange(-K, K + 1)
        out = np.zeros((m, m, 2 * K + 1, 2 * K + 1))
        for b in range(m):
            for a in range(m):
                ddx = (off + 0.5) * g.dx - a * self.hx
                ddz = (off + 0.5) * g.dz - b * self.hz
                r = np.hypot(ddz[:, None], ddx[None, :])
                if self.dep.kind == "lucy":
                    q = r / c
                    phi = np.where(q < 1, (1 + 3 * q) * (1 - q) ** 3, 0.0)
                else:
                    phi = np.where(r < c, np.exp(-r * r / (2 * self.dep.w ** 2)), 0.0)
                out[b, a] = phi / (phi.sum() * g.dx * g.dz)
        return out

    def new_hist(self) -> np.ndarray:
        return np.zeros(self.shape_fine)

    def add(self, hist: np.ndarray, x, z, amounts) -> None:
        """Assign one frame's grains to the fine mesh (accumulates: frames may share a histogram)."""
        d = self.dep
        self.assign(np.ascontiguousarray(x, np.float64), np.ascontiguousarray(z, np.float64),
            np.ascontiguousarray(amounts, np.float64), hist, d.x0, d.z0, self.hx, self.hz)

    def fields(self, hist: np.ndarray) -> np.ndarray:
        """(nf, nz, nx) fields of a histogram: one convolution, then the exact route's wall fold."""
        padded = self.dep.new_padded()
        convolve(hist, self.stencils, padded, self.m, self.K)
        return self.dep.fold(padded)


@nb.njit(cache=True, nogil=True)
def triad(a, b, c, s):
    """a = b + s·c: the memory-bandwidth reference (24 bytes per element)."""
    for i in range(a.shape[0]):
        a[i] = b[i] + s * c[i]
