"""The field layout shared by coarse-graining (`fields.h5`) and the solvers (`solution.h5`).

Both write the same groups, dataset names, shapes and attributes, so `compare`
treats DEM and continuum fields alike. Arrays are indexed [z, x] (rows up the box,
columns across), phase-resolved ones [phase, z, x]; all in the paper's units, with
density = solid volume fraction of the slab. See docs/formats.md.

    /grid/x (nx), /grid/z (nz)         cell centres, HDF5 dimension scales (copies at /x, /z for xarray)
    /cycle_mean/<var>, <var>_stderr    mean over whole cycles   [z, x]
    /phase/phase (np), /phase/<var>    phase bins of ωt mod 2π  [phase, z, x]
    /drift/<var>                       stroboscopic (one-cycle) drift  [z, x]
    /snapshots/time, /snapshots/<var>  instantaneous fields (solvers)   [t, z, x]

Variables: rho, jx, jz (mass flux ρv), vx, vz (masked NaN where rho < floor),
and where available T_g, p_kin, psi (stream function of the mean mass flux),
vorticity.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from granconv.artifacts import open_artifact, write_text_atomic
from granconv.errors import InputError

GROUPS = ("cycle_mean", "phase", "drift", "snapshots")
REQUIRED = {"cycle_mean": ("rho", "jx", "jz")}
VAR_UNITS = {
    "rho": "solid volume fraction",
    "jx": "solid fraction * g/omega", "jz": "solid fraction * g/omega",
    "vx": "g/omega", "vz": "g/omega",
    "T_g": "(g/omega)^2", "p_kin": "solid fraction * (g/omega)^2",
    "psi": "solid fraction * (g/omega) * g/omega^2", "vorticity": "omega",
    "count": "1", "phase": "rad", "time": "1/omega",
}


@dataclass(frozen=True)
class Grid:
    """Uniform cell-centred grid on 0 ≤ x ≤ width, 0 ≤ z ≤ height (paper units)."""
    width: float
    height: float
    nx: int
    nz: int

    @property
    def dx(self) -> float:
        return self.width / self.nx

    @property
    def dz(self) -> float:
        return self.height / self.nz

    @property
    def x(self) -> np.ndarray:
        return (np.arange(self.nx) + 0.5) * self.dx

    @property
    def z(self) -> np.ndarray:
        return (np.arange(self.nz) + 0.5) * self.dz

    def attrs(self) -> dict:
        return {"width": self.width, "height": self.height, "nx": self.nx, "nz": self.nz,
                "dx": self.dx, "dz": self.dz}


def write_grid(f: h5py.File, grid: Grid) -> None:
    g = f.require_group("grid")
    for k, v in grid.attrs().items():
        g.attrs[k] = v
    for name, vals in (("x", grid.x), ("z", grid.z)):
        d = g.create_dataset(name, data=vals)
        d.attrs["units"] = "g/omega^2"
        d.attrs["long_name"] = f"cell-centre {name}"
        d.make_scale(name)
    # root copies of the coordinates: xarray/h5netcdf look dimensions up by name in the
    # group and its parents (not in the sibling /grid), so each group opens with its coordinates
    for name, vals in (("x", grid.x), ("z", grid.z)):
        d = f.create_dataset(name, data=vals)
        d.attrs["units"] = "g/omega^2"
        d.make_scale(name)


def write_var(f: h5py.File, group: str, name: str, data: np.ndarray, *,
              stderr: np.ndarray | None = None, phase: np.ndarray | None = None,
              time: np.ndarray | None = None, attrs: dict | None = None) -> None:
    """Write one variable into `group`, attaching the grid (and phase/time) dimension scales."""
    if group not in GROUPS:
        raise ValueError(f"unknown field group {group!r}")
    g = f.require_group(group)
    data = np.asarray(data, dtype=np.float64)
    lead = None
    if group == "phase":
        if "phase" not in g:
            if phase is None:
                raise ValueError("first phase-resolved variable needs the phase coordinate")
            p = g.create_dataset("phase", data=np.asarray(phase, float))
            p.attrs["units"] = "rad"
            p.attrs["long_name"] = "bin centre of omega t mod 2 pi"
            p.make_scale("phase")
        lead = g["phase"]
    elif group == "snapshots":
        if "time" not in g:
            if time is None:
                raise ValueError("first snapshot variable needs the time coordinate")
            t = g.create_dataset("time", data=np.asarray(time, float))
            t.attrs["units"] = "1/omega"
            t.make_scale("time")
        lead = g["time"]
    for nm, arr in ((name, data), (f"{name}_stderr", stderr)):
        if arr is None:
            continue
        d = g.create_dataset(nm, data=np.asarray(arr, np.float64), compression="gzip", compression_opts=4)
        d.attrs["units"] = VAR_UNITS.get(name, "")
        for k, v in (attrs or {}).items():
            d.attrs[k] = v
        dims = [f["grid/z"], f["grid/x"]]
        if lead is not None:
            dims = [lead] + dims
        if d.ndim != len(dims):
            raise ValueError(f"{group}/{nm}: shape {d.shape} does not match the grid")
        for i, scale in enumerate(dims):
            d.dims[i].attach_scale(scale)


def xdmf_text(f: h5py.File, h5_name: str) -> str:
    """XDMF 3 text describing the cycle-mean and drift fields of an open field file named `h5_name`."""
    g = f["grid"]
    nx, nz, dx, dz = int(g.attrs["nx"]), int(g.attrs["nz"]), float(g.attrs["dx"]), float(g.attrs["dz"])
    grids = []
    for group in ("cycle_mean", "drift"):
        if group not in f:
            continue
        attrs = "".join(
            f'<Attribute Name="{n}" Center="Cell"><DataItem Dimensions="{nz} {nx}" NumberType="Float" '
            f'Precision="8" Format="HDF">{h5_name}:/{group}/{n}</DataItem></Attribute>'
            for n, d in f[group].items() if d.shape == (nz, nx))
        grids.append(
            f'<Grid Name="{group}" GridType="Uniform"><Topology TopologyType="2DCoRectMesh" '
            f'Dimensions="{nz + 1} {nx + 1}"/><Geometry GeometryType="ORIGIN_DXDY">'
            f'<DataItem Dimensions="2" Format="XML">0 0</DataItem>'
            f'<DataItem Dimensions="2" Format="XML">{dz} {dx}</DataItem></Geometry>{attrs}</Grid>')
    return '<?xml version="1.0" ?>\n<Xdmf Version="3.0"><Domain>' + "".join(grids) + "</Domain></Xdmf>\n"


def write_xdmf(h5_path: str | Path, xdmf_path: str | Path | None = None) -> Path:
    """An XDMF sidecar so ParaView opens the cycle-mean and drift fields directly (written atomically)."""
    h5_path = Path(h5_path)
    xdmf_path = Path(xdmf_path) if xdmf_path else h5_path.with_suffix(".xdmf")
    with h5py.File(h5_path, "r") as f:
        text = xdmf_text(f, h5_path.name)
    write_text_atomic(xdmf_path, text)
    return xdmf_path


@dataclass
class FieldSet:
    """Everything in a fields.h5 / solution.h5, read into memory (small: a few grids)."""
    path: Path
    grid: Grid
    attrs: dict
    groups: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def get(self, group: str, name: str) -> np.ndarray:
        try:
            return self.groups[group][name]
        except KeyError:
            raise InputError(f"{self.path}: no {group}/{name} in this field file") from None

    def has(self, group: str, name: str) -> bool:
        return name in self.groups.get(group, {})

    @property
    def case_hash(self) -> str:
        return str(self.attrs.get("case_hash", ""))


def read_fields(path: str | Path, what: str = "field file") -> FieldSet:
    """Read a fields.h5 or solution.h5, checking the shared layout; problems → InputError."""
    with open_artifact(path, what) as f:
        if "grid" not in f:
            raise InputError(f"{what} {path}: no /grid group, not a granconv field file")
        g = f["grid"]
        grid = Grid(float(g.attrs["width"]), float(g.attrs["height"]), int(g.attrs["nx"]), int(g.attrs["nz"]))
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        groups = {}
        for name in GROUPS:
            if name in f:
                groups[name] = {k: d[()] for k, d in f[name].items()}
        for group, names in REQUIRED.items():
            for n in names:
                if n not in groups.get(group, {}):
                    raise InputError(f"{what} {path}: missing {group}/{n}")
    return FieldSet(Path(path), grid, attrs, groups)


def velocity(rho: np.ndarray, j: np.ndarray, floor: float) -> np.ndarray:
    """v = j/ρ where ρ ≥ floor, NaN (masked) elsewhere; never divides by zero."""
    out = np.full(np.shape(j), np.nan)
    ok = rho >= floor
    np.divide(j, rho, out=out, where=ok)
    return out


def stream_function(jx: np.ndarray, jz: np.ndarray, grid: Grid) -> tuple[np.ndarray, float]:
    """Stream function ψ of a planar mass flux, with jx = ∂ψ/∂z, jz = −∂ψ/∂x and ψ = 0 on the walls.

    Solves ∇²ψ = ∂jx/∂z − ∂jz/∂x on the cell-centred grid with a sine transform
    (exact inverse of the 5-point Laplacian with ψ = 0 on the box faces), which
    keeps only the solenoidal part of j. Returns ψ and the relative divergence
    ‖∇·j‖ / ‖∇j‖ as a measure of how nearly j is divergence-free.
    A maximum of ψ is a counter-clockwise roll (x to the right, z up).
    """
    jx = np.nan_to_num(np.asarray(jx, float))
    jz = np.nan_to_num(np.asarray(jz, float))
    dx, dz = grid.dx, grid.dz
    djx_dz = np.gradient(jx, dz, axis=0)
    djz_dx = np.gradient(jz, dx, axis=1)
    rhs = djx_dz - djz_dx
    nz, nx = rhs.shape
    kx = np.arange(1, nx + 1)
    kz = np.arange(1, nz + 1)
    lam = (-(2 * np.sin(np.pi * kz / (2 * nz)) / dz) ** 2)[:, None] + \
          (-(2 * np.sin(np.pi * kx / (2 * nx)) / dx) ** 2)[None, :]
    import scipy.fft  # here, not at module level: 0.3 s of start-up for every stage that only reads fields

    psi = scipy.fft.idstn(scipy.fft.dstn(rhs, type=2) / lam, type=2)
    div = np.gradient(jx, dx, axis=1) + np.gradient(jz, dz, axis=0)
    scale = np.sqrt(np.mean(djx_dz**2 + djz_dx**2)) + 1e-300
    return psi, float(np.sqrt(np.mean(div**2)) / scale)


def vorticity(vx: np.ndarray, vz: np.ndarray, grid: Grid) -> np.ndarray:
    """Planar vorticity ∂vz/∂x − ∂vx/∂z (positive = counter-clockwise, x right, z up)."""
    return np.gradient(vz, grid.dx, axis=1) - np.gradient(vx, grid.dz, axis=0)
