"""`granconv cg` end to end on synthetic particles.h5 files: output layout, averages, drift, bad input."""
import math
import shutil

import h5py
import numpy as np
import pytest

from granconv.fields import read_fields

from tests.helpers.cli import assert_one_line_error, run_cli, run_cli_here
from tests.helpers.cg import ROLL_BOX, TWO_PI, roll_particles, synth_case, write_particles

W = H = ROLL_BOX


@pytest.fixture(scope="module")
def roll_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("cg_roll")
    case, n = roll_particles(d / "particles.h5")
    proc = run_cli_here("cg", d / "particles.h5", "--out", d / "fields.h5")
    assert proc.returncode == 0, proc.stderr
    return d, case, n


def test_output_layout_attrs_and_mass(roll_run):
    d, case, n = roll_run
    fs = read_fields(d / "fields.h5")
    g = fs.grid
    assert (g.nx, g.nz) == (20, 20) and math.isclose(g.width, W)
    rho = fs.get("cycle_mean", "rho")
    assert abs(rho.sum() * g.dx * g.dz * 1.0 - n * math.pi / 6) < 1e-10 * n
    a = fs.attrs
    for k in ("kernel", "width", "n_frames_used", "transient_cycles", "density_floor", "T_g_degrees_of_freedom",
              "upstream_particles_input_hash", "frames_used_first", "frames_used_last"):
        assert k in a, k
    assert a["kernel"] == "lucy" and a["transient_cycles"] == 1 and a["n_frames_used"] == 5 * 16
    assert a["frames_used_first"] == 16 and a["T_g_degrees_of_freedom"] == 2
    with h5py.File(d / "particles.h5") as f:
        assert a["upstream_particles_input_hash"] == f.attrs["input_hash"]
    for v in ("rho", "jx", "jz", "vx", "vz", "T_g", "p_kin"):
        assert fs.has("cycle_mean", v) and fs.has("cycle_mean", v + "_stderr")
        assert fs.get("phase", v).shape == (16, 20, 20)
    assert np.all(fs.get("phase", "count") == 5)
    # mass is conserved in every phase bin too
    pr = fs.get("phase", "rho").sum(axis=(1, 2)) * g.dx * g.dz
    assert np.allclose(pr, n * math.pi / 6, rtol=1e-12)
    # masked (NaN) below the floor, finite above it
    vx = fs.get("cycle_mean", "vx")
    assert np.all(np.isnan(vx[rho < a["density_floor"]])) and np.all(np.isfinite(vx[rho >= a["density_floor"]]))
    assert (d / "fields.xdmf").is_file() and "cycle_mean/rho" in (d / "fields.xdmf").read_text()
    assert "psi_relative_divergence" in h5py.File(d / "fields.h5")["cycle_mean"].attrs


def test_xarray_opens_every_group(roll_run):
    import xarray as xr
    d, _, _ = roll_run
    for group in ("cycle_mean", "phase", "drift"):
        ds = xr.open_dataset(d / "fields.h5", engine="h5netcdf", group=group)
        assert ds["rho"].dims[-2:] == ("z", "x")
        if group == "phase":
            assert ds["rho"].dims[0] == "phase" and ds.sizes["phase"] == 16
        ds.close()


def test_drift_matches_eulerian_mean_and_the_roll(roll_run):
    d, _, _ = roll_run
    fs = read_fields(d / "fields.h5")
    g = fs.grid
    X, Z = np.meshgrid(g.x, g.z)
    om, x0, z0 = 0.005, W / 2, H / 2
    core = np.hypot(X - x0, Z - z0) < 9.0  # uniform density, a kernel cut-off + amplitude inside the disk edge
    ex, ez = -om * (Z - z0), om * (X - x0)
    scale = om * 9.0
    for grp in ("drift", "cycle_mean"):
        vx, vz = fs.get(grp, "vx"), fs.get(grp, "vz")
        err = np.hypot(vx - ex, vz - ez)[core]
        assert np.max(err) < 0.02 * scale, (grp, np.max(err) / scale)
    dvx, dvz = fs.get("drift", "vx"), fs.get("drift", "vz")
    both = np.isfinite(dvx) & np.isfinite(fs.get("cycle_mean", "vx"))
    assert both.sum() > 100
    # the bounce (A = 2, 400 x the roll speed at the centre) averages out of the Eulerian mean
    assert np.max(np.abs(fs.get("cycle_mean", "vz")[core] - ez[core])) < 0.02 * scale
    # the roll is counter-clockwise: ψ has a maximum inside
    psi = fs.get("cycle_mean", "psi")
    assert psi.max() > 0 and abs(psi.min()) < 0.05 * psi.max()
    # T_g: the rigid motion has no fluctuations about the local mean velocity: tiny beside A²
    T = fs.get("cycle_mean", "T_g")
    assert np.nanmax(T[core]) < 1e-3 * 2.0**2


