"""Coarse-graining physics and numerics on synthetic particles (no files)."""
import math

import numpy as np
import pytest

from coarse_grain.contacts import NAMES as CNAMES, contact_amounts
from coarse_grain.kernels import PARITY_X, PARITY_Z, Depositor, cutoff
from granconv.fields import Grid

from tests.helpers.cg import direct_sum, lattice

NAMES = ("m", "jx", "jz", "kxx", "kxz", "kzz")


def _interior(grid, c):
    """Mask of cells farther than the cut-off c from every wall."""
    X, Z = np.meshgrid(grid.x, grid.z)
    return (X > c) & (X < grid.width - c) & (Z > c) & (Z < grid.height - c)


@pytest.mark.parametrize("kind", ["lucy", "gaussian"])
@pytest.mark.parametrize("w", [0.3, 0.8, 1.3, 2.0])  # up to cut-off = half the box
def test_mass_integral_exact_with_grains_on_walls(kind, w):
    grid = Grid(17.0, 12.0, 34, 30)
    rng = np.random.default_rng(3)
    # grains everywhere, including exactly on the walls and in the corners
    x = np.r_[rng.uniform(0, 17, 200), 0.0, 17.0, 0.0, 17.0, 0.5, 16.5, 0.0]
    z = np.r_[rng.uniform(0, 12, 200), 0.0, 12.0, 12.0, 0.0, 0.0, 12.0, 6.0]
    vol = rng.uniform(0.3, 0.7, x.size)
    f = Depositor(grid, kind, w, ("m",)).deposit(x, z, vol[:, None])
    total = f[0].sum() * grid.dx * grid.dz
    assert abs(total - vol.sum()) <= 1e-13 * vol.sum()
    assert f[0].min() >= 0.0


def test_lattice_gives_the_packing_fraction_up_to_the_walls():
    """Square lattice, spacing a = d, slab gap g: φ = (π/4)(d/a)² · (2d/3g) (disk area fraction × sphere/cylinder)."""
    d, a, gap = 1.0, 1.0, 1.2
    W, H = 30.0, 24.0
    x, z = lattice(W, H, a)
    grid = Grid(W, H, 45, 36)  # cells not commensurate with the lattice
    vol = np.full(x.size, math.pi / 6 * d**3) / gap
    expect = math.pi / 4 * (d / a) ** 2 * (2 * d / (3 * gap))
    # measured: Lucy 2 d 1.3e-3 (smooth cut-off); the Gaussian's jump at 3w aliases with the lattice: 6e-3
    for kind, w, tol in (("lucy", 2.0, 2e-3), ("gaussian", 1.0, 8e-3)):
        rho = Depositor(grid, kind, w, ("m",)).deposit(x, z, vol[:, None])[0]
        inner = _interior(grid, cutoff(kind, w))
        assert np.max(np.abs(rho[inner] / expect - 1)) < tol, (kind, np.max(np.abs(rho[inner] / expect - 1)))
        # the mirror images continue a wall-aligned lattice exactly: right φ right up to the walls too
        assert np.max(np.abs(rho / expect - 1)) < tol


