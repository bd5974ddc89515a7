"""Floquet stability of model A's bouncing state to perturbations ~ exp(iqx).

The monodromy operator M(q) (one period of the tangent-linear system of `stability_kernels`,
linearised about the periodic base state of `bouncing`) is applied as a matrix-free
LinearOperator; its dominant multipliers come from ARPACK (scipy.sparse.linalg.eigs), warm-started
from the previous q's eigenvector. sigma_eff(q) = ln|mu_max(q)|/(2 pi) (growth per unit time;
the period is 2 pi). max_q sigma_eff is found by a coarse scan plus bounded Brent refinement,
and Gamma_c by brentq on Gamma -> max_q sigma_eff(Gamma).

Independent check: `direct_growth` integrates the linear problem over many periods from a random
start and measures the growth of the norm; `monodromy_dense` builds the full matrix (small grids).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq, minimize_scalar
from scipy.sparse.linalg import LinearOperator, eigs, ArpackNoConvergence

from granconv.errors import InputError, SolverBlowUp
from continuum.floquet.base_state import ModelA, BaseState, base_state, TWO_PI
from continuum.floquet.tangent import period_map, nvec


def sigma_of(mu) -> float:
    return float(np.log(np.abs(mu)) / TWO_PI)


@dataclass
class FloquetResult:
    q: float
    multipliers: np.ndarray      # dominant multipliers, |mu| descending
    vector: np.ndarray           # eigenvector of the dominant one (real part; for warm starts)
    matvecs: int

    @property
    def sigma(self) -> float:
        return sigma_of(self.multipliers[0])


def floquet(base: BaseState, q: float, k: int = 3, v0: np.ndarray | None = None, tol: float = 1e-7,
            ncv: int = 12) -> FloquetResult:
    """Dominant Floquet multipliers of mode q by Arnoldi on the period map."""
    if q < 0:
        raise InputError(f"stability: q = {q!r} is invalid; allowed: q >= 0")
    N = nvec(base.grid.nz)
    count = [0]

    def mv(v):
        count[0] += 1
        return period_map(base, q, v)

    A = LinearOperator((N, N), matvec=mv, dtype=float)
    ncv = min(max(ncv, 2 * k + 2), N - 1)
    try:
        mu, vec = eigs(A, k=k, which="LM", tol=tol, v0=v0, ncv=ncv, maxiter=400)
    except ArpackNoConvergence as e:
        if len(e.eigenvalues) == 0:
            raise SolverBlowUp(f"stability: Arnoldi found no multiplier for q = {q:g}") from None
        mu, vec = e.eigenvalues, e.eigenvectors
    order = np.argsort(-np.abs(mu))
    mu, vec = mu[order], vec[:, order]
    v = vec[:, 0]
    v = np.real(v) + np.imag(v)  # spans the dominant (possibly complex-pair) subspace
    return FloquetResult(float(q), mu, v / np.linalg.norm(v), count[0])


def monodromy_dense(base: BaseState, q: float) -> np.ndarray:
    """The full monodromy matrix (3nz-1 square), by propagating the identity as one block."""
    N = nvec(base.grid.nz)
    return period_map(base, q, np.eye(N))


def direct_growth(base: BaseState, q: float, periods: int = 60, skip: int = 20, seed: int = 0):
    """Growth rate of |perturbation| under direct integration of the linear problem over many periods.

    Returns (sigma_direct, per-period log-norms). sigma = slope of ln|y_n| over periods skip..end /(2 pi),
    i.e. the same quantity as sigma_eff from the dominant multiplier."""
    rng = np.random.default_rng(seed)
    y = rng.standard_normal(nvec(base.grid.nz))
    lognorm = [0.0]
    acc = 0.0
    y /= np.linalg.norm(y)
    for _ in range(periods):
        y = period_map(base, q, y)
        nrm = np.linalg.norm(y)
        acc += math.log(nrm)
        lognorm.append(acc)
        y /= nrm
    ln = np.array(lognorm)
    n = np.arange(ln.size)
    slope = np.polyfit(n[skip:], ln[skip:], 1)[0]
    return float(slope / TWO_PI), ln


@dataclass
class Scan:
    gamma: float
    q: np.ndarray
    sigma: np.ndarray
    sigma_max: float
    q_max: float
    base_info: dict
    multipliers: list = field(default_factory=list)
    seconds: float = 0.0
    matvecs: int = 0


def scan_q(base: BaseState, qs, k: int = 3, tol: float = 1e-7) -> tuple[np.ndarray, list, int]:
    """sigma_eff at each q (warm-started Arnoldi along the list)."""
    v0, sig, mus, nmv = None, [], [], 0
    for q in qs:
        r = floquet(base, float(q), k=k, v0=v0, tol=tol)
        v0 = r.vector
        sig.append(r.sigma)
        mus.append(r.multipliers)
        nmv += r.matvecs
    return np.array(sig), mus, nmv


def max_sigma(base: BaseState, qmin: float = 0.05, qmax: float = 2.0, nq: int = 12, xtol: float = 1e-3,
              tol: float = 1e-7):
    """(sigma_max, q_m, qs, sigmas, matvecs): coarse scan then bounded Brent around the best q.

    A maximum on the first or last scanned q is returned as is (the maximum over [qmin, qmax] sits
    on the bound; refining between the bound and its neighbour only re-finds the bound)."""
    qs = np.linspace(qmin, qmax, nq)
    sig, mus, nmv = scan_q(base, qs, tol=tol)
    i = int(np.argmax(sig))
    if nq >= 3 and (i == 0 or i == nq - 1):
        return float(sig[i]), float(qs[i]), qs, sig, nmv
    lo, hi = qs[max(i - 1, 0)], qs[min(i + 1, nq - 1)]
    box = {"v": None, "n": 0}

    def f(q):
        r = floquet(base, q, v0=box["v"], tol=tol)
        box["v"] = r.vector
        box["n"] += r.matvecs
        return -r.sigma

    if hi > lo:
        res = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": xtol})
        nmv += box["n"]
        if -res.fun > sig[i]:
            return float(-res.fun), float(res.x), qs, sig, nmv
    return float(sig[i]), float(qs[i]), qs, sig, nmv


def scan_gamma(model: ModelA, gamma: float, nz: int, qs=None, nsteps=None, cfl: float = 1.0,
               refine: bool = True, qmin=0.05, qmax=2.0, nq=12, y_init=None, check_resolution=True) -> Scan:
    """Base state at Gamma, sigma_eff on a q grid, and the refined maximum."""
    t0 = time.perf_counter()
    m = model.with_(gamma=float(gamma))
    bs = base_state(m, nz, nsteps=nsteps, cfl=cfl, y_init=y_init, check_resolution=check_resolution)
    if qs is None:
        smax, qm, qs, sig, nmv = max_sigma(bs, qmin, qmax, nq)
        mus = []
    else:
        qs = np.asarray(qs, float)
        sig, mus, nmv = scan_q(bs, qs)
        i = int(np.argmax(sig))
        smax, qm = float(sig[i]), float(qs[i])
        if refine:
            smax, qm, _, _, n2 = max_sigma(bs, qs[max(i - 1, 0)], qs[min(i + 1, len(qs) - 1)], 3)
            nmv += n2
    return Scan(float(gamma), np.asarray(qs), np.asarray(sig), smax, qm, bs.info(), mus,
                time.perf_counter() - t0, nmv)


def find_gamma_c(model: ModelA, nz: int, lo: float, hi: float, *, nsteps=None, cfl: float = 1.0,
                 qmin=0.05, qmax=2.0, nq=12, xtol=2e-4, check_resolution=True, qs=None, refine=True):
    """Gamma_c where max_q sigma_eff crosses zero in [lo, hi] (brentq); None if it does not change sign.

    `qs` fixes the q values (e.g. the side-wall modes n pi/W; `refine=False` keeps them discrete);
    otherwise each Gamma scans nq values on [qmin, qmax] and refines the maximum.
    Returns (gamma_c or None, q_m at gamma_c or None, list of (Gamma, sigma_max, q_m) evaluated)."""
    evals = []
    memo: dict = {}

    def f(g):
        if g in memo:
            return memo[g]
        s = scan_gamma(model, g, nz, nsteps=nsteps, cfl=cfl, qmin=qmin, qmax=qmax, nq=nq, qs=qs,
                       refine=refine, check_resolution=check_resolution)
        evals.append((g, s.sigma_max, s.q_max))
        memo[g] = s.sigma_max
        return s.sigma_max

    flo, fhi = f(lo), f(hi)
    if flo * fhi > 0:
        return None, None, evals
    gc = brentq(f, lo, hi, xtol=xtol)
    qm = min(evals, key=lambda e: abs(e[0] - gc))[2]
    return float(gc), float(qm), evals