def test_uneven_phase_sampling_is_refused(tmp_path):
    """Cycles whose dumps are not evenly spread are skipped; none left → one-line error, nothing written."""
    P = 8
    t = []
    for c in range(5):
        t += list(c * TWO_PI + np.sort(np.random.default_rng(c).uniform(0, TWO_PI, P)))
    roll_particles(tmp_path / "p.h5", cycles=5, P=P, times=np.array(t))
    proc = run_cli("cg", tmp_path / "p.h5", "--out", tmp_path / "f.h5", "--phase-bins", "8")
    assert_one_line_error(proc, "--transient-cycles", "evenly sampled")
    assert not (tmp_path / "f.h5").exists()


def test_up_to_date_skip_and_set_aside(tmp_path):
    roll_particles(tmp_path / "p.h5", cycles=3, transient=0, Rb=6)
    out = tmp_path / "f.h5"
    assert run_cli("cg", tmp_path / "p.h5", "--out", out).returncode == 0
    again = run_cli("cg", tmp_path / "p.h5", "--out", out)
    assert again.returncode == 0 and "up to date" in again.stderr
    other = run_cli("cg", tmp_path / "p.h5", "--out", out, "--kernel", "gaussian", "--width-d", "1")
    assert other.returncode == 0 and "kept as" in other.stderr
    assert len(list(tmp_path.glob("f.superseded-*.h5"))) == 1
    with h5py.File(out) as f:
        assert f.attrs["kernel"] == "gaussian"


@pytest.fixture(scope="module")
def small_particles(tmp_path_factory):
    d = tmp_path_factory.mktemp("cg_bad")
    roll_particles(d / "p.h5", cycles=4, transient=1, Rb=6)
    return d / "p.h5"


def _bad(tmp_path, src, *args):
    out = tmp_path / "out" / "f.h5"
    proc = run_cli("cg", src, "--out", out, *args)
    assert not out.exists() and not (out.parent.exists() and any(out.parent.iterdir()))
    return proc


def test_bad_missing_and_corrupt(tmp_path, small_particles):
    assert_one_line_error(_bad(tmp_path, tmp_path / "nope.h5"), "nope.h5", "not found")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"\x89HDF\r\n" + b"garbage" * 50)
    assert_one_line_error(_bad(tmp_path, junk), "junk.h5", "corrupt")
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(small_particles.read_bytes()[:3000])
    assert_one_line_error(_bad(tmp_path, trunc), "trunc.h5")
    # an HDF5 file that is not a particle store
    other = tmp_path / "other.h5"
    shutil.copy(small_particles, other)
    with h5py.File(other, "a") as f:
        del f["particles/all/velocity"]
    assert_one_line_error(_bad(tmp_path, other), "velocity")


def test_bad_width(tmp_path, small_particles):
    assert_one_line_error(_bad(tmp_path, small_particles, "--width-d", "0"), "--width-d", "(0, 50]")
    assert_one_line_error(_bad(tmp_path, small_particles, "--width-d", "-1"), "--width-d")
    assert_one_line_error(_bad(tmp_path, small_particles, "--width-d", "15"), "--width-d", "larger than")
    assert_one_line_error(_bad(tmp_path, small_particles, "--width-d", "nan"), "--width-d")


def test_bad_grid(tmp_path, small_particles):
    assert_one_line_error(_bad(tmp_path, small_particles, "--nx", "1"), "--nx", "[2, 4096]")
    assert_one_line_error(_bad(tmp_path, small_particles, "--nx", "4", "--width-d", "0.5"), "--width-d", "cell")
    # box edges that do not match the case's box: the grid does not fit
    p = tmp_path / "shifted.h5"
    shutil.copy(small_particles, p)
    with h5py.File(p, "a") as f:
        f["particles/all/box/edges"][0] = 30.0
    assert_one_line_error(_bad(tmp_path, p), "box edges", "do not fit")
    # a grain far outside the box
    q = tmp_path / "escaped.h5"
    shutil.copy(small_particles, q)
    with h5py.File(q, "a") as f:
        f["particles/all/position/value"][20, 3, 2] = 55.0
    assert_one_line_error(_bad(tmp_path, q), "frame 20", "outside the box")


def test_bad_phase_bins(tmp_path, small_particles):
    assert_one_line_error(_bad(tmp_path, small_particles, "--phase-bins", "32"), "--phase-bins", "at most 16")
    assert_one_line_error(_bad(tmp_path, small_particles, "--phase-bins", "0"), "--phase-bins", "[1, 1024]")


