"""A tiny stand-in forward model of model A, for the fit tests only (never shipped; no tests here).

Explicit RK4 on a cell-centred grid, primitive velocity form, no slip by odd ghost
cells, finite-volume continuity: just enough to make time-periodic twin fields with
known T and R quickly, independent of the real solver (continuum.api).
"""
from __future__ import annotations

import numpy as np

from granconv.fields import Grid


def _ghost(v, odd):
    p = np.pad(v, 1, mode="edge")
    if odd:
        p[0, :], p[-1, :], p[:, 0], p[:, -1] = -p[1, :], -p[-2, :], -p[:, 1], -p[:, -2]
    return p


def _rhs(rho, vx, vz, t, T, R, gamma, dx, dz):
    jx, jz = rho * vx, rho * vz
    fx = np.zeros((rho.shape[0], rho.shape[1] + 1))
    fz = np.zeros((rho.shape[0] + 1, rho.shape[1]))
    fx[:, 1:-1] = 0.5 * (jx[:, 1:] + jx[:, :-1])
    fz[1:-1, :] = 0.5 * (jz[1:, :] + jz[:-1, :])
    drho = -(fx[:, 1:] - fx[:, :-1]) / dx - (fz[1:, :] - fz[:-1, :]) / dz
    pr, px, pz = _ghost(rho, False), _ghost(vx, True), _ghost(vz, True)
    out = []
    for pv, force in ((px, 0.0), (pz, gamma * np.sin(t) - 1.0)):
        c = pv[1:-1, 1:-1]
        ddx = (pv[1:-1, 2:] - pv[1:-1, :-2]) / (2 * dx)
        ddz = (pv[2:, 1:-1] - pv[:-2, 1:-1]) / (2 * dz)
        lap = (pv[1:-1, 2:] - 2 * c + pv[1:-1, :-2]) / dx**2 + (pv[2:, 1:-1] - 2 * c + pv[:-2, 1:-1]) / dz**2
        grad = ((pr[1:-1, 2:] - pr[1:-1, :-2]) / (2 * dx)) if pv is px else ((pr[2:, 1:-1] - pr[:-2, 1:-1]) / (2 * dz))
        out.append(-(vx * ddx + vz * ddz) + force - T * grad / rho + lap / R)
    return drho, out[0], out[1]


def standin_model_a(T, R, gamma, grid: Grid, *, mean_density=0.3, periods=8, nph=16, sub=8):
    """Integrate `periods` periods from hydrostatic rest; return phase samples of the last one."""
    dx, dz = grid.dx, grid.dz
    Z = np.broadcast_to(grid.z[:, None], (grid.nz, grid.nx))
    rho = np.exp(-Z / T)
    rho *= mean_density / rho.mean()
    vx, vz = np.zeros_like(rho), np.zeros_like(rho)
    n = 2 * nph * sub                       # steps per period; samples at bin centres (k + 1/2) 2π/nph
    h = 2 * np.pi / n
    ph = (np.arange(nph) + 0.5) * 2 * np.pi / nph
    samples = {k: [] for k in ("rho", "vx", "vz")}
    t = 0.0
    for p in range(periods):
        for s in range(n):
            if p == periods - 1 and s % (2 * sub) == sub:
                for k, a in (("rho", rho), ("vx", vx), ("vz", vz)):
                    samples[k].append(a.copy())
            y = (rho, vx, vz)
            k1 = _rhs(*y, t, T, R, gamma, dx, dz)
            k2 = _rhs(*(a + 0.5 * h * b for a, b in zip(y, k1)), t + 0.5 * h, T, R, gamma, dx, dz)
            k3 = _rhs(*(a + 0.5 * h * b for a, b in zip(y, k2)), t + 0.5 * h, T, R, gamma, dx, dz)
            k4 = _rhs(*(a + h * b for a, b in zip(y, k3)), t + h, T, R, gamma, dx, dz)
            rho, vx, vz = (a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
            t += h
    out = {k: np.array(v) for k, v in samples.items()}
    return ph, out
