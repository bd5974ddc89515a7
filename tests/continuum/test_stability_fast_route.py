"""The fast route of the Floquet analysis equals the one it replaced: the row kernel (precomputed
coefficients, one q per vector) equals the column kernel and the numpy reference, Krylov-Schur (one
solve or several in lockstep) equals the dense eigenvalues and ARPACK, and a threshold search gives
the same Gamma* to 3 digits by both routes. Small grids (R <= 2); the T = R = 10 comparison is slow."""
import numpy as np
import pytest

import continuum.floquet.monodromy as M
from continuum.floquet.base_state import Column, base_state
from continuum.floquet.krylov import dominant, dominant_many
from continuum.floquet.tangent import lin_period_numpy, nvec, pack, period_map, period_map_columns, unpack

STIFF = Column.of("A", T=10.0, R=1.0, gamma=1.2, chi=0.7)   # chi != 0: every term of the operator counts
SOFT = Column.of("A", T=10.0, R=2.0, gamma=1.2, H=10.0)


@pytest.fixture(scope="module")
def stiff():
    return base_state(STIFF, 30)


def test_row_kernel_equals_the_column_kernel_and_numpy(stiff):
    bs, n = stiff, 30
    V = np.random.default_rng(1).standard_normal((nvec(n), 3))
    qs = np.array([0.0, 0.45, 1.3])
    rows = period_map(bs, qs, V)                       # three modes in one pass
    for c, q in enumerate(qs):
        col = period_map_columns(bs, q, V[:, c])
        assert np.allclose(rows[:, c], col, rtol=0, atol=1e-12 * np.abs(col).max())
    R, W, U = unpack(V[:, 1], n)
    m = bs.model
    lin_period_numpy(bs.stages, n, 0.45, bs.grid.dz, m.eos, m.eos_params, m.nu, m.chi, bs.dt, R, W, U)
    ref = pack(R, W, U)[:, 0]
    assert np.allclose(rows[:, 1], ref, rtol=0, atol=1e-11 * np.abs(ref).max())


def test_krylov_schur_equals_dense_eigenvalues_one_and_in_lockstep(stiff):
    bs, n = stiff, 30
    qs = [0.0, 0.3, 0.5, 1.0]
    dense = []
    for q in qs:
        mu = np.linalg.eigvals(period_map(bs, q, np.eye(nvec(n))))
        dense.append(mu[np.argsort(-np.abs(mu))][:2])
    for q, ref in zip(qs, dense):
        d = dominant(lambda v: period_map(bs, q, v), nvec(n), k=2, tol=1e-12)
        assert d.converged and np.allclose(np.abs(d.values), np.abs(ref), rtol=1e-9, atol=0)
        assert np.allclose(sorted(d.values, key=lambda z: z.imag), sorted(ref, key=lambda z: z.imag), atol=1e-9)
    many = dominant_many(lambda V, idx: period_map(bs, np.asarray(qs)[idx], V), nvec(n), [None] * 4, tol=1e-12)
    for d, ref in zip(many, dense):
        assert abs(abs(d.values[0]) - abs(ref[0])) < 1e-9 * abs(ref[0])


def test_sample_matches_arpack_and_the_reference_route(monkeypatch):
    bs = base_state(SOFT, 60)
    new = M.sample_many(bs, [0.2, 0.317, 0.6], [None] * 3)
    monkeypatch.setattr(M, "REFERENCE", True)
    old = [M.sample_q(bs, q) for q in (0.2, 0.317, 0.6)]
    for a, b in zip(new, old):
        assert abs(a.sigma - b.sigma) < 1e-7 and a.branch == b.branch


def _search(model, nz, lo, hi, qmin, qmax, nq, level):
    return M.find_gamma_c(model, nz, lo, hi, qmin=qmin, qmax=qmax, nq=nq, level=level, xtol=2e-4)