def test_bad_transient(tmp_path, small_particles):
    assert_one_line_error(_bad(tmp_path, small_particles, "--transient-cycles", "3"),
                          "--transient-cycles", "at least 2")
    assert_one_line_error(_bad(tmp_path, small_particles, "--transient-cycles", "9"),
                          "--transient-cycles", "no frames")


def test_contact_stress_from_file(tmp_path):
    """A static compressed lattice with /contacts (dem_cases layout): σᶜ = F/(a·gap) in the interior."""
    a, F, gap = 1.0, 0.5, 1.0
    xs = np.arange(0.5, W, a)
    X, Z = np.meshgrid(xs, xs)
    x, z = X.ravel(), Z.ravel()
    n = x.size
    case = synth_case(W=W, H=H, gap=gap, d=1.0, n=n, cycles=3, transient=0, phases=4, nx=20, nz=20, contacts=True)
    frames = 12
    pos = np.repeat(np.stack([x, np.full(n, 0.5), z], 1)[None], frames, 0)
    ids = np.arange(n) + 100
    key = {(int(round(xx - 0.5)), int(round(zz - 0.5))): i for i, (xx, zz) in enumerate(zip(x, z))}
    pi, pj, pf, pb = [], [], [], []
    for (p, q), i in key.items():
        for dp, dq in ((1, 0), (0, 1)):
            j = key.get((p + dp, q + dq))
            if j is not None:
                br = pos[0, i] - pos[0, j]           # dem_cases: branch = x_i − x_j
                pi.append(ids[i]); pj.append(ids[j])
                pf.append(F * br / np.linalg.norm(br))  # repulsive force on i from j
                pb.append(br)
    m = len(pi)
    tile = lambda v: np.concatenate([np.asarray(v)] * frames)
    contacts = {"pair/offsets": np.arange(frames + 1) * m, "pair/i": tile(pi), "pair/j": tile(pj),
                "pair/force": tile(pf), "pair/branch": tile(pb),
                "wall/offsets": np.zeros(frames + 1, int), "wall/i": np.zeros(0, int), "wall/wall": np.zeros(0, int),
                "wall/force": np.zeros((0, 3)), "wall/branch": np.zeros((0, 3))}
    path = tmp_path / "p.h5"
    write_particles(path, case, pos, np.zeros_like(pos), np.full(n, 0.5), contacts=contacts)
    with h5py.File(path, "a") as f:
        del f["particles/all/id"]
        f["particles/all/id"] = ids
    proc = run_cli("cg", path, "--out", tmp_path / "f.h5")
    assert proc.returncode == 0, proc.stderr
    fs = read_fields(tmp_path / "f.h5")
    g = fs.grid
    Xg, Zg = np.meshgrid(g.x, g.z)
    inner = (Xg > 6) & (Xg < W - 6) & (Zg > 6) & (Zg < H - 6)
    for comp in ("xx", "zz"):
        s = fs.get("cycle_mean", f"sigma_c_{comp}")
        assert np.max(np.abs(s[inner] / (F / (a * gap)) - 1)) < 3e-3, comp
    assert np.max(np.abs(fs.get("cycle_mean", "sigma_c_xz")[inner])) < 1e-3 * F
    assert math.isclose(np.nanmax(fs.get("cycle_mean", "p_c")[inner]), F / (a * gap), rel_tol=3e-3)


def test_memory_does_not_grow_with_frames(tmp_path):
    """Frames are streamed: the peak of Python/numpy allocations is the same for 3 and 12 cycles."""
    import tracemalloc

    from coarse_grain.pipeline import run_cg

    peaks = []
    for cycles in (3, 12):
        p = tmp_path / f"p{cycles}.h5"
        roll_particles(p, cycles=cycles, transient=0, Rb=10)
        run_cg(p, tmp_path / f"warm{cycles}.h5", progress=False, log=lambda m: None)  # numba compiled, caches warm
        tracemalloc.start()
        run_cg(p, tmp_path / f"f{cycles}.h5", progress=False, log=lambda m: None)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    file_growth = (tmp_path / "p12.h5").stat().st_size - (tmp_path / "p3.h5").stat().st_size
    assert peaks[1] < 1.2 * peaks[0] + 1e5, peaks
    assert peaks[1] - peaks[0] < 0.1 * file_growth, (peaks, file_growth)


