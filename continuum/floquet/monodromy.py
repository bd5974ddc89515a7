"""Floquet stability of model A's bouncing state to perturbations ~ exp(iqx).

The monodromy operator M(q) (one period of the tangent-linear system of `tangent`, linearised about
the periodic base state of `base_state`) is applied matrix-free. The scans (`sample_q`, `sample_many`,
`adaptive_scan`, `track_maxima`) take its dominant multipliers by Krylov-Schur (`krylov`), converged
after every Arnoldi step and warm-started from a nearby q's eigenvector, several q in lockstep so one
period integration advances a vector of each; `floquet` (ARPACK, scipy.sparse.linalg.eigs) serves the
fixed-grid route and the checks. sigma_eff(q) = ln|mu_max(q)|/(2 pi) (growth per unit time; the
period is 2 pi). Gamma_c by brentq on Gamma -> max_q sigma_eff.

Independent check: `direct_growth` integrates the linear problem over many periods from a random
start and measures the growth of the norm; `monodromy_dense` builds the full matrix (small grids).
"""
from __future__ import annotations

import cmath
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq, minimize_scalar
from scipy.sparse.linalg import LinearOperator, eigs, ArpackNoConvergence

from granconv.errors import InputError, SolverBlowUp
from continuum.floquet.base_state import Column, BaseState, base_state, TWO_PI
from continuum.floquet.krylov import dominant, dominant_many
from continuum.floquet.tangent import period_map, period_map_columns, nvec

REFERENCE = False  # True: every q sample takes the route before Krylov-Schur and the row kernel (ARPACK
                   # on the column kernel, one q at a time): kept for the side-by-side checks and the bench
REAL_TOL = 1e-7  # |Im mu| <= REAL_TOL |mu|: the dominant multiplier is real (ARPACK returns exact zeros there)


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
    refined: "QScan | None" = None    # every sample of the adaptive scan
    base: "BaseState | None" = None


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


def scan_gamma(model: Column, gamma: float, nz: int, qs=None, nsteps=None, cfl: float = 1.0,
               refine: bool = True, qmin=0.05, qmax=2.0, nq=12, y_init=None, check_resolution=True,
               adaptive: bool = True, q_tol: float = 2e-3) -> Scan:
    """Base state at Gamma, sigma_eff over q and its maximum.

    adaptive (default): `adaptive_scan` seeded with `qs` (or nq uniform values on [qmin, qmax]);
    Scan.q/sigma are then the seeds' values and Scan.refined holds every sample. Otherwise the fixed
    grid, refined around its best point by bounded Brent when `refine`."""
    t0 = time.perf_counter()
    m = model.with_(gamma=float(gamma))
    bs = base_state(m, nz, nsteps=nsteps, cfl=cfl, y_init=y_init, check_resolution=check_resolution)
    if adaptive and refine:
        seeds = np.linspace(qmin, qmax, nq) if qs is None else np.asarray(qs, float)
        a = adaptive_scan(bs, float(seeds.min()), float(seeds.max()), 0, q_tol=q_tol, seeds=seeds)
        bs.coef = None  # the kernel's coefficients (1.5x the stages' memory) are remade if the Scan's base is used again
        picked = [min(a.samples, key=lambda x: abs(x.q - q)) for q in seeds]
        return Scan(float(gamma), seeds, np.array([p.sigma for p in picked]), a.sigma_max, a.q_max, bs.info(),
                    [np.array([p.mu]) for p in picked], time.perf_counter() - t0, a.matvecs, a, bs)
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
    bs.coef = None
    return Scan(float(gamma), np.asarray(qs), np.asarray(sig), smax, qm, bs.info(), mus,
                time.perf_counter() - t0, nmv, None, bs)


