"""`granconv cg` on H5MD trajectories of other writers: MDAnalysis' H5MDWriter (Å, ps, no observables, no
radius), units converted, and the inputs that used to pass silently with wrong results."""
import shutil

import h5py
import numpy as np
import pytest

from granconv.case import case_config
from granconv.case_toml import case_toml
from granconv.fields import read_fields
from granconv.units import Units

from tests.helpers.cg import roll_particles
from tests.helpers.cli import assert_one_line_error, run_cli, run_cli_here

CYCLES, P = 4, 8


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """The turning disk written by granconv's own layout (paper units), and its fields."""
    d = tmp_path_factory.mktemp("foreign")
    case, n = roll_particles(d / "particles.h5", cycles=CYCLES, P=P)
    (d / "case.toml").write_text(case_toml(case_config(case)))
    p = run_cli_here("cg", d / "particles.h5", "--out", d / "fields.h5")
    assert p.returncode == 0, p.stderr
    return d, case, read_fields(d / "fields.h5")


def _same_fields(a, b, rtol=1e-5):
    for group, name in (("cycle_mean", "rho"), ("cycle_mean", "vx"), ("cycle_mean", "vz"), ("drift", "vx"),
                        ("phase", "rho")):
        x, y = a.get(group, name), b.get(group, name)
        scale = np.nanmax(np.abs(x))
        np.testing.assert_allclose(np.nan_to_num(y), np.nan_to_num(x), atol=rtol * scale, err_msg=f"{group}/{name}")


def test_mdanalysis_h5mdwriter_file_round_trip(ref):
    mda = pytest.importorskip("MDAnalysis")
    from MDAnalysis.coordinates.memory import MemoryReader

    d, case, fs = ref
    u_case = Units(case["drive"]["frequency_hz"])
    with h5py.File(d / "particles.h5") as f:
        pos, vel = f["particles/all/position/value"][()], f["particles/all/velocity/value"][()]
        t = f["particles/all/position/time"][()]
        edges = f["particles/all/box/edges"][()]
    A = u_case.length_m * 1e10              # Å per paper length
    ps = u_case.time_s * 1e12               # ps per paper time
    u = mda.Universe.empty(pos.shape[1], trajectory=True, velocities=True)
    dims = np.tile(np.r_[edges * A, 90, 90, 90], (len(pos), 1))
    u.load_new((pos * A).astype(np.float32), format=MemoryReader, velocities=(vel * A / ps).astype(np.float32),
               dimensions=dims, dt=float((t[1] - t[0]) * ps))
    u.trajectory.units = {"time": "ps", "length": "Angstrom", "velocity": "Angstrom/ps"}
    out = d / "mda.h5md"
    with mda.Writer(str(out), n_atoms=u.atoms.n_atoms, velocities=True, positions=True) as w:
        for _ in u.trajectory:
            w.write(u.atoms)
    w.h5md_file.close()  # MDAnalysis 2.11's H5MDWriter leaves its file open (no close of its own)
    p = run_cli("cg", out, "--case", d / "case.toml", "--radius-mm", "0.5", "--out", d / "fields_mda.h5")
    assert_one_line_error(p, "periodic")  # the writer always says periodic: refused, not ignored
    with h5py.File(out, "r+") as f:  # what the walled box is
        f["particles/trajectory/box"].attrs["boundary"] = np.array([b"none"] * 3)
    with h5py.File(out) as f:  # the writer's own layout: particles/trajectory, Å, ps, no radius, no observables
        assert list(f["particles"]) == ["trajectory"] and "observables" not in f
        assert f["particles/trajectory/position/value"].attrs["unit"] in ("Angstrom", "A")
    p = run_cli_here("cg", out, "--case", d / "case.toml", "--radius-mm", "0.5", "--out", d / "fields_mda.h5")
    assert p.returncode == 0, p.stderr
    _same_fields(fs, read_fields(d / "fields_mda.h5"), rtol=2e-5)  # float32 in the MDAnalysis file