def _both_routes(monkeypatch, model, nz, lo, hi, qmin, qmax, nq):
    """Gamma* where max_q sigma crosses the mid level of the bracket ends, by the new and the old route."""
    ends = [M.scan_gamma(model, g, nz, qmin=qmin, qmax=qmax, nq=nq).sigma_max for g in (lo, hi)]
    level = 0.5 * sum(ends)
    new = _search(model, nz, lo, hi, qmin, qmax, nq, level)
    monkeypatch.setattr(M, "REFERENCE", True)
    old = _search(model, nz, lo, hi, qmin, qmax, nq, level)
    return new, old


def test_threshold_search_new_route_equals_old_to_3_digits(monkeypatch):
    new, old = _both_routes(monkeypatch, SOFT, 60, 1.1, 1.3, 0.2, 1.0, 6)
    assert new[0] is not None and round(new[0], 3) == round(old[0], 3) and abs(new[0] - old[0]) < 2e-4
    assert abs(new[1] - old[1]) < 3e-3          # the same tongue


@pytest.mark.slow
@pytest.mark.parametrize("model,nz", [(Column.of("A", T=10.0, R=10.0, H=10.0), 300),   # the paper's set
                                      (Column.of("A", T=10.0, R=10.0, H=10.0, chi=1.0), 150)])  # chi = 1 (docs)
def test_threshold_search_at_the_documented_parameters_new_equals_old(monkeypatch, model, nz):
    new, old = _both_routes(monkeypatch, model, nz, 1.05, 1.3, 0.1, 1.5, 8)
    assert new[0] is not None and abs(new[0] - old[0]) < 2e-4 and abs(new[1] - old[1]) < 3e-3
    at = [M.scan_gamma(model, new[0], nz, qmin=0.1, qmax=1.5, nq=8).sigma_max]
    monkeypatch.setattr(M, "REFERENCE", True)
    at.append(M.scan_gamma(model, new[0], nz, qmin=0.1, qmax=1.5, nq=8).sigma_max)
    assert abs(at[0] - at[1]) < 1e-6              # sigma at the maximiser, both routes


@pytest.mark.parametrize("fail", [1, 2])
def test_krylov_schur_survives_a_schur_form_lapack_cannot_reorder(stiff, monkeypatch, fail):
    """Ritz values of almost equal modulus at the restart's cut made LAPACK refuse to reorder (seen at
    Gamma = 0.5 and at b = 1 on nz = 300-450): the restart moves the cut, or restarts from one vector."""
    import continuum.floquet.krylov as K
    from scipy.linalg import LinAlgError, schur

    calls = {"n": 0}

    def refusing(*a, **kw):
        calls["n"] += 1
        if calls["n"] <= fail:
            raise LinAlgError("Leading eigenvalues do not satisfy sort condition.")
        return schur(*a, **kw)
    monkeypatch.setattr(K, "schur", refusing)
    q = 0.3
    mu = np.linalg.eigvals(period_map(stiff, q, np.eye(nvec(30))))
    ref = mu[np.argsort(-np.abs(mu))][:2]
    d = dominant(lambda v: period_map(stiff, q, v), nvec(30), k=2, tol=1e-12, ncv=5, keep=3)
    assert calls["n"] >= fail and d.converged and np.allclose(np.abs(d.values), np.abs(ref), rtol=1e-9, atol=0)


def test_a_solve_that_does_not_converge_takes_the_reference_route(monkeypatch):
    import continuum.floquet.krylov as K

    bs = base_state(SOFT, 60)
    ref = M.sample_q(bs, 0.317)
    real = K._solver
    monkeypatch.setattr(K, "_solver", lambda n, k, v0, tol, ncv, keep, maxmv: real(n, k, v0, tol, ncv, keep, 3))
    got = M.sample_q(bs, 0.317)      # three matvecs cannot converge: ARPACK finishes the job
    assert got.matvecs > 6 and abs(got.sigma - ref.sigma) < 1e-7 and got.branch == ref.branch
