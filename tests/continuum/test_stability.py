"""Model A base state and Floquet analysis: periodicity, exact linearisation, three routes to the
multipliers agree, mass mode, hydrostatic state, CLI bad input. Small grids (R small, so the
resolution criterion allows them); the T = R = 10 numbers are in the slow tests and the study."""
import math

import h5py
import numpy as np
import pytest

from continuum.floquet.base_state import Column, base_state, advance, hydrostatic, Grid1D, min_cells
from continuum.floquet.monodromy import floquet, direct_growth, monodromy_dense, scan_q, sigma_of
from continuum.floquet.tangent import tangent_period_q0, period_map, nvec
from granconv.errors import InputError
from tests.helpers.cli import run_cli, assert_one_line_error

SOFT = Column.of("A", T=10.0, R=2.0, gamma=1.2, H=10.0)  # strongly sloshing but viscous enough for 60 cells


@pytest.fixture(scope="module")
def soft_base():
    return base_state(SOFT, 60)


def test_base_state_periodic_and_mass_conserving(soft_base):
    bs = soft_base
    assert bs.residual < 1e-8
    y1, _, _ = advance(SOFT, bs.grid, bs.y0, bs.nsteps)  # independent re-integration of one period
    assert np.max(np.abs(y1 - bs.y0)) / np.max(np.abs(bs.y0)) < 1e-8
    assert abs(bs.rho0.mean() - SOFT.mean_density) / SOFT.mean_density < 1e-12
    # really sloshing: density and velocity vary strongly over the period
    _, rho, w = bs.sample(32)
    assert rho.max() / rho.min() > 3 and np.abs(w).max() > 1.0


def test_tangent_linear_is_derivative_of_period_map(soft_base):
    bs = soft_base
    n = bs.grid.nz
    v = np.random.default_rng(3).standard_normal(2 * n + 1)
    v[n] = v[-1] = 0.0
    Jv = tangent_period_q0(SOFT, bs.grid, bs.nsteps, bs.stages, v)
    eps = 1e-6
    yp, _, _ = advance(SOFT, bs.grid, bs.y0 + eps * v, bs.nsteps)
    ym, _, _ = advance(SOFT, bs.grid, bs.y0 - eps * v, bs.nsteps)
    fd = (yp - ym) / (2 * eps)
    assert np.max(np.abs(fd - Jv)) / np.max(np.abs(Jv)) < 1e-6