def find_gamma_c(model: Column, nz: int, lo: float, hi: float, *, nsteps=None, cfl: float = 1.0,
                 qmin=0.05, qmax=2.0, nq=12, xtol=2e-4, check_resolution=True, qs=None, refine=True,
                 adaptive: bool = True, q_tol: float = 2e-3, level: float = 0.0, scan0: "QScan | None" = None,
                 warm: bool = True):
    """Gamma_c where max_q sigma_eff crosses `level` (0: Gamma_c) in [lo, hi] (brentq); None if it does not.

    `qs` fixes the q values (e.g. the side-wall modes n pi/W; `refine=False` keeps them discrete).
    adaptive: the first Gamma gets a full `adaptive_scan`; every later one only re-resolves the
    maxima found there (`track_maxima`); `scan0` (an adaptive scan at a nearby Gamma already done)
    replaces that first full scan; `warm`: the eigen solves at a tracked Gamma start from the vectors
    found at the nearest tracked Gamma (else from the first scan's). (Base states start cold: one started from a nearby Gamma's state
    picks a different step count, 1656 instead of 1414, and is no cheaper.)
    Returns (gamma_c or None, q_m at gamma_c or None, list of (Gamma, sigma_max, q_m) evaluated)."""
    evals = []
    memo: dict = {}
    state = {"scan": scan0, "centres": {}, "made": {}}   # centres: Gamma -> where each tracked maximum was found
    use_track = adaptive and refine

    def f(g):
        if g in memo:
            return memo[g]
        if use_track and state["scan"] is not None:
            bs = base_state(model.with_(gamma=float(g)), nz, nsteps=nsteps, cfl=cfl, check_resolution=check_resolution)
            near = min(state["centres"], key=lambda x: abs(x - g)) if state["centres"] else None
            state["made"][g] = []
            smax, qm, state["centres"][g] = track_maxima(bs, state["scan"], q_tol=q_tol,
                                                         centres=state["centres"].get(near),
                                                         pool=state["made"].get(near) if warm else None,
                                                         made=state["made"][g])
        else:
            s = scan_gamma(model, g, nz, nsteps=nsteps, cfl=cfl, qmin=qmin, qmax=qmax, nq=nq, qs=qs,
                           refine=refine, check_resolution=check_resolution, adaptive=adaptive, q_tol=q_tol)
            smax, qm = s.sigma_max, s.q_max
            state["scan"] = s.refined
        evals.append((g, smax, qm))
        memo[g] = smax - level
        return memo[g]

    flo, fhi = f(lo), f(hi)
    if flo * fhi > 0:
        return None, None, evals
    gc = brentq(f, lo, hi, xtol=xtol)
    qm = min(evals, key=lambda e: abs(e[0] - gc))[2]
    return float(gc), float(qm), evals


# ----------------------------------------------------------------------------------------------
# adaptive q refinement: resolve the narrow resonance tongues of the horizontal sound wave

def branch_of(mu: complex) -> int:
    """+1 / -1: the dominant multiplier is real positive / negative; 0: it is one of a complex pair."""
    mu = complex(mu)
    if abs(mu.imag) <= REAL_TOL * abs(mu):
        return 1 if mu.real > 0 else -1
    return 0


def resonances(model: Column, qmin: float, qmax: float) -> np.ndarray:
    """q_n = n/(2c) in [qmin, qmax]: a horizontal sound wave of frequency c q completes n/2 cycles per
    drive period, so its multiplier pair meets the real axis (phase 0 or pi) and may split into a
    real pair, one of them less damped: a resonance tongue. c = sqrt(P'(mean density)) (sqrt(T) when b = 0)."""
    c = math.sqrt(model.c2(model.mean_density))
    n = np.arange(max(1, math.ceil(2.0 * c * qmin)), math.floor(2.0 * c * qmax) + 1)
    return n / (2.0 * c)


@dataclass
class QSample:
    q: float
    sigma: float
    mu: complex        # dominant multiplier
    branch: int        # branch_of(mu)
    phase: float       # |arg mu| in [0, pi]
    vector: np.ndarray
    matvecs: int


def _reference_sample(base: BaseState, q: float, v0, tol: float) -> QSample:
    """The route before Krylov-Schur and the row kernel: ARPACK (k = 2, ncv = 6) on the column kernel."""
    N = nvec(base.grid.nz)
    count = [0]

    def mv(v):
        count[0] += 1
        return period_map_columns(base, q, v)
    try:
        mu, vec = eigs(LinearOperator((N, N), matvec=mv, dtype=float), k=2, which="LM", tol=tol, v0=v0, ncv=6,
                       maxiter=400)
    except ArpackNoConvergence as e:
        if len(e.eigenvalues) == 0:
            raise SolverBlowUp(f"stability: Arnoldi found no multiplier for q = {q:g}") from None
        mu, vec = e.eigenvalues, e.eigenvectors
    i = int(np.argmax(np.abs(mu)))
    return _sample(q, mu[i], vec[:, i], count[0])


