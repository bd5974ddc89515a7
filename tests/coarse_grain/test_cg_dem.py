"""Coarse-graining a real (tiny) LIGGGHTS run (the shared `tiny_dem_run`); needs LIGGGHTS."""
import math

import h5py
import numpy as np

from granconv.fields import read_fields

from tests.helpers.cli import run_cli


def test_cg_of_a_real_tiny_dem_run(tmp_path, tiny_dem_run):
    _, _, particles, _ = tiny_dem_run  # 3 cycles, contacts recorded (tests/conftest.py)
    fields = tmp_path / "fields.h5"
    proc = run_cli("cg", particles, "--out", fields)
    assert proc.returncode == 0, proc.stderr
    with h5py.File(particles) as f:
        r = f["particles/all/radius"][:]
        gap = float(f["particles/all/box/edges/value"][0][1])
        hash_in = f.attrs["input_hash"]
    fs = read_fields(fields)
    g = fs.grid
    volume = float(np.sum(4 / 3 * math.pi * r**3))
    assert abs(fs.get("cycle_mean", "rho").sum() * g.dx * g.dz * gap / volume - 1) < 1e-12
    assert np.allclose(fs.get("phase", "rho").sum(axis=(1, 2)) * g.dx * g.dz * gap, volume, rtol=1e-12)
    assert fs.attrs["upstream_particles_input_hash"] == hash_in
    assert fs.attrs["n_cycles_used"] == 2 and fs.attrs["n_frames_used"] == 16
    assert (g.nx, g.nz) == (32, 32)  # the continuum grid of the case
    rho = fs.get("cycle_mean", "rho")
    for v in ("vx", "vz", "T_g"):
        a = fs.get("cycle_mean", v)
        assert np.all(np.isfinite(a[rho >= fs.attrs["density_floor"]])) and np.all(np.isnan(a[rho < fs.attrs["density_floor"]]))
    assert np.nanmin(fs.get("cycle_mean", "T_g")) >= 0
    # contacts were recorded: compressive contact pressure in the bed, zero where there are no grains
    pc = fs.get("cycle_mean", "p_c")
    assert np.max(pc) > 0 and np.all(pc[rho == 0] == 0)
    import xarray as xr
    with xr.open_dataset(fields, engine="h5netcdf", group="cycle_mean") as ds:
        assert ds["rho"].shape == (32, 32)