def test_without_mirror_the_wall_loses_mass_and_density():
    """What the wall treatment buys: dropping ghost cells (no images) loses mass within a width of the wall."""
    W, H, gap = 30.0, 24.0, 1.0
    x, z = lattice(W, H, 1.0)
    grid = Grid(W, H, 45, 36)
    vol = np.full(x.size, math.pi / 6) / gap
    dep = Depositor(grid, "lucy", 2.0, ("m",))
    pad = dep.new_padded()
    dep.add(pad, x, z, vol[:, None])
    naive = pad[0, dep.pz:dep.pz + grid.nz, dep.px:dep.px + grid.nx]  # truncated kernel, no images
    mirrored = dep.fold(pad)[0]
    assert abs(mirrored.sum() * grid.dx * grid.dz - vol.sum()) < 1e-12 * vol.sum()
    lost = 1 - naive.sum() * grid.dx * grid.dz / vol.sum()
    assert lost > 0.05  # several per cent of the mass would leak out of a 30 x 24 d box
    assert naive[0, grid.nx // 2] < 0.7 * mirrored[0, grid.nx // 2]


def _cloud(W, H, n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, W, n), rng.uniform(0, H, n), rng.uniform(0.4, 0.6, n)


def test_rigid_translation_exact_in_interior():
    W, H = 30.0, 30.0
    x, z, vol = _cloud(W, H, 3000, 1)
    U = np.array([0.37, -1.3])
    grid = Grid(W, H, 40, 40)
    dep = Depositor(grid, "lucy", 1.5, NAMES)
    a = np.stack([vol, vol * U[0], vol * U[1], vol * U[0] ** 2, vol * U[0] * U[1], vol * U[1] ** 2], 1)
    f = dep.deposit(x, z, a)
    inner = _interior(grid, dep.c) & (f[0] > 1e-3)
    assert np.max(np.abs(f[1][inner] / f[0][inner] - U[0])) < 1e-12
    assert np.max(np.abs(f[2][inner] / f[0][inner] - U[1])) < 1e-12
    # and no kinetic stress: k − j j / ρ vanishes for a rigid translation
    sxx = f[3] - f[1] ** 2 / np.where(f[0] > 0, f[0], 1)
    assert np.max(np.abs(sxx[inner])) < 1e-10
    # at the walls the normal mass flux vanishes (mirror image moves the other way)
    fine = Depositor(Grid(W, H, 400, 40), "lucy", 1.5, ("m", "jx"))
    g = fine.deposit(x, z, a[:, :2])
    at_wall = 1.5 * g[1][:, 0] - 0.5 * g[1][:, 1]   # linear extrapolation of j_x to x = 0
    assert np.max(np.abs(at_wall)) < 2e-3 * np.max(np.abs(g[1]))


def test_rigid_rotation_velocity_field():
    """v = Ω × (r̄ − r0) exactly (r̄ the kernel-weighted centre of mass) and ≈ Ω × (r − r0) on a lattice."""
    W, H = 40.0, 40.0
    x, z = lattice(W, H, 1.0)
    vol = np.full(x.size, 0.5)
    om, x0, z0 = 0.7, 18.3, 21.1
    vx, vz = -om * (z - z0), om * (x - x0)
    grid = Grid(W, H, 50, 50)
    dep = Depositor(grid, "lucy", 2.0, ("m", "jx", "jz", "kxx", "kzz", "kxz"))
    f = dep.deposit(x, z, np.stack([vol, vol * vx, vol * vz, vol * x, vol * z, vol], 1))
    rho = f[0]
    inner = _interior(grid, dep.c)
    xbar, zbar = f[3] / rho, f[4] / rho
    assert np.max(np.abs((f[1] / rho + om * (zbar - z0))[inner])) < 1e-12
    assert np.max(np.abs((f[2] / rho - om * (xbar - x0))[inner])) < 1e-12
    X, Z = np.meshgrid(grid.x, grid.z)
    err = np.hypot(f[1] / rho + om * (Z - z0), f[2] / rho - om * (X - x0))[inner]
    assert np.max(err) < 1e-3 * om * 1.0  # lattice discreteness only: well below Ω·d


def test_continuity_two_close_frames_second_order():
    """∂ρ/∂t + ∇·j = 0 for unaveraged fields: residual → 0 as the grid is refined (O(dx²))."""
    W, H = 24.0, 24.0
    rng = np.random.default_rng(5)
    n = 1500
    x = rng.uniform(2, W - 2, n)
    z = rng.uniform(2, H - 2, n)
    vol = rng.uniform(0.4, 0.6, n)
    vx, vz = rng.normal(size=n), rng.normal(size=n)
    dt = 1e-3
    res = []
    for nxz in (24, 48, 96):
        grid = Grid(W, H, nxz, nxz)
        dep = Depositor(grid, "lucy", 2.0, ("m", "jx", "jz"))
        r0 = dep.deposit(x - 0.5 * dt * vx, z - 0.5 * dt * vz, vol[:, None])[0]
        r1 = dep.deposit(x + 0.5 * dt * vx, z + 0.5 * dt * vz, vol[:, None])[0]
        j = dep.deposit(x, z, np.stack([vol, vol * vx, vol * vz], 1))
        drho = (r1 - r0) / dt
        div = np.gradient(j[1], grid.dx, axis=1) + np.gradient(j[2], grid.dz, axis=0)
        res.append(np.sqrt(np.mean((drho + div) ** 2)) / np.sqrt(np.mean(drho**2)))
    assert res[-1] < 0.02, res  # measured 0.17, 0.047, 0.012 for 24, 48, 96 cells
    order = math.log2(res[1] / res[2])
    assert order > 1.7, (res, order)


def test_direct_sum_cross_check():
    grid = Grid(14.0, 11.0, 21, 17)
    rng = np.random.default_rng(9)
    x = np.r_[rng.uniform(0, 14, 40), 0.0, 14.0]
    z = np.r_[rng.uniform(0, 11, 40), 11.0, 0.0]
    a = rng.normal(size=(x.size, 6))
    for kind, w in (("lucy", 1.2), ("gaussian", 0.9), ("lucy", 2.6)):
        fast = Depositor(grid, kind, w, NAMES).deposit(x, z, a)
        ref = direct_sum(grid, kind, w, x, z, a, [PARITY_X[n] for n in NAMES], [PARITY_Z[n] for n in NAMES])
        assert np.max(np.abs(fast - ref)) < 1e-12 * np.max(np.abs(ref))


def _disordered(W, H, seed):
    """Jittered square lattice (disordered dense packing stand-in), spacing d = 1."""
    rng = np.random.default_rng(seed)
    x, z = lattice(W, H, 1.0)
    return np.clip(x + rng.uniform(-0.25, 0.25, x.size), 0, W), np.clip(z + rng.uniform(-0.25, 0.25, z.size), 0, H)


def width_scan(widths, kind="lucy", seed=0):
    """Interior relative noise of ρ and deviation of a smooth velocity field, per width (in d)."""
    W, H = 40.0, 40.0
    x, z = _disordered(W, H, seed)
    vol = np.full(x.size, math.pi / 6)
    U = 0.1 * np.sin(2 * math.pi * z / H)  # smooth macroscopic shear profile
    grid = Grid(W, H, 80, 80)
    out = []
    for w in widths:
        dep = Depositor(grid, kind, w, ("m", "jx"))
        f = dep.deposit(x, z, np.stack([vol, vol * U], 1))
        inner = _interior(grid, dep.c)
        rho = f[0][inner]
        _, Z = np.meshgrid(grid.x, grid.z)
        v = (f[1] / np.where(f[0] > 0, f[0], np.nan))[inner]
        dv = v - 0.1 * np.sin(2 * math.pi * Z[inner] / H)
        out.append((w, float(np.std(rho) / np.mean(rho)), float(np.mean(rho)),
                    float(np.sqrt(np.nanmean(dv**2)) / 0.1), float(np.mean(rho == 0))))
    return out


def test_too_small_width_shows_particle_scale_noise():
    small, ok = width_scan([0.25, 2.0])
    assert small[1] > 0.5          # peaks at each grain: φ swings by more than its mean (measured 1.3)
    assert small[4] > 0.05         # and some cells between grains are empty
    assert ok[1] < 0.03 and ok[4] == 0  # at w = 2 d: 2.5 % (the packing's own disorder at that scale)
    assert small[1] > 20 * ok[1]


@pytest.mark.slow
def test_width_scan_plateau():
    widths = [0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0]
    scan = width_scan(widths)
    noise = [s[1] for s in scan]
    mean = [s[2] for s in scan]
    verr = [s[3] for s in scan]
    # noise falls monotonically from the particle scale (measured 1.33 at 0.25 d, 0.10 at 1 d, 0.010 at 3 d)
    assert all(a > b for a, b in zip(noise, noise[1:]))
    assert all(n < 0.05 for w, n in zip(widths, noise) if w >= 1.5)
    # plateau: mean φ within 0.2 % of the packing fraction from 0.75 d on; the velocity profile within
    # 1.5 % over 0.75-2 d (measured 0.8-1.4 %); beyond, smoothing of the profile itself grows (3 % at 3 d)
    phi = math.pi / 6
    assert all(abs(m / phi - 1) < 2e-3 for w, m in zip(widths, mean) if w >= 0.75)
    assert all(e < 0.015 for w, e in zip(widths, verr) if 0.75 <= w <= 2.0)
    assert verr[-1] > verr[widths.index(1.0)]


def test_contact_stress_of_a_compressed_lattice():
    """Square lattice (spacing a) with every neighbour pair pressed by F along the bond: σxx = σzz = F/(a·gap)."""
    W, H, a, gap, F = 30.0, 30.0, 1.0, 1.0, 0.8
    x, z = lattice(W, H, a)
    n = x.size
    pos = np.stack([x, np.zeros(n), z], 1)
    idx = {(round(xx / a - 0.5), round(zz / a - 0.5)): i for i, (xx, zz) in enumerate(zip(x, z))}
    rows, force, branch = [], [], []
    for (p, q), i in idx.items():
        for dp, dq in ((1, 0), (0, 1)):
            j = idx.get((p + dp, q + dq))
            if j is None:
                continue
            b = pos[j] - pos[i]
            rows.append(i)
            force.append(-F * b / np.linalg.norm(b))  # repulsion: force on i points away from j
            branch.append(b)
    rows, force, branch = np.array(rows), np.array(force), np.array(branch)
    grid = Grid(W, H, 40, 40)
    dep = Depositor(grid, "lucy", 2.0, CNAMES)
    cx, cz, amt = contact_amounts(pos, rows, force, branch, gap)
    s = dep.deposit(cx, cz, amt)
    inner = _interior(grid, dep.c + a)
    expect = F / (a * gap)
    assert np.max(np.abs(s[0][inner] / expect - 1)) < 2e-3
    assert np.max(np.abs(s[2][inner] / expect - 1)) < 2e-3
    assert np.max(np.abs(s[1][inner])) < 1e-3 * expect
    # integral identity: ∫σxx dA·gap = −Σ f_x b_x to round-off
    assert abs(s[0].sum() * grid.dx * grid.dz * gap + np.sum(force[:, 0] * branch[:, 0])) < 1e-10 * n * F


def test_granular_temperature_of_a_thermal_cloud():
    """Gaussian velocities (T_x ≠ T_z) about a uniform drift: σᵏ/ρ gives the component temperatures.

    The kernel-weighted local mean velocity is estimated from the same grains, which lowers the
    expected T by the factor 1 − Σφ²/(Σφ)² (an effective number of grains under the kernel).
    """
    from coarse_grain.pipeline import _frame_quantities

    W = H = 40.0
    rng = np.random.default_rng(11)
    x, z = _disordered(W, H, 4)
    vol = np.full(x.size, math.pi / 6)
    Tx, Tz = 0.04, 0.09
    grid = Grid(W, H, 40, 40)
    dep = Depositor(grid, "lucy", 2.0, NAMES)
    inner = _interior(grid, dep.c)
    Tsx, Tsz = [], []
    for _ in range(20):
        vx = 0.3 + rng.normal(0, math.sqrt(Tx), x.size)
        vz = -0.1 + rng.normal(0, math.sqrt(Tz), x.size)
        f = dep.deposit(x, z, np.stack([vol, vol * vx, vol * vz, vol * vx * vx, vol * vx * vz, vol * vz * vz], 1))
        q = _frame_quantities(f, None)
        Tsx.append(np.mean((q[6] / q[0])[inner]))
        Tsz.append(np.mean((q[8] / q[0])[inner]))
    # effective number of grains under the kernel, (Σφ)²/Σφ² ≈ 1/(n ∫φ̂² dA) with n = 1 grain per d²
    one = Depositor(grid, "lucy", 2.0, ("m",)).deposit(np.array([20.0]), np.array([20.0]), np.ones((1, 1)))[0]
    n_eff = 1.0 / (np.sum(one**2) * grid.dx * grid.dz)
    factor = 1 - 1 / n_eff
    assert abs(np.mean(Tsx) / (Tx * factor) - 1) < 0.03, (np.mean(Tsx), Tx * factor, n_eff)
    assert abs(np.mean(Tsz) / (Tz * factor) - 1) < 0.03, (np.mean(Tsz), Tz * factor, n_eff)