def test_floquet_monodromy_arnoldi_and_direct_integration_agree():
    m = Column.of("A", T=10.0, R=1.0, gamma=1.2)
    bs = base_state(m, 30)
    q = 0.5
    M = monodromy_dense(bs, q)
    mu_dense = np.linalg.eigvals(M)
    mu_dense = mu_dense[np.argsort(-np.abs(mu_dense))]
    r = floquet(bs, q, k=3, tol=1e-12)
    assert abs(abs(r.multipliers[0]) - abs(mu_dense[0])) < 1e-9
    # direct time integration over many periods: growth of the norm
    sd, ln = direct_growth(bs, q, periods=60, skip=25)
    assert abs(sd - sigma_of(mu_dense[0])) < 2e-3 * abs(sigma_of(mu_dense[0])) + 1e-5
    # and the matrix-free period map is linear
    v = np.random.default_rng(0).standard_normal(nvec(30))
    assert np.allclose(period_map(bs, q, 2 * v), 2 * period_map(bs, q, v), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("b", [0.0, 0.8])
def test_mass_mode_multiplier_is_one_at_q0(b):
    m = Column.of("A", T=10.0, R=2.0, gamma=1.1, b=b, mean_density=0.3)
    bs = base_state(m, 80)
    mu = floquet(bs, 0.0, k=3, tol=1e-12).multipliers
    assert abs(mu[0] - 1.0) < 1e-9
    assert abs(mu[1]) < 1.0 - 1e-3  # and the 1D bouncing state itself is stable
    # continuity in q: tiny q stays close to the mass mode and decays
    mu_small = floquet(bs, 1e-4, k=3, tol=1e-12).multipliers
    assert 0.9 < abs(mu_small[0]) < 1.0


def test_gamma0_hydrostatic_state_is_steady_and_stable():
    m = Column.of("A", T=10.0, R=2.0, gamma=0.0)
    g = Grid1D(40, m.H)
    rho = hydrostatic(m, g)
    y0 = np.concatenate([rho, np.zeros(41)])
    y1, _, _ = advance(m, g, y0, 400)
    assert np.max(np.abs(y1 - y0)) < 1e-13
    bs = base_state(m, 40)
    assert bs.residual < 1e-12
    sig, _, _ = scan_q(bs, [0.01, 0.3, 1.0, 3.0])
    assert np.all(sig < 0)
    # slowest mode ~ the first vertical sound wave, damped at about nu (pi/H)^2 / 2
    assert abs(-sig[0] - 0.5 / m.R * (math.pi / m.H) ** 2) / (0.5 / m.R * (math.pi / m.H) ** 2) < 0.25


def test_hydrostatic_with_excluded_volume_has_the_mean_density():
    m = Column.of("A", T=1.0, R=2.0, gamma=0.0, b=1.5, mean_density=0.5)
    rho = hydrostatic(m, Grid1D(30, m.H))
    assert abs(rho.mean() - 0.5) < 1e-10 and rho.max() * 1.5 < 1 and np.all(np.diff(rho) < 0)


def test_model_check_rejects_bad_parameters():
    for kw, frag in (({"T": 0.0}, "T = 0"), ({"R": -1.0}, "R = -1"), ({"gamma": -0.1}, "gamma"),
                     ({"b": 3.0, "mean_density": 0.5}, "b * mean_density")):
        with pytest.raises(InputError, match=frag.replace("*", r"\*")):
            Column.of("A", **kw).check()
    with pytest.raises(InputError, match="nz"):
        base_state(Column.of("A"), 40)  # T = R = 10 needs ~290 cells by the cell-Reynolds criterion
    assert min_cells(Column.of("A", gamma=1.2)) > 100


@pytest.mark.parametrize("args,frags", [
    (["--T", "-1"], ["T = -1", "(0, 1e+06]"]),
    (["--R", "0"], ["R = 0", "(0, 1e+09]"]),
    (["--gamma", "-0.2"], ["gamma", "[0, 20]"]),
    (["--nz", "20"], ["nz = 20", "nz >="]),
    (["--b", "2.5", "--mean-density", "0.5"], ["b * mean_density", "< 1"]),
    (["--gamma-scan", "1:x:3"], ["--gamma-scan", "LO:HI"]),
])
def test_cli_bad_input_one_line(args, frags):
    assert_one_line_error(run_cli("stability", "A", *args), *frags)


def test_cli_bad_model_and_case(tmp_path):
    assert_one_line_error(run_cli("stability", "B"), "model", "'A'")
    assert_one_line_error(run_cli("stability", "A", tmp_path / "nope.toml"), "not found")


def test_cli_writes_stability_file_and_skips_when_up_to_date(tmp_path):
    args = ["stability", "A", "--R", "2", "--nz", "60", "--gamma", "1.2", "--qmin", "0.2", "--qmax", "1.0",
            "--nq", "3", "--out", tmp_path]
    p = run_cli(*args)
    assert p.returncode == 0, p.stderr
    assert "max sigma_eff" in p.stdout
    with h5py.File(tmp_path / "stability_A.h5") as f:
        assert f["sigma_eff"].shape == (1, 3) and f["q"].shape == (3,)
        assert f.attrs["stage"] == "stability" and f.attrs["R"] == 2.0 and f.attrs["nz"] == 60
        assert np.all(np.isfinite(f["sigma_eff"][()])) and np.isnan(f["gamma_c"][()])
        assert f["convergence/periodicity_residual"][0] < 1e-8
        assert f["base/rho0"].shape == (64, 60)
    p2 = run_cli(*args)
    assert p2.returncode == 0 and "up to date" in p2.stderr and "max sigma_eff" not in p2.stdout


def test_numba_kernel_matches_numpy_reference():
    from continuum.floquet.tangent import lin_rhs, lin_rhs_numpy
    n, m = 17, 3
    rng = np.random.default_rng(5)
    y0 = np.concatenate([0.3 + 0.2 * rng.random(n), rng.standard_normal(n + 1)])
    y0[n] = y0[-1] = 0.0
    R, U = rng.standard_normal((n, m)), rng.standard_normal((n, m))
    W = rng.standard_normal((n + 1, m))
    W[0] = W[-1] = 0.0
    from continuum.fv.kernels_numba import kernel_eos
    from continuum.models.model_a import eos
    args = (0.7, 0.3, kernel_eos(eos), np.array([5.0, 0.4]), 0.1, 0.6)  # q, dz, eos, [T, b], nu, chi
    out = [np.empty_like(R), np.empty_like(W), np.empty_like(U)]
    lin_rhs(y0, n, *args, R, W, U, *out)
    ref = lin_rhs_numpy(y0, n, *args, R, W, U)
    for a, r in zip(out, ref):
        assert np.allclose(a, r, rtol=1e-12, atol=1e-12)