def test_stderr_is_the_cycle_to_cycle_scatter(tmp_path):
    """A static bed whose velocity is U_c in cycle c: mean = mean(U_c), stderr = std(U_c)/√n exactly."""
    from coarse_grain.pipeline import run_cg

    xs = np.arange(0.5, W, 1.0)
    X, Z = np.meshgrid(xs, np.arange(0.5, 20, 1.0))
    x, z = X.ravel(), Z.ravel()
    n, P, cycles = x.size, 4, 9
    case = synth_case(W=W, H=H, gap=1.0, d=1.0, n=n, cycles=cycles, transient=1, phases=P, nx=20, nz=20)
    U = np.random.default_rng(2).normal(0.0, 0.05, cycles)
    F = cycles * P
    pos = np.repeat(np.stack([x, np.full(n, 0.5), z], 1)[None], F, 0)
    vel = np.zeros_like(pos)
    vel[:, :, 2] = np.repeat(U, P)[:, None]
    write_particles(tmp_path / "p.h5", case, pos, vel, np.full(n, 0.5))
    run_cg(tmp_path / "p.h5", tmp_path / "f.h5", progress=False, log=lambda m: None)
    fs = read_fields(tmp_path / "f.h5")
    rho = fs.get("cycle_mean", "rho")
    g = fs.grid
    Xg, Zg = np.meshgrid(g.x, g.z)
    c = 4.0  # Lucy cut-off at w = 2 d: beyond it the images (j_n odd at the walls) play no part
    ok = (Xg > c) & (Xg < W - c) & (Zg > c) & (Zg < 20 - c)
    used = U[1:]
    assert np.allclose(fs.get("cycle_mean", "vz")[ok], used.mean(), rtol=0, atol=1e-12)
    assert np.allclose(fs.get("cycle_mean", "vz_stderr")[ok], used.std(ddof=1) / np.sqrt(used.size), rtol=1e-9)
    assert np.allclose(fs.get("cycle_mean", "jz_stderr")[ok], rho[ok] * used.std(ddof=1) / np.sqrt(used.size), rtol=1e-9)
    assert np.max(fs.get("cycle_mean", "rho_stderr")) < 1e-12  # the bed does not move
    assert np.allclose(fs.get("phase", "vz_stderr")[:, ok], used.std(ddof=1) / np.sqrt(used.size), rtol=1e-9)


@pytest.mark.parametrize("kind", ["independent", "alternating", "wandering"])
def test_block_stderr_ratio_flags_correlated_cycles(tmp_path, kind):
    """Batch means over 6-cycle blocks vs per-cycle errors: ≈ 1 for independent cycles,
    < 1 for a period-2 alternation, > 1 for a slow wander (then *_stderr are too small)."""
    from coarse_grain.pipeline import run_cg

    xs = np.arange(0.5, W, 1.0)
    X, Z = np.meshgrid(xs, np.arange(0.5, 12, 1.0))
    x, z = X.ravel(), Z.ravel()
    n, P, cycles = x.size, 2, 81
    case = synth_case(W=W, H=H, gap=1.0, d=1.0, n=n, cycles=cycles, transient=1, phases=P, nx=16, nz=16)
    rng = np.random.default_rng({"independent": 5, "alternating": 6, "wandering": 7}[kind])
    e = rng.normal(0.0, 0.05, cycles)
    U = {"independent": e, "alternating": 0.05 * (-1.0) ** np.arange(cycles) + 0.2 * e,
         "wandering": np.cumsum(e)}[kind]
    pos = np.repeat(np.stack([x, np.full(n, 0.5), z], 1)[None], cycles * P, 0)
    vel = np.zeros_like(pos)
    vel[:, :, 0] = np.repeat(U, P)[:, None]  # tangential to the floor: no wall image effect in x
    write_particles(tmp_path / "p.h5", case, pos, vel, np.full(n, 0.5))
    run_cg(tmp_path / "p.h5", tmp_path / "f.h5", progress=False, log=lambda m: None)
    with h5py.File(tmp_path / "f.h5") as f:
        r = float(f.attrs["stderr_block_ratio_vx"])
    lo, hi = {"independent": (0.6, 1.5), "alternating": (0.0, 0.5), "wandering": (2.0, np.inf)}[kind]
    assert lo < r < hi, (kind, r)


def test_fields_do_not_depend_on_the_thread_count(tmp_path, monkeypatch):
    """Frames are split over GRANCONV_THREADS cores, each frame deposited whole by one: same fields to the bit."""
    from coarse_grain.pipeline import run_cg

    p = tmp_path / "p.h5"
    roll_particles(p, cycles=3, transient=0, Rb=10)
    out = {}
    for threads in ("1", "2"):
        monkeypatch.setenv("GRANCONV_THREADS", threads)
        out[threads] = run_cg(p, tmp_path / f"f{threads}.h5", progress=False, log=lambda m: None)
    with h5py.File(out["1"]) as a, h5py.File(out["2"]) as b:
        for name in ("cycle_mean/rho", "cycle_mean/vx", "cycle_mean/T_g", "phase/rho"):
            assert np.array_equal(a[name][()], b[name][()], equal_nan=True), name