def _variant(ref, name, edit):
    d, case, fs = ref
    path = d / f"{name}.h5"
    shutil.copy(d / "particles.h5", path)
    with h5py.File(path, "r+") as f:
        edit(f, Units(case["drive"]["frequency_hz"]))
    return path


def test_positions_in_metres_with_their_unit_are_converted(ref):
    def metres(f, u):
        for el, scale, unit in (("position", u.length_m, "m"), ("velocity", u.velocity_m_s, "m s-1")):
            d = f[f"particles/all/{el}/value"]
            d[...] = d[()] * scale
            d.attrs["unit"] = unit
        e = f["particles/all/box/edges"]
        e[...] = e[()] * u.length_m
        e.attrs["unit"] = "m"
        f["particles/all/radius"][...] = f["particles/all/radius"][()] * u.length_m
        f["particles/all/radius"].attrs["unit"] = "m"
    path = _variant(ref, "metres", metres)
    p = run_cli_here("cg", path, "--out", path.with_name("f_metres.h5"))
    assert p.returncode == 0, p.stderr
    _same_fields(ref[2], read_fields(path.with_name("f_metres.h5")))


def test_positions_in_metres_without_a_unit_are_refused(ref):
    def metres(f, u):
        d = f["particles/all/position/value"]
        d[...] = d[()] * u.length_m
    path = _variant(ref, "bare_metres", metres)
    p = run_cli("cg", path, "--out", path.with_name("f_bare.h5"))
    assert_one_line_error(p, "solid fraction")
    assert not path.with_name("f_bare.h5").exists()


def test_times_in_seconds_with_their_unit_are_converted(ref):
    def seconds(f, u):
        for el in ("position", "velocity"):
            d = f[f"particles/all/{el}/time"]
            d[...] = d[()] * u.time_s
            d.attrs["unit"] = "s"
        del f["observables"]  # and phase, cycle from the time and the case's frequency
    path = _variant(ref, "seconds", seconds)
    p = run_cli_here("cg", path, "--out", path.with_name("f_seconds.h5"))
    assert p.returncode == 0, p.stderr
    fs = read_fields(path.with_name("f_seconds.h5"))
    assert fs.has("drift", "vx")
    _same_fields(ref[2], fs)


def test_scalar_clock_and_any_group_name(ref):
    def h5md_forms(f, u):
        f.move("particles/all", "particles/beads")
        g = f["particles/beads"]
        t = g["position/time"][()]
        for el in ("position", "velocity"):
            del g[f"{el}/time"]
            g[f"{el}/time"] = t[1] - t[0]  # H5MD fixed interval: scalar time, offset attribute
            g[f"{el}/time"].attrs["offset"] = t[0]
        del g["id"]
    path = _variant(ref, "forms", h5md_forms)
    p = run_cli_here("cg", path, "--out", path.with_name("f_forms.h5"))
    assert p.returncode == 0, p.stderr
    _same_fields(ref[2], read_fields(path.with_name("f_forms.h5")))


@pytest.mark.parametrize("boundary", [["periodic", "none", "none"], ["none", "none", "periodic"]])
def test_periodic_boundary_in_the_plane_is_refused(ref, boundary):
    def periodic(f, u):
        f["particles/all/box"].attrs["boundary"] = np.array([b.encode() for b in boundary])
    path = _variant(ref, "periodic", periodic)
    p = run_cli("cg", path, "--out", path.with_name("f_periodic.h5"))
    assert_one_line_error(p, "periodic")


def test_unknown_unit_and_missing_case_refused(ref):
    def furlongs(f, u):
        f["particles/all/position/value"].attrs["unit"] = "furlong"
    path = _variant(ref, "furlong", furlongs)
    assert_one_line_error(run_cli("cg", path, "--out", path.with_name("f_x.h5")), "unit 'furlong'")

    def anonymous(f, u):
        del f.attrs["case_json"]
    path = _variant(ref, "anonymous", anonymous)
    assert_one_line_error(run_cli("cg", path, "--out", path.with_name("f_y.h5")), "--case")
