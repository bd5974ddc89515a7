"""LIGGGHTS `fix ave/euler` cell averages → particles.h5 `/observables/liggghts_euler` (paper units).

An independent route to the Eulerian fields: LIGGGHTS bins grains by centre into its own
regular 3D grid (cells of `cell_size_relative` × the neighbour cut-off, laid over the whole
simulation domain, so they are not aligned with the walls) and writes, every dump step,
the Favre-averaged velocity, the volume fraction and the pressure −tr(σ)/3 (kinetic about the
cell mean + contact virial, over the cell volume) as legacy VTK polydata of cell centres.

The slab is quasi-2D: the y cells that cut the front–back gap are combined into one column
per (x, z) cell, volume fraction as solid volume over the slab volume dx·gap·dz, velocity
mass-weighted, pressure as the stress summed over the column and divided by the slab volume.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from granconv.errors import InputError
from granconv.units import Units

EULER_DIR = "euler"
CELL_SIZE_RELATIVE = 3.0   # LIGGGHTS's minimum: the cells are 3 neighbour cut-offs wide


def read_vtk(path: Path) -> dict:
    """Points (n, 3) and point data (v_avg (n, 3), volumefraction, radius, pressure) of one euler VTK file."""
    lines = path.read_text().split("\n")
    out, i = {}, 0
    while i < len(lines):
        words = lines[i].split()
        if words[:1] == ["POINTS"]:
            n = int(words[1])
            out["points"] = np.array(" ".join(lines[i + 1:i + 1 + n]).split(), float).reshape(n, 3)
            i += n
        elif words[:1] in (["VECTORS"], ["SCALARS"]):
            n = len(out["points"])
            start = i + (1 if words[0] == "VECTORS" else 2)   # SCALARS carry a LOOKUP_TABLE line
            width = 3 if words[0] == "VECTORS" else 1
            vals = np.array(" ".join(lines[start:start + (n * width + 2) // 3 + n]).split()[:n * width], float)
            out[words[1]] = vals.reshape(n, 3) if width == 3 else vals
            i = start
        i += 1
    if "points" not in out or "v_avg" not in out:
        raise InputError(f"euler dump {path}: not a LIGGGHTS ave/euler VTK file (no POINTS / v_avg)")
    return out


def cell_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct cell-centre coordinates along x, y, z (a regular grid)."""
    return tuple(np.unique(np.round(points[:, k], 9)) for k in range(3))


def slab_columns(vtk: dict, axes, gap: float) -> dict:
    """Combine the y cells of one frame into (nz, nx) slab columns: phi, vx, vz, pressure (SI)."""
    ax, ay, az = axes
    shape = (len(az), len(ay), len(ax))
    ix = np.searchsorted(ax, np.round(vtk["points"][:, 0], 9))
    iy = np.searchsorted(ay, np.round(vtk["points"][:, 1], 9))
    iz = np.searchsorted(az, np.round(vtk["points"][:, 2], 9))
    dy = float(ay[1] - ay[0]) if len(ay) > 1 else gap

    def grid(vals):
        g = np.zeros(shape)
        g[iz, iy, ix] = vals
        return g
    phi = grid(vtk["volumefraction"])
    weight = phi.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        vx = (phi * grid(vtk["v_avg"][:, 0])).sum(axis=1) / weight
        vz = (phi * grid(vtk["v_avg"][:, 2])).sum(axis=1) / weight
    return {"phi": weight * dy / gap, "vx": vx, "vz": vz,
            "pressure": grid(vtk.get("pressure", np.zeros(len(ix)))).sum(axis=1) * dy / gap}


def write_euler(f, dem_dir: Path, steps: np.ndarray, time: np.ndarray, p, units: Units) -> int:
    """Read every euler VTK of the vibration into `f` as `/observables/liggghts_euler`; returns the frames."""
    files = {int(x.stem.split("_")[-1]): x for x in (dem_dir / EULER_DIR).glob("euler_*.vtk")}
    missing = [int(s) for s in steps if int(s) not in files]
    if missing:
        raise InputError(f"euler dumps in {dem_dir / EULER_DIR}: steps {missing[:3]} missing (run incomplete?)")
    first = read_vtk(files[int(steps[0])])
    axes = cell_axes(first["points"])
    L, V = units.length_m, units.velocity_m_s
    stress_unit = p.density * V * V   # paper stress unit: rho_s (g/omega)^2 (granconv.fields stress / material density)
    nz, nx = len(axes[2]), len(axes[0])
    g = f.create_group("observables/liggghts_euler")
    out = {k: g.create_dataset(k, shape=(len(steps), nz, nx), dtype="f8") for k in ("phi", "vx", "vz", "pressure")}
    for k, s in enumerate(steps):
        cols = slab_columns(read_vtk(files[int(s)]) if k else first, axes, p.gap)
        out["phi"][k], out["pressure"][k] = cols["phi"], cols["pressure"] / stress_unit
        out["vx"][k], out["vz"][k] = cols["vx"] / V, cols["vz"] / V
    g.create_dataset("step", data=steps)
    g.create_dataset("time", data=time)
    spacing = [float(a[1] - a[0]) / L if len(a) > 1 else float("nan") for a in axes]
    g.create_dataset("x", data=axes[0] / L)
    g.create_dataset("z", data=axes[2] / L)
    g.attrs["cell_size"] = np.array(spacing)          # dx, dy, dz of LIGGGHTS's grid, paper lengths
    g.attrs["layout"] = ("(frame, z, x) slab columns of fix ave/euler cells (y cells combined over the gap); "
                         "x, z cell centres in the box frame; phi solid fraction of the slab, vx vz Favre "
                         "velocity (g/omega), pressure -tr(sigma)/3 over the slab volume in rho_s (g/omega)^2")
    g.attrs["cell_size_relative"] = CELL_SIZE_RELATIVE
    return len(steps)
