"""Dominant eigenvalues of a real matrix-free operator by Krylov-Schur (Stewart 2001), in real arithmetic.

Why not ARPACK: ARPACK tests convergence only at the end of a restart cycle, so a warm start (the
eigenvector of a nearby q or Gamma) still pays the whole cycle (>= ncv matvecs). Here the Ritz
values are checked after every Arnoldi step (the small Hessenberg eigenproblem costs ~0.1 ms
against ~30 ms for one period integration), so a good start stops after 2-4 matvecs. The test is
ARPACK's: a Ritz pair (theta, y) is converged when |h_{j+1,j}| |e_j^T y| <= tol |theta|.
Restarts keep the Schur vectors of the `keep` largest-modulus Ritz values (a conjugate pair is
never split) and continue the Arnoldi process from them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, eig, schur


@dataclass
class Dominant:
    values: np.ndarray     # the k largest-modulus Ritz values, |.| descending
    vectors: np.ndarray    # (N, k) their Ritz vectors (complex), unit norm
    matvecs: int
    converged: bool


def _ritz(H: np.ndarray, j: int, k: int):
    """Ritz values/vectors of the leading j x j block, the k largest in modulus first."""
    w, Y = eig(H[:j, :j])
    order = np.argsort(-np.abs(w), kind="stable")[:k]
    return w[order], Y[:, order]


def _restart(V: np.ndarray, H: np.ndarray, m: int, keep: int) -> int:
    """Truncate the factorisation A V_m = V_{m+1} H to the Schur vectors of the `keep` dominant Ritz values.

    When LAPACK cannot reorder the Schur form (Ritz values of almost equal modulus at the cut: "leading
    eigenvalues do not satisfy sort condition"), the cut moves to the widest gap in modulus among the
    keep..m-1 largest; failing that, the process restarts from the dominant Ritz vector alone."""
    w = np.sort(np.abs(np.linalg.eigvals(H[:m, :m])))[::-1]
    wide = max(range(keep, m), key=lambda p: (w[p - 1] - w[p]) / max(w[p - 1], 1e-300))
    for cut in (keep, wide):
        thr = 0.5 * (w[cut - 1] + w[cut])
        try:
            T, Z, p = schur(H[:m, :m], output="real", sort=lambda re, im: np.hypot(re, im) > thr)
        except LinAlgError:
            continue
        p = max(int(p), 1)
        b = H[m, m - 1] * Z[m - 1, :p]
        V[:, :p] = V[:, :m] @ Z[:, :p]
        V[:, p] = V[:, m]
        H[:, :] = 0.0
        H[:p, :p] = T[:p, :p]
        H[p, :p] = b
        return p
    _, Y = _ritz(H, m, 1)
    x = V[:, :m] @ Y[:, 0]
    v = np.real(x) + np.imag(x)
    V[:, 0] = v / np.linalg.norm(v)
    H[:, :] = 0.0
    return 0


def _solver(n: int, k: int, v0, tol: float, ncv: int, keep: int, maxmv: int):
    """Krylov-Schur as a generator: yields the vector to multiply, receives its product, returns a Dominant."""
    ncv = min(ncv, n - 1)
    keep = min(max(keep, k + 1), ncv - 1)
    V = np.zeros((n, ncv + 1))
    H = np.zeros((ncv + 1, ncv))
    v = np.random.default_rng(0).standard_normal(n) if v0 is None else np.array(v0, dtype=float)
    V[:, 0] = v / np.linalg.norm(v)
    j0, nmv = 0, 0
    while True:
        for j in range(j0, ncv):
            w = yield V[:, j]
            nmv += 1
            h = V[:, :j + 1].T @ w
            w = w - V[:, :j + 1] @ h
            h2 = V[:, :j + 1].T @ w          # classical Gram-Schmidt, twice (orthogonal to round-off)
            w = w - V[:, :j + 1] @ h2
            H[:j + 1, j] = h + h2
            beta = np.linalg.norm(w)
            H[j + 1, j] = beta
            V[:, j + 1] = w / beta if beta > 0 else 0.0
            if j + 1 >= k:
                theta, Y = _ritz(H, j + 1, k)
                ok = bool(np.all(beta * np.abs(Y[j, :]) <= tol * np.abs(theta))) or beta == 0.0
                if ok or nmv >= maxmv:
                    X = V[:, :j + 1] @ Y
                    return Dominant(theta, X / np.linalg.norm(X, axis=0), nmv, ok)
        j0 = _restart(V, H, ncv, keep)


def dominant(matvec, n: int, k: int = 2, v0=None, tol: float = 1e-7, ncv: int = 8, keep: int = 4,
             maxmv: int = 400) -> Dominant:
    """The k largest-modulus eigenvalues of the operator v -> matvec(v) on R^n (k < keep < ncv < n)."""
    return dominant_many(lambda V, idx: matvec(V[:, 0])[:, None], n, [v0], k, tol, ncv, keep, maxmv)[0]


def dominant_many(block_matvec, n: int, starts: list, k: int = 2, tol: float = 1e-7, ncv: int = 8,
                  keep: int = 4, maxmv: int = 400) -> list:
    """`dominant` for several operators at once, in lockstep: each round, every unfinished solve asks
    for one product and `block_matvec(V, idx)` returns the products of the columns of V (N, m), column
    c under operator idx[c] (one pass over the period for all of them). starts: v0 per operator."""
    gens = [_solver(n, k, v0, tol, ncv, keep, maxmv) for v0 in starts]
    out = [None] * len(gens)
    want = {i: next(g) for i, g in enumerate(gens)}
    while want:
        idx = sorted(want)
        AV = block_matvec(np.stack([want[i] for i in idx], axis=1), idx)
        for c, i in enumerate(idx):
            try:
                want[i] = gens[i].send(AV[:, c])
            except StopIteration as done:
                out[i] = done.value
                del want[i]
    return out
