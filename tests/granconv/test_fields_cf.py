"""The h5py field writer makes the file xarray's h5netcdf store made (the former writer, kept here as the reference)."""
import weakref

import h5py
import numpy as np
import pytest

from granconv import fields
from granconv.fields import Grid, write_array, write_grid, write_var

from tests.helpers.identical import h5_content

xr = pytest.importorskip("xarray")
h5netcdf = pytest.importorskip("h5netcdf")


class _View:
    """The h5netcdf view of an open h5py file, kept per file while nothing else changes its groups."""
    views: dict = {}

    @classmethod
    def of(cls, f, group):
        sig = (tuple(f.keys()), tuple(f[group].keys()) if group in f else ())
        hit = cls.views.get(id(f))
        if hit is None or hit[0]() is not f or hit[2] != sig:
            hit = (weakref.ref(f), h5netcdf.File(f, "r+"), None)
        cls.views[id(f)] = hit
        return hit[1]

    @classmethod
    def written(cls, f, group):
        ref, nc, _ = cls.views[id(f)]
        cls.views[id(f)] = (ref, nc, (tuple(f.keys()), tuple(f[group].keys())))


def _put_xarray(f, group, variables, lead=None, encoding=None, dims=()):
    """The former `granconv.fields._put`: an xarray Dataset dumped into the group by xarray's h5netcdf store."""
    from xarray.backends import H5NetCDFStore

    scale = fields.si_scale(f)
    dims = tuple(dict.fromkeys((*dims, *(d for v in variables.values() for d in v[0]))))
    coords = fields._coords(f, group, dims, lead or {}, scale)
    bounds = {k: coords.pop(k) for k in [k for k in coords if k.endswith("_bounds")]}
    ds = xr.Dataset({**variables, **bounds}, coords=coords)
    filt = fields.FIELD_FILTERS  # in xarray's words (the former writer had zlib, complevel 4)
    xr_filters = ({"zlib": True, "complevel": filt["compression_opts"]} if filt.get("compression") == "gzip"
                  else {"zlib": False})
    for name in ds.variables:
        if name in coords or name in bounds:
            ds[name].encoding = {"_FillValue": None}
        else:
            ds[name].encoding = {**xr_filters, **(encoding or {})}
    nc = _View.of(f, group)
    g = nc[group] if group in nc.groups else nc.create_group(group)
    ds.dump_to_store(H5NetCDFStore(g, mode="r+"))
    _View.written(f, group)


def _write(path):
    """Every kind of variable the stages write: grid, fields with errors, phase bins (bounds), snapshots (time),
    float32 block means with chunks and shuffle, a series on a dimension without coordinate, later additions."""
    rng = np.random.default_rng(4)
    grid = Grid(3.0, 2.0, 6, 4)
    ph = 2 * np.pi * np.arange(5) / 5
    with h5py.File(path, "w") as f:
        f.attrs["unit_length_m"], f.attrs["unit_time_s"] = 4e-4, 6.4e-3
        write_grid(f, grid)
        rho = rng.uniform(size=(4, 6))
        rho[0, 0] = np.nan
        write_var(f, "cycle_mean", "rho", rho, stderr=0.1 * rho)
        write_var(f, "cycle_mean", "sigma_kin_xz", rng.normal(size=(4, 6)), attrs={"long_name": "kinetic xz"})
        write_var(f, "phase", "jx", rng.normal(size=(5, 4, 6)), stderr=rng.uniform(size=(5, 4, 6)), phase=ph)
        write_var(f, "phase", "vz", rng.normal(size=(5, 4, 6)))
        write_array(f, "phase", "count", np.full(5, 3.0), ("phase",))
        write_array(f, "phase_blocks", "rho", rng.uniform(size=(2, 5, 4, 6)).astype(np.float32),
                    ("block", "phase", "z", "x"), coords={"phase": ph},
                    encoding={"chunksizes": (1, 5, 4, 6), "shuffle": True})
        write_array(f, "phase_blocks", "cycles_per_block", np.array([3.0, 2.0]), ("block",))
        write_var(f, "snapshots", "rho", rng.uniform(size=(3, 4, 6)), time=np.array([0.0, 1.5, 3.0]))
        write_array(f, "convergence", "residual", rng.uniform(size=7), ("period",))
        write_array(f, "convergence", "steps", np.arange(7), ("period",))


def _storage(path):
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda n, o: out.__setitem__(n, (o.chunks, o.compression, o.compression_opts, o.shuffle,
                                                      repr(o.fillvalue))) if isinstance(o, h5py.Dataset) else None)
    return out


@pytest.mark.parametrize("filters", [{}, {"compression": "gzip", "compression_opts": 4}])
def test_h5py_writer_makes_the_file_xarray_made(tmp_path, monkeypatch, filters):
    monkeypatch.setattr(fields, "FIELD_FILTERS", filters)
    _write(tmp_path / "new.h5")
    monkeypatch.setattr(fields, "_put", _put_xarray)
    _write(tmp_path / "old.h5")
    new, old = h5_content(tmp_path / "new.h5"), h5_content(tmp_path / "old.h5")
    assert sorted(new) == sorted(old)
    assert [k for k in old if new[k] != old[k]] == []
    assert _storage(tmp_path / "new.h5") == _storage(tmp_path / "old.h5")
    ds = xr.open_dataset(tmp_path / "new.h5", group="phase")  # and its clients read it back
    assert list(ds["jx"].dims) == ["phase", "z", "x"] and ds["phase"].attrs["bounds"] == "phase_bounds"
    assert np.isnan(ds["jx"].encoding["_FillValue"])


def test_writing_fields_imports_no_xarray(tmp_path):
    """The write path stays free of xarray, h5netcdf, pandas and dask (~2 s of every stage's start-up)."""
    import subprocess
    import sys

    code = ("import sys, h5py, numpy as np\nfrom granconv.fields import Grid, write_grid, write_var\n"
            f"with h5py.File({str(tmp_path / 'f.h5')!r}, 'w') as f:\n"
            "    write_grid(f, Grid(1.0, 1.0, 4, 4))\n"
            "    write_var(f, 'phase', 'rho', np.ones((2, 4, 4)), stderr=np.ones((2, 4, 4)), phase=np.arange(2.0))\n"
            "print(sorted(m for m in ('xarray', 'h5netcdf', 'pandas', 'dask') if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert p.stdout.strip() == "[]"