def sample_q(base: BaseState, q: float, v0=None, tol: float = 1e-7) -> QSample:
    """sigma_eff at q: the two largest multipliers by Krylov-Schur (`krylov.dominant`), warm-started from v0."""
    if REFERENCE:
        return _reference_sample(base, q, v0, tol)
    return sample_many(base, [q], [v0], tol)[0]


def sample_many(base: BaseState, qs, starts, tol: float = 1e-7) -> list:
    """`sample_q` at every q of qs, the eigen solves in lockstep so each period integration advances one
    vector of every unfinished solve (a block pass costs ~0.6x per vector what single ones do). starts: v0 per q."""
    qs = np.asarray(qs, dtype=float)
    if qs.size == 0:
        return []
    if REFERENCE:
        return [_reference_sample(base, q, v0, tol) for q, v0 in zip(qs, starts)]
    ds = dominant_many(lambda V, idx: period_map(base, qs[idx], V), nvec(base.grid.nz), list(starts), k=2, tol=tol)
    # not converged in 400 matvecs (seen once, T = 30 at q = 0.354: the second and third multipliers
    # of almost equal modulus): that q takes the reference route, which returns what ARPACK converged
    return [_sample(q, d.values[0], d.vectors[:, 0], d.matvecs) if d.converged else _fallback(base, q, d, tol)
            for q, d in zip(qs, ds)]


def _fallback(base: BaseState, q: float, d, tol: float) -> QSample:
    """The reference route from the unconverged Krylov-Schur vector; matvecs of both counted."""
    r = _reference_sample(base, q, np.real(d.vectors[:, 0]) + np.imag(d.vectors[:, 0]), tol)
    r.matvecs += d.matvecs
    return r


def _sample(q: float, mu, vec, matvecs: int) -> QSample:
    mu = complex(mu)
    v = np.real(vec) + np.imag(vec)  # spans the dominant (possibly complex-pair) subspace
    return QSample(float(q), sigma_of(mu), mu, branch_of(mu), abs(cmath.phase(mu)), v / np.linalg.norm(v), matvecs)


@dataclass
class QScan:
    """Samples of sigma_eff(q), sorted by q, with the global and the interior maximum."""
    samples: list
    sigma_max: float
    q_max: float
    interior_max: float | None   # largest local maximum away from the scan bounds (None if there is none)
    q_interior: float | None
    resonances: np.ndarray
    matvecs: int

    def column(self, name: str) -> np.ndarray:
        return np.array([getattr(s, name) for s in self.samples])


def _turning_points(S: list) -> list:
    """Indices i of complex samples where the pair's phase |arg mu| turns (a local minimum towards 0 or a
    maximum towards pi): the pair may meet the real axis between S[i-1] and S[i+1]."""
    out = []
    for i in range(1, len(S) - 1):
        a, m, b = S[i - 1], S[i], S[i + 1]
        turn = m.phase <= min(a.phase, b.phase) or m.phase >= max(a.phase, b.phase)
        if a.branch == m.branch == b.branch == 0 and turn:
            out.append(i)
    return out


def _local_maxima(S: list) -> list:
    return [i for i in range(1, len(S) - 1) if S[i].sigma >= S[i - 1].sigma and S[i].sigma >= S[i + 1].sigma]


def _midpoints(S: list, q_tol: float, sigma_jump: float, margin: float, dq_phase: float) -> list:
    """q values to add. Only intervals wider than q_tol whose larger sigma is within `margin` of the best
    are refined: those wider than dq_phase (the sound wave's phase would advance by more than pi/2, so
    a turn of the phase could hide inside), those holding a branch change (a tongue edge or a change of
    the dominant mode) or a sigma jump, those beside a phase turning point (where the pair may meet
    the real axis: a possible tongue) and those beside the best interior maximum."""
    best = max(s.sigma for s in S)
    live = [max(S[i].sigma, S[i + 1].sigma) >= best - margin and S[i + 1].q - S[i].q > q_tol
            for i in range(len(S) - 1)]
    want = set()
    for i in range(len(S) - 1):
        a, b = S[i], S[i + 1]
        if b.q - a.q > dq_phase or a.branch != b.branch or abs(a.sigma - b.sigma) > sigma_jump:
            want.add(i)
    for i in _turning_points(S):
        want.update((i - 1, i))
    peaks = _local_maxima(S)
    if peaks:  # the best interior maximum (a maximum on a bound needs no neighbours)
        i = max(peaks, key=lambda i: S[i].sigma)
        want.update((i - 1, i))
    return sorted(0.5 * (S[i].q + S[i + 1].q) for i in want if live[i])


