"""fields.h5 and solution_X.h5 open in the field's own clients: netCDF-C, xarray, cf_units, VTK's XDMF reader."""
import math

import h5py
import numpy as np
import pytest

from granconv.fields import Grid, read_fields, write_xdmf

from tests.helpers.cg import roll_particles
from tests.helpers.cli import EXAMPLES, run_cli_here

netCDF4 = pytest.importorskip("netCDF4")
xr = pytest.importorskip("xarray")
cf_units = pytest.importorskip("cf_units")


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    """A real fields.h5 (granconv cg on a turning disk of grains) and a real solution_A.h5 (granconv solve)."""
    d = tmp_path_factory.mktemp("formats")
    roll_particles(d / "particles.h5", cycles=4, P=8)
    p = run_cli_here("cg", d / "particles.h5", "--out", d / "fields.h5")
    assert p.returncode == 0, p.stderr
    p = run_cli_here("solve", "A", EXAMPLES / "paper_reference.toml", "--out", d, "--nx", "24", "--nz", "24",
                "--cycles", "1", "--quiet")
    assert p.returncode == 0, p.stderr
    return {"fields": d / "fields.h5", "solution": d / "solution_A.h5"}


KINDS = ["fields", "solution"]


def _variables(path):
    with h5py.File(path) as f:
        return {g: [n for n, d in f[g].items() if isinstance(d, h5py.Dataset)] for g in f if isinstance(f[g], h5py.Group)}


@pytest.mark.parametrize("kind", KINDS)
def test_netcdf_c_opens_every_group_and_variable(artifacts, kind):
    path = artifacts[kind]
    with netCDF4.Dataset(path) as nc:
        assert nc.Conventions == "CF-1.10"
        assert {"grid", "cycle_mean", "phase"} <= set(nc.groups)
        for gname, g in nc.groups.items():
            for vname, v in g.variables.items():
                v[...]  # reads: every dimension resolves
                assert "long_name" in v.ncattrs() or vname in ("nv",), f"{gname}/{vname} has no long_name"
            for dim in ("x", "z"):
                if dim in g.dimensions:
                    assert dim in g.variables, f"{gname}: dimension {dim} without its coordinate"


@pytest.mark.parametrize("kind", KINDS)
def test_xarray_groups_have_coordinates_and_datatree_opens(artifacts, kind):
    path = artifacts[kind]
    fs = read_fields(path)
    ds = xr.open_dataset(path, engine="h5netcdf", group="cycle_mean")
    np.testing.assert_allclose(ds["x"].values, fs.grid.x)
    np.testing.assert_allclose(ds["z"].values, fs.grid.z)
    assert ds["rho"].dims == ("z", "x")
    np.testing.assert_array_equal(ds["rho"].values, fs.get("cycle_mean", "rho"))
    ph = xr.open_dataset(path, engine="netcdf4", group="phase")
    assert ph["rho"].dims == ("phase", "z", "x") and "phase" in ph.coords and "x" in ph.coords
    tree = xr.open_datatree(path, engine="h5netcdf")
    assert {"grid", "cycle_mean", "phase"} <= set(tree.children)
    for child in tree.children.values():
        if "x" in child.dims:
            assert "x" in child.coords


@pytest.mark.parametrize("kind", KINDS)
def test_units_are_scaled_si_that_cf_units_parses(artifacts, kind):
    path = artifacts[kind]
    with h5py.File(path) as f:
        L, T = float(f.attrs["unit_length_m"]), float(f.attrs["unit_time_s"])
        seen = 0
        for gname, names in _variables(path).items():
            for n in names:
                a = f[gname][n].attrs
                if "units" not in a:
                    continue
                u = cf_units.Unit(str(a["units"]))  # raises if it does not parse
                seen += 1
                assert "paper_units" in a, f"{gname}/{n}"
        assert seen >= 10
        # one paper unit in SI: a length g/ω², a velocity g/ω, a rate ω
        assert cf_units.Unit(f["grid/x"].attrs["units"]).convert(1.0, "m") == pytest.approx(L, rel=1e-5)
        assert cf_units.Unit(f["cycle_mean/vx"].attrs["units"]).convert(1.0, "m s-1") == pytest.approx(L / T, rel=1e-5)
        assert cf_units.Unit(f["cycle_mean/rho"].attrs["units"]).is_dimensionless()
        assert f["phase/phase"].attrs["units"] == "rad"


