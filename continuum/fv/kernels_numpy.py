"""The straightforward numpy version of the scheme in `kernels_numba` (same formulas).

Whole-array operations on padded copies; kept as the reference the benchmark
compares the compiled kernels against, and as a cross-check in the tests.
"""
from __future__ import annotations

import numpy as np


def mc(dm, dp):
    s = 0.5 * (dm + dp)
    pos = np.minimum(np.minimum(s, 2.0 * dm), 2.0 * dp)
    neg = np.maximum(np.maximum(s, 2.0 * dm), 2.0 * dp)
    return np.where(dm * dp <= 0.0, 0.0, np.where(dm > 0.0, pos, neg))


def ghost_rho(r0, r1, rmax):
    return np.minimum(np.maximum(2.0 * r0 - r1, 0.5 * r0), 0.5 * (r0 + rmax))


class NumpyKernels:
    name = "numpy"

    def __init__(self, eos):
        self.eos = eos

    def primitives(self, r, mx, mz, u, w, c, p):
        np.divide(mx, r, out=u)
        np.divide(mz, r, out=w)
        np.sqrt(self.eos(r, p)[1], out=c)

    def _sweep(self, r, n, t, c, h, p, rmax, periodic):
        """−∂F/∂s along the last axis for one direction; returns (d_r, d_n, d_t)."""
        if periodic:
            rp = np.concatenate([r[:, -1:], r, r[:, :1]], axis=1)
            npad = np.concatenate([n[:, -1:], n, n[:, :1]], axis=1)
            tpad = np.concatenate([t[:, -1:], t, t[:, :1]], axis=1)
        else:
            gl = ghost_rho(r[:, :1], r[:, 1:2], rmax)
            gr = ghost_rho(r[:, -1:], r[:, -2:-1], rmax)
            rp = np.concatenate([gl, r, gr], axis=1)
            npad = np.concatenate([-n[:, :1], n, -n[:, -1:]], axis=1)
            tpad = np.concatenate([-t[:, :1], t, -t[:, -1:]], axis=1)
        sr = mc(rp[:, 1:-1] - rp[:, :-2], rp[:, 2:] - rp[:, 1:-1])
        sn = mc(npad[:, 1:-1] - npad[:, :-2], npad[:, 2:] - npad[:, 1:-1])
        st = mc(tpad[:, 1:-1] - tpad[:, :-2], tpad[:, 2:] - tpad[:, 1:-1])
        if periodic:  # faces 0..nx-1: face f between cells f-1 (wrapped) and f
            rl = np.roll(r + 0.5 * sr, 1, axis=1)
            nl = np.roll(n + 0.5 * sn, 1, axis=1)
            tl = np.roll(t + 0.5 * st, 1, axis=1)
            rr, nr, tr = r - 0.5 * sr, n - 0.5 * sn, t - 0.5 * st
            sp = np.abs(n) + c
            a = np.maximum(np.roll(sp, 1, axis=1), sp)
            f0, f1, f2 = self._rusanov(rl, nl, tl, rr, nr, tr, a, p)
            F = [np.concatenate([fk, fk[:, :1]], axis=1) for fk in (f0, f1, f2)]
        else:
            rl = (r + 0.5 * sr)[:, :-1]
            nl = (n + 0.5 * sn)[:, :-1]
            tl = (t + 0.5 * st)[:, :-1]
            rr, nr, tr = (r - 0.5 * sr)[:, 1:], (n - 0.5 * sn)[:, 1:], (t - 0.5 * st)[:, 1:]
            sp = np.abs(n) + c
            a = np.maximum(sp[:, :-1], sp[:, 1:])
            f0, f1, f2 = self._rusanov(rl, nl, tl, rr, nr, tr, a, p)
            Pl = self.eos(r[:, :1] - 0.5 * sr[:, :1], p)[0]
            Pr = self.eos(r[:, -1:] + 0.5 * sr[:, -1:], p)[0]
            zero = np.zeros_like(Pl)
            F = [np.concatenate([zero, f0, zero], axis=1),
                 np.concatenate([Pl, f1, Pr], axis=1),
                 np.concatenate([zero, f2, zero], axis=1)]
        return [-(Fk[:, 1:] - Fk[:, :-1]) / h for Fk in F]

    def _rusanov(self, rL, nL, tL, rR, nR, tR, a, p):
        PL = self.eos(rL, p)[0]
        PR = self.eos(rR, p)[0]
        mL, mR = rL * nL, rR * nR
        f0 = 0.5 * (mL + mR) - 0.5 * a * (rR - rL)
        f1 = 0.5 * (mL * nL + PL + mR * nR + PR) - 0.5 * a * (mR - mL)
        f2 = 0.5 * (mL * tL + mR * tR) - 0.5 * a * (rR * tR - rL * tL)
        return f0, f1, f2

    def hyperbolic(self, r, u, w, c, out_r, out_x, out_z, dx, dz, ax, az, p, rmax, periodic):
        if periodic and r.shape[1] == 1:  # a 1D column: no x fluxes act
            xr = xn = xt = 0.0
        else:
            xr, xn, xt = self._sweep(r, u, w, c, dx, p, rmax, periodic)
        zr, zn, zt = self._sweep(r.T, w.T, u.T, c.T, dz, p, rmax, False)
        out_r[...] = xr + zr.T
        out_x[...] = r * ax + xn + zt.T
        out_z[...] = r * az + xt + zn.T

    def viscous(self, r, u, w, out_x, out_z, dx, dz, nu, chi, periodic):
        def pad(v):
            if periodic:
                v = np.concatenate([v[:, -1:], v, v[:, :1]], axis=1)
            else:
                v = np.concatenate([-v[:, :1], v, -v[:, -1:]], axis=1)
            return np.concatenate([-v[:1], v, -v[-1:]], axis=0)

        U, W = pad(u), pad(w)
        c = (slice(1, -1), slice(1, -1))

        def d2x(V):
            return (V[1:-1, :-2] - 2.0 * V[c] + V[1:-1, 2:]) / dx**2

        def d2z(V):
            return (V[:-2, 1:-1] - 2.0 * V[c] + V[2:, 1:-1]) / dz**2

        def dxz(V):
            return (V[2:, 2:] - V[2:, :-2] - V[:-2, 2:] + V[:-2, :-2]) * (0.25 / (dx * dz))

        uxx, uzz, wxx, wzz = d2x(U), d2z(U), d2x(W), d2z(W)
        lx, lz = uxx + uzz, wxx + wzz
        if chi != 0.0:
            lx = lx + chi * (uxx + dxz(W))
            lz = lz + chi * (wzz + dxz(U))
        out_x += r * nu * lx
        out_z += r * nu * lz

    def scan(self, r, u, w, c, p, rmax, idx, idz):
        finite = np.isfinite(r) & np.isfinite(u) & np.isfinite(w)
        for code, bad in ((1, ~finite), (2, finite & (r <= 0)), (3, finite & (r >= rmax))):
            if bad.any():
                k, i = np.argwhere(bad)[0]
                return 0.0, int(k), int(i), code
        rate = (np.abs(u) + c) * idx + (np.abs(w) + c) * idz
        if not np.all(np.isfinite(rate)):
            k, i = np.argwhere(~np.isfinite(rate))[0]
            return 0.0, int(k), int(i), 1
        j = int(np.argmax(rate))
        k, i = divmod(j, r.shape[1])
        return float(rate.flat[j]), k, i, 0
