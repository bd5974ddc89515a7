"""A second reading of "sigma_eff": the cycle average of the frozen-time growth rate.

For each phase t the linear operator L(t; q) about the instantaneous base state is frozen and its
eigenvalue of largest real part lambda_max(t) is taken (dense eigenproblem on the same grid);
sigma_frozen(q) = <Re lambda_max(t)>_t. This is NOT a Floquet exponent (it ignores how the modes
rotate during the cycle); it is computed only to test whether the paper's numbers could come
from such an "effective" rate.
"""
from __future__ import annotations

import numpy as np

from continuum.floquet.tangent import lin_rhs, nvec, unpack, pack


def frozen_operator(base, q: float, step: int, stage: int = 0) -> np.ndarray:
    """Dense L(t; q) (3nz-1 square) at RK step `step` of the stored base period."""
    m, g = base.model, base.grid
    n = g.nz
    R, W, U = unpack(np.eye(nvec(n)), n)
    dR, dW, dU = np.empty_like(R), np.empty_like(W), np.empty_like(U)
    lin_rhs(base.stages[step, stage], n, float(q), g.dz, m.eos, m.eos_params, m.nu, m.chi, R, W, U, dR, dW, dU)
    return pack(dR, dW, dU)


def frozen_sigma(base, q: float, nphase: int = 32):
    """(sigma_frozen, phases, Re lambda_max per phase)."""
    idx = np.linspace(0, base.nsteps, nphase, endpoint=False).astype(int)
    lam = np.array([np.max(np.linalg.eigvals(frozen_operator(base, q, k)).real) for k in idx])
    return float(lam.mean()), idx * base.dt, lam
