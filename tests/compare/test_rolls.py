"""The roll finder: synthetic roll pairs with and without noise, noise-only fields."""
import numpy as np
import pytest

from compare.comparison.rolls import bed_height_from_density, find_rolls
from granconv.fields import Grid, read_fields

from tests.helpers.synthetic_fields import roll_pair, write_fields


def _file(tmp_path, grid, jx, jz, rho=None, err=0.0, seed=1, name="f.h5"):
    rng = np.random.default_rng(seed)
    rho = np.full(jx.shape, 0.5) if rho is None else rho
    stderr = None
    if err > 0:
        jx = jx + err * rng.standard_normal(jx.shape)
        jz = jz + err * rng.standard_normal(jz.shape)
        stderr = {"jx": np.full(jx.shape, err), "jz": np.full(jz.shape, err)}
    write_fields(tmp_path / name, grid, {"rho": rho, "jx": jx, "jz": jz}, stderr=stderr)
    return read_fields(tmp_path / name)


def test_roll_pair_centres_sense_and_wall_flow(tmp_path):
    grid = Grid(10.0, 8.0, 40, 32)
    _, jx, jz = roll_pair(grid, amp=0.02)
    res = find_rolls(_file(tmp_path, grid, jx, jz, err=2e-4), bed_height=8.0)
    assert res.count == 2
    left, right = res.rolls
    assert left.sense == "ccw" and right.sense == "cw"
    assert abs(left.x - 2.5) < 0.2 and abs(right.x - 7.5) < 0.2
    assert abs(left.z - 4.0) < 0.2 and abs(left.height_over_bed - 0.5) < 0.03
    assert abs(left.wall_distance - 2.5) < 0.2 and left.nearest_wall == "left"
    assert 0 < left.x_err < 0.3 and 0 < left.z_err < 0.3
    # ccw roll on the left: down at the left wall, up in the middle; mirror on the right
    assert res.flow["left_wall"]["direction"] == "down"
    assert res.flow["middle"]["direction"] == "up"
    assert res.flow["right_wall"]["direction"] == "down"
    d = res.to_dict()
    assert d["count"] == 2 and d["senses"] == "+-"


def test_noise_only_gives_no_rolls(tmp_path):
    grid = Grid(10.0, 8.0, 32, 24)
    zero = np.zeros((grid.nz, grid.nx))
    res = find_rolls(_file(tmp_path, grid, zero, zero, err=1e-3, seed=3))
    assert res.count == 0
    assert all(res.flow[k]["direction"] == "none" for k in res.flow)


def test_roll_buried_in_noise_is_not_reported(tmp_path):
    grid = Grid(10.0, 8.0, 32, 24)
    _, jx, jz = roll_pair(grid, amp=1e-4)  # flux ~3e-5, noise 1e-3
    res = find_rolls(_file(tmp_path, grid, jx, jz, err=1e-3, seed=5))
    assert res.count == 0
    res_clean = find_rolls(_file(tmp_path, grid, jx, jz, name="clean.h5"))
    assert res_clean.count == 2  # the same field without noise shows both rolls


def test_four_rolls_and_psi_error_scales_with_noise(tmp_path):
    grid = Grid(20.0, 6.0, 64, 20)
    _, jx, jz = roll_pair(grid, amp=0.02, n_rolls=4)
    res = find_rolls(_file(tmp_path, grid, jx, jz, err=1e-4), bed_height=6.0)
    assert [r.sense for r in res.rolls] == ["ccw", "cw", "ccw", "cw"]
    res2 = find_rolls(_file(tmp_path, grid, jx, jz, err=2e-4, name="g.h5"), bed_height=6.0)
    ratio = np.median(res2.psi_err) / np.median(res.psi_err)
    assert ratio == pytest.approx(2.0, rel=0.1)


def test_rolls_near_surface_of_a_bed(tmp_path):
    """Rolls confined to the top of a bed that is shorter than the box; bed height from density."""
    grid = Grid(10.0, 12.0, 30, 36)
    X, Z = np.meshgrid(grid.x, grid.z)
    rho = np.where(Z < 8.0, 0.6, 0.0)
    psi = 0.01 * np.sin(2 * np.pi * X / 10) * np.where((Z > 5) & (Z < 8), np.sin(np.pi * (Z - 5) / 3), 0)
    jx = np.gradient(psi, grid.dz, axis=0)
    jz = -np.gradient(psi, grid.dx, axis=1)
    fs = _file(tmp_path, grid, jx, jz, rho=rho)
    assert bed_height_from_density(rho, grid) == pytest.approx(8.0, abs=grid.dz)
    res = find_rolls(fs)
    assert res.bed_height_source == "density" and res.count == 2
    assert all(0.7 < r.height_over_bed < 0.9 for r in res.rolls)


def test_kernel_correlated_noise_widens_psi_errors(tmp_path):
    """With kernel-correlated noise (fields attr kernel_std), σψ grows: correlated errors add up in ψ."""
    import h5py
    from compare.comparison.rolls import correlated_noise
    grid = Grid(10.0, 8.0, 40, 32)
    rng = np.random.default_rng(0)
    n = np.array([correlated_noise((grid.nz, grid.nx), grid, 0.5, rng) for _ in range(200)])
    assert np.std(n) == pytest.approx(1.0, rel=0.1)  # unit variance per cell
    assert np.corrcoef(n[:, 10, 10], n[:, 10, 11])[0, 1] > 0.5  # neighbours correlated
    _, jx, jz = roll_pair(grid, amp=0.02)
    fs = _file(tmp_path, grid, jx, jz, err=2e-4)
    white = find_rolls(fs)
    with h5py.File(tmp_path / "f.h5", "a") as f:
        f.attrs["kernel_std"] = 0.5
    corr = find_rolls(read_fields(tmp_path / "f.h5"))
    assert np.median(corr.psi_err) > 2 * np.median(white.psi_err)
    assert corr.count == 2 and corr.to_dict()["noise_correlation_std"] == 0.5