def _nearest_vector(S: list, q: float):
    return min(S, key=lambda s: abs(s.q - q)).vector if S else None


def _vertex(S: list, i: int) -> float | None:
    """Vertex of the parabola through samples i-1, i, i+1 (same branch), or None."""
    a, m, b = S[i - 1], S[i], S[i + 1]
    if not (a.branch == m.branch == b.branch):
        return None
    d1, d2 = (m.sigma - a.sigma) / (m.q - a.q), (b.sigma - m.sigma) / (b.q - m.q)
    curv = (d2 - d1) / (b.q - a.q)
    if curv >= 0:
        return None
    qv = 0.5 * (a.q + m.q) - d1 / (2.0 * curv)
    return qv if a.q < qv < b.q else None


def sound_speed_max(base: BaseState) -> float:
    """Largest isothermal sound speed sqrt(P'(rho)) met in the base state (sqrt(T) when b = 0)."""
    m = base.model
    rho = float(np.max(base.stages[:, 0, :base.grid.nz])) if base.stages is not None else m.mean_density
    return math.sqrt(m.c2(rho))


def adaptive_scan(base: BaseState, qmin: float = 0.05, qmax: float = 2.0, nq: int = 12, *, q_tol: float = 2e-3,
                  sigma_jump: float = 0.01, margin: float = 0.05, max_evals: int = 150, tol: float = 1e-7,
                  seeds=(), v0=None) -> QScan:
    """sigma_eff on [qmin, qmax], refined until no tongue wider than q_tol can hide between samples.

    Seeds: nq uniform q, every resonance q_n = n/(2c) (`resonances`) and `seeds`. Then, wherever sigma
    is within `margin` of the best, intervals are halved (down to q_tol) as `_midpoints` asks: the
    spacing is brought below pi/2 of sound-wave phase (1/(4 c_max)), so every turn of the dominant
    pair's phase towards 0 or pi shows as a turning point of the samples and is bisected, and tongue
    edges, sigma jumps and the maxima are resolved. Each local maximum then gets one sample at its
    parabolic vertex. Assumption: a tongue rises less than `margin` above the pair beside it
    (measured: <= 0.02 at T = R = 10, Gamma = 1.2-1.5). v0: start vector of the first sample."""
    res = resonances(base.model, qmin, qmax)
    dq_phase = 1.0 / (4.0 * sound_speed_max(base))
    q0 = set(np.linspace(qmin, qmax, nq).tolist()) | set(res.tolist()) | {float(q) for q in seeds if qmin <= q <= qmax}
    S = []
    nmv = 0

    def add(qs):
        nonlocal nmv
        new = []
        for q in sorted(qs):
            if len(S) + len(new) < max_evals and not any(abs(x - q) < 1e-12 for x in [s.q for s in S] + new):
                new.append(q)
        got = sample_many(base, new, [_nearest_vector(S, q) if S else v0 for q in new], tol=tol)
        nmv += sum(x.matvecs for x in got)
        S.extend(got)
        S.sort(key=lambda s: s.q)

    add(q0)
    while len(S) < max_evals:
        mids = _midpoints(S, q_tol, sigma_jump, margin, dq_phase)
        if not mids:
            break
        add(mids)
    best = max(x.sigma for x in S)
    add([qv for qv in (_vertex(S, i) for i in _local_maxima(S) if S[i].sigma >= best - margin) if qv is not None])
    sig = np.array([s.sigma for s in S])
    ib = int(np.argmax(sig))
    peaks = _local_maxima(S)
    ip = max(peaks, key=lambda i: S[i].sigma) if peaks else None
    return QScan(S, float(sig[ib]), S[ib].q, None if ip is None else S[ip].sigma, None if ip is None else S[ip].q,
                 res, nmv)