@pytest.mark.parametrize("kind", KINDS)
def test_stderr_linked_as_ancillary_and_phase_bounds(artifacts, kind):
    with netCDF4.Dataset(artifacts[kind]) as nc:
        cm = nc["cycle_mean"]
        for name, v in cm.variables.items():
            if f"{name}_stderr" in cm.variables:
                assert v.ancillary_variables == f"{name}_stderr"
        ph = nc["phase"]
        c, b = ph["phase"][:], ph[ph["phase"].bounds][:]
        n = len(c)
        np.testing.assert_allclose(b[:, 1] - b[:, 0], 2 * math.pi / n)
        np.testing.assert_allclose(0.5 * (b[:, 0] + b[:, 1]), c)  # the coordinate is the bin centre
    with h5py.File(artifacts["fields"]) as f:  # DEM: frames sampled at the centres 2πk/N
        c = f["phase/phase"][()]
        np.testing.assert_allclose(c, 2 * math.pi * np.arange(len(c)) / len(c))


@pytest.mark.parametrize("kind", KINDS)
def test_vtk_xdmf_reader_x_z_plane_velocity_vector_phase_series(artifacts, kind, tmp_path):
    vtk = pytest.importorskip("vtkmodules.vtkIOXdmf2")
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline

    path = artifacts[kind]
    xdmf = path.with_suffix(".xdmf")
    assert xdmf.is_file(), "the stage writes the sidecar"
    fs = read_fields(path)
    g: Grid = fs.grid
    r = vtk.vtkXdmfReader()
    r.SetFileName(str(xdmf))
    r.UpdateInformation()
    info = r.GetOutputInformation(0)
    times = np.array(info.Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS()))
    np.testing.assert_allclose(times, fs.get("phase", "phase"))
    k = 2
    r.UpdateTimeStep(float(times[k]))
    out = r.GetOutputDataObject(0)
    blocks = {out.GetMetaData(i).Get(out.NAME()): out.GetBlock(i) for i in range(out.GetNumberOfBlocks())}
    cm = blocks["cycle_mean"]
    x0, x1, y0, y1, z0, z1 = cm.GetBounds()
    assert (x0, z0) == (0.0, 0.0) and x1 == pytest.approx(g.width) and z1 == pytest.approx(g.height)
    assert y1 - y0 < min(g.width, g.height)  # a slab in the x–z plane, not the y–z plane
    cells = lambda blk, n: vtk_to_numpy(blk.GetCellData().GetArray(n))  # noqa: E731
    np.testing.assert_array_equal(cells(cm, "rho"), fs.get("cycle_mean", "rho").ravel())
    vel = cells(cm, "velocity")
    assert vel.shape == (g.nz * g.nx, 3)
    np.testing.assert_array_equal(vel[:, 0], fs.get("cycle_mean", "vx").ravel())
    np.testing.assert_array_equal(vel[:, 2], fs.get("cycle_mean", "vz").ravel())
    ok = np.isfinite(vel[:, 0])
    assert ok.any() and np.all(vel[ok, 1] == 0.0)
    ph = blocks["phase"]
    np.testing.assert_array_equal(cells(ph, "rho"), fs.get("phase", "rho")[k].ravel())
    np.testing.assert_array_equal(cells(ph, "velocity")[:, 2], fs.get("phase", "vz")[k].ravel())
    # rewriting the sidecar from the file alone gives the same text
    again = write_xdmf(path, tmp_path / xdmf.name)
    assert again.read_text() == xdmf.read_text()