def _local_top(base: BaseState, qc: float, v0, q_tol: float, lo: float, hi: float, pool=(), steps: int = 8) -> list:
    """Samples at qc and qc +- q_tol, walked uphill by q_tol until the highest one has a neighbour on
    each side (or sits on the bound lo/hi); sorted by q. A side sample starts from the vector of the
    `pool` sample (another Gamma) at the same q when there is one within q_tol / 4, else from mid's
    (then mid is solved first); the solves that can start together run in lockstep."""
    def pooled(q):
        near = min(pool, key=lambda s: abs(s.q - q)) if pool else None
        return near.vector if near is not None and abs(near.q - q) <= 0.25 * q_tol else None
    sides = [q for q in (qc - q_tol, qc + q_tol) if lo <= q <= hi]
    if all(pooled(q) is not None for q in sides):
        pts = sample_many(base, [qc] + sides, [v0] + [pooled(q) for q in sides])
    else:
        mid = sample_q(base, qc, v0=v0)
        pts = [mid] + sample_many(base, sides, [pooled(q) if pooled(q) is not None else mid.vector for q in sides])
    pts.sort(key=lambda x: x.q)
    for _ in range(steps):
        i = int(np.argmax([x.sigma for x in pts]))
        if 0 < i < len(pts) - 1:
            break
        q = pts[i].q + (q_tol if i == len(pts) - 1 else -q_tol)
        if not lo <= q <= hi:
            break
        pts.append(sample_q(base, q, v0=pts[i].vector))
        pts.sort(key=lambda x: x.q)
    return pts


def track_maxima(base: BaseState, prev: QScan, q_tol: float = 2e-3, margin: float = 0.01,
                 slack: float = 3e-3, centres: list | None = None, pool: list | None = None,
                 made: list | None = None) -> tuple[float, float, list]:
    """(sigma_max, q_max, centres) on a new base state (a nearby Gamma), re-resolving only the maxima of `prev`.

    Candidates: the global maximum of prev and every local maximum (or falling end) within `margin`
    of it, the global one first; `centres` (returned by a call at a nearer Gamma) moves them to where
    they were found last. A candidate whose own q now lies more than `slack` below the best found is
    dropped after that one sample. Otherwise `_local_top` walks uphill in steps of q_tol and the top
    gets one more sample at its parabolic vertex; where the top's neighbours are on another branch
    (a tongue edge) a small adaptive scan on q_c +- 8 q_tol finds it. `pool`: samples at a nearer
    Gamma whose vectors start the eigen solves (fewer Arnoldi restarts than prev's); every sample made
    here is appended to `made`."""
    S, best = prev.samples, prev.sigma_max
    starts = pool or S
    lo, hi = S[0].q, S[-1].q
    if centres is None:
        ends = [] if len(S) < 2 else [S[0].q] if S[0].sigma >= S[1].sigma else []
        ends += [S[-1].q] if len(S) >= 2 and S[-1].sigma >= S[-2].sigma else []
        others = {S[i].q for i in _local_maxima(S) if S[i].sigma >= best - margin}
        others |= {q for q in ends if min(S, key=lambda x: abs(x.q - q)).sigma >= best - margin}
        centres = [prev.q_max] + sorted(others - {prev.q_max})
    out, moved = [], []
    made = [] if made is None else made
    for qc in centres:
        v0 = min(starts, key=lambda s: abs(s.q - qc)).vector
        if out:
            first = sample_q(base, qc, v0=v0)
            made.append(first)
            if first.sigma < max(out)[0] - slack:
                moved.append(qc)
                continue
            v0 = first.vector
        pts = _local_top(base, qc, v0, q_tol, lo, hi, starts)
        made.extend(pts)
        i = int(np.argmax([x.sigma for x in pts]))
        if pts[i].q in (lo, hi):   # the maximum is the bound itself
            found = (pts[i].sigma, pts[i].q)
        elif pts[i - 1].branch == pts[i].branch == pts[i + 1].branch:
            qv = _vertex(pts, i)
            top = [] if qv is None else [sample_q(base, qv, v0=pts[i].vector)]
            found = max((x.sigma, x.q) for x in pts + top)
        else:
            a = adaptive_scan(base, max(lo, qc - 8 * q_tol), min(hi, qc + 8 * q_tol), 5, q_tol=q_tol,
                              v0=pts[i].vector)
            found = (a.sigma_max, a.q_max)
        out.append(found)
        moved.append(found[1])
    smax, qm = max(out)
    return smax, qm, moved
