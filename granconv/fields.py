"""The field layout shared by coarse-graining (`fields.h5`) and the solvers (`solution.h5`).

Both write the same groups, variable names, shapes and attributes, so `compare`
treats DEM and continuum fields alike. Arrays are indexed [z, x] (rows up the box,
columns across), phase-resolved ones [phase, z, x]; values in the paper's units, with
density = solid volume fraction of the slab. See docs/formats.md.

The files are netCDF4 (CF-1.10), written with h5py in the layout of xarray's h5netcdf backend:
one group per average, each with its own coordinates, so `netCDF4.Dataset`, `xr.open_dataset(group=...)`
and `xr.open_datatree` open them without glue. `units` is the paper unit as scaled SI
(cf_units parses it, e.g. "0.000397 m"), `paper_units` the paper's name for it.

    /grid/x (nx), /grid/z (nz)         cell centres; group attrs width height nx nz dx dz
    /cycle_mean/<var>, <var>_stderr    mean over whole cycles   [z, x]
    /phase/phase (np), /phase/<var>    phase bins of ωt mod 2π  [phase, z, x]
    /drift/<var>                       stroboscopic (one-cycle) drift  [z, x]
    /snapshots/time, /snapshots/<var>  instantaneous fields (solvers)   [time, z, x]

Variables: rho, jx, jz (mass flux ρv), vx, vz (masked NaN where rho < floor),
and where available T_g, p_kin, psi (stream function of the mean mass flux),
vorticity.
"""
from __future__ import annotations

import functools
import json
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from granconv.artifacts import open_artifact, write_text_atomic
from granconv.errors import InputError
from granconv.schema import MAX_CELLS

GROUPS = ("cycle_mean", "phase", "phase_sample", "drift", "snapshots")
REQUIRED = {"cycle_mean": ("rho", "jx", "jz")}
CONVENTIONS = "CF-1.10"
PHASE_CONVENTION = ("coordinate = bin centre of omega t mod 2 pi; bin k covers phase_bounds[k] "
                    "= [centre - pi/N, centre + pi/N); fields.h5: one frame per bin per cycle sampled "
                    "at the centre 2 pi k/N; solution: /phase the time mean over the bin, /phase_sample the "
                    "state at the centre 2 pi k/N (sampled as fields.h5 is)")
# the paper unit of each kind of quantity, and its SI dimension as powers of (m, s)
KINDS = {
    "fraction": ("solid volume fraction", 0, 0), "count": ("1", 0, 0), "angle": ("rad", 0, 0),
    "length": ("g/omega^2", 1, 0), "time": ("1/omega", 0, 1), "velocity": ("g/omega", 1, -1),
    "flux": ("solid fraction * g/omega", 1, -1), "temperature": ("(g/omega)^2", 2, -2),
    "stress": ("solid fraction * (g/omega)^2 (stress / material density)", 2, -2),
    "stream": ("solid fraction * (g/omega) * g/omega^2", 2, -1), "rate": ("omega", 0, -1),
}
VARS = {  # name → (kind, long_name)
    "rho": ("fraction", "solid volume fraction"),
    "jx": ("flux", "mass flux rho v_x"), "jz": ("flux", "mass flux rho v_z"),
    "vx": ("velocity", "velocity x (mass weighted)"), "vz": ("velocity", "velocity z (mass weighted)"),
    "T_g": ("temperature", "granular temperature"), "p_kin": ("stress", "kinetic pressure"),
    "p_c": ("stress", "contact pressure"), "p": ("stress", "total pressure tr(sigma)/2"),
    "psi": ("stream", "stream function of the mean mass flux (maximum = counter-clockwise roll)"),
    "vorticity": ("rate", "vorticity dvz/dx - dvx/dz"), "count": ("count", "frames per phase bin"),
    "phase": ("angle", "phase of the drive, omega t mod 2 pi (bin centre)"),
    "time": ("time", "omega t since the vibration started"),
    "x": ("length", "cell-centre x (across the box)"), "z": ("length", "cell-centre z (up the box)"),
}
PREFIXES = {"sigma_kin_": "kinetic stress ", "sigma_c_": "contact stress ", "momentum_flux_": "momentum flux ",
            "sigma_": "total stress "}
SUFFIXES = {"_stderr_seeds": "seed-to-seed standard error of ", "_stderr_cycles": "pooled cycle standard error of ",
            "_stderr": "standard error of "}
VAR_UNITS = {n: KINDS[k][0] for n, (k, _) in VARS.items()}  # paper units by name (older readers)
_INTERNAL = ("DIMENSION_LIST", "REFERENCE_LIST", "CLASS", "NAME", "_Netcdf4Dimid", "_Netcdf4Coordinates",
             "_FillValue", "_nc3_strict", "units", "paper_units", "ancillary_variables", "coordinates")
@dataclass(frozen=True)
class Grid:
    """Uniform cell-centred grid on 0 ≤ x ≤ width, 0 ≤ z ≤ height (paper units)."""
    width: float
    height: float
    nx: int
    nz: int

    def __post_init__(self):  # every grid, however made (case, flag, file), within the same limits
        for k in ("nx", "nz"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= MAX_CELLS:
                raise InputError(f"grid {k} = {v!r} is invalid; allowed: an integer in [1, {MAX_CELLS}]")
        for k in ("width", "height"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
                raise InputError(f"grid {k} = {v!r} is invalid; allowed: a finite number > 0")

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


def split_name(name: str) -> tuple[str, str]:
    """(variable, error suffix) of a dataset name: `rho_stderr` → ("rho", "_stderr")."""
    for suffix in SUFFIXES:
        if name.endswith(suffix):
            return name[: -len(suffix)], suffix
    return name, ""


def kind_of(name: str) -> str | None:
    """The kind of quantity (a key of KINDS) a field variable is, None when unknown."""
    base = split_name(name)[0]
    if base in VARS:
        return VARS[base][0]
    return "stress" if base.startswith(tuple(PREFIXES)) else None


def long_name_of(name: str) -> str:
    base, suffix = split_name(name)
    if base in VARS:
        text = VARS[base][1]
    else:
        pre = next((p for p in PREFIXES if base.startswith(p)), None)
        text = PREFIXES[pre] + base[len(pre):] if pre else base.replace("_", " ")
    return SUFFIXES.get(suffix, "") + text


@dataclass(frozen=True)
class SIScale:
    """The paper units in SI (metres and seconds per paper length and time unit)."""
    length_m: float
    time_s: float

    def units(self, kind: str) -> str:
        """The paper unit of `kind` as a scaled SI unit string cf_units parses: "0.0624 m s-1"."""
        paper, a, b = KINDS[kind]
        if a == b == 0:
            return "rad" if kind == "angle" else "1"
        powers = [f"{u}{'' if p == 1 else p}" for u, p in (("m", a), ("s", b)) if p]
        return f"{self.length_m ** a * self.time_s ** b:.17g} " + " ".join(powers)


def si_scale(f: h5py.File) -> SIScale | None:
    """The file's recorded paper-unit conversion (Units.attrs, else its case's frequency); None if none."""
    a = f.attrs
    if "unit_length_m" in a and "unit_time_s" in a:
        return SIScale(float(a["unit_length_m"]), float(a["unit_time_s"]))
    try:
        freq = float(json.loads(a["case_json"])["drive"]["frequency_hz"])
    except (KeyError, TypeError, ValueError):
        return None
    from granconv.units import Units

    u = Units(freq)
    return SIScale(u.length_m, u.time_s)


def var_attrs(name: str, scale: SIScale | None, given: dict | None = None) -> dict:
    """CF attributes of a variable: long_name, units (scaled SI), paper_units; the caller's extras kept."""
    given = dict(given or {})
    kind = kind_of(name)
    out = {"long_name": long_name_of(name)}
    if kind:
        out["paper_units"] = KINDS[kind][0]
        if scale is not None or KINDS[kind][1:] == (0, 0):
            out["units"] = (scale or SIScale(1.0, 1.0)).units(kind)
    elif given.get("paper_units") or given.get("units"):
        out["paper_units"] = str(given.get("paper_units") or given["units"])
    out.update({k: v for k, v in given.items() if k not in _INTERNAL})
    return out


NOT_A_VARIABLE = b"This is a netCDF dimension but not a netCDF variable."
# HDF5 filters of the data variables: none. gzip (level 4 or 1 alike) took 0.6 s of a 1.1 s CPU `granconv cg`
# run of 6 cycles x 16 phases (2018 grains) for 11 % of the file (14.7 against 16.6 MB); lzf is not netCDF-C's.
FIELD_FILTERS: dict = {}


class _DimIds:
    """The next netCDF dimension id of an open file (one past the largest _Netcdf4Dimid), kept per file."""
    _next: dict = {}

    @classmethod
    def take(cls, f: h5py.File) -> int:
        hit = cls._next.get(id(f))
        if hit is None or hit[0]() is not f or not f.id.valid:
            ids = [-1]
            f.visititems(lambda _, o: ids.append(int(o.attrs.get("_Netcdf4Dimid", -1)))
                         if isinstance(o, h5py.Dataset) else None)
            hit = (weakref.ref(f), max(ids) + 1)
        cls._next[id(f)] = (hit[0], hit[1] + 1)
        return hit[1]


def _coords(f: h5py.File, group: str, dims: tuple, lead: dict, scale: SIScale | None) -> dict:
    """The coordinate variables `dims` need that `group` lacks (x, z from /grid; phase, time given)."""
    have = set(f[group].keys()) if group in f else set()
    out = {}
    for d in dims:
        if d in have or d in out:
            continue
        if d in lead and lead[d] is not None:
            vals = np.asarray(lead[d], float)
        elif d in ("x", "z"):
            g = f["grid"].attrs
            n, step = int(g["n" + d]), float(g["d" + d])
            vals = (np.arange(n) + 0.5) * step
        elif d in ("phase", "time"):
            raise ValueError(f"first {group} variable needs the {d} coordinate")
        else:
            continue
        attrs = var_attrs(d, scale)
        attrs.update({"x": {"axis": "X"}, "z": {"axis": "Z", "positive": "up"}}.get(d, {}))
        if d == "phase":
            attrs.update(bounds="phase_bounds", convention=PHASE_CONVENTION)
            half = np.pi / len(vals)
            out["phase_bounds"] = (("phase", "nv"), np.stack([vals - half, vals + half], axis=1),
                                   {"long_name": "bounds of the phase bins"})  # CF: the parent's units
        out[d] = ((d,), vals, attrs)
    return out


def _put(f: h5py.File, group: str, variables: dict, lead: dict | None = None, encoding: dict | None = None,
         dims: tuple = ()) -> None:
    """Write {name: (dims, data, attrs)} into `group` in the netCDF4 layout, with h5py alone.

    The file is the one xarray's h5netcdf store wrote (tests/granconv/test_fields_cf.py compares them):
    dimension ids in order of first use across the file, a dimension without a coordinate variable a
    phony scale, coordinate and bounds variables without a fill value, other float variables with
    _FillValue NaN; data variables with FIELD_FILTERS (unless `encoding` says otherwise)."""
    scale = si_scale(f)
    dims = tuple(dict.fromkeys((*dims, *(d for v in variables.values() for d in v[0]))))
    coords = _coords(f, group, dims, lead or {}, scale)
    bounds = {k: coords.pop(k) for k in [k for k in coords if k.endswith("_bounds")]}
    items = [(k, tuple(v[0]), np.asarray(v[1]), dict(v[2] or {}), k in variables)
             for k, v in {**variables, **bounds, **coords}.items()]
    g = f[group] if group in f else f.create_group(group)
    scales = _dimensions(f, g, items, coords)
    enc = {**FIELD_FILTERS, **_h5_encoding(encoding or {})}
    for name, vdims, data, attrs, plain in items:
        fill = data.dtype.type(np.nan) if plain and np.issubdtype(data.dtype, np.floating) else None
        fill = attrs.pop("_FillValue", fill)
        if name in g:
            ds = g[name]
            ds[...] = data
        else:
            ds = g.create_dataset(name, data=data, fillvalue=fill, **(enc if plain and data.shape else {}))
            for n, d in enumerate(vdims):
                ds.dims[n].attach_scale(scales[d][0])
            ids = np.array([scales[d][1] for d in vdims], "int32")
            if ids.size:  # a data variable carries its dimension ids; _Netcdf4Dimid is the scales' own
                ds.attrs["_Netcdf4Coordinates"] = ids
            if fill is not None:
                ds.attrs["_FillValue"] = np.array([fill], data.dtype)
        for k, v in attrs.items():
            ds.attrs[k] = v


def _dimensions(f: h5py.File, g: h5py.Group, items: list, coords: dict) -> dict:
    """{dimension: (scale dataset, netCDF id)} for the dimensions `items` use; new ones made here:
    the coordinate variable itself as its scale, else a phony float32 scale (as netCDF-C writes it)."""
    sizes: dict = {}
    for _, vdims, data, _, _ in items:
        if data.ndim != len(vdims):
            raise ValueError(f"{g.name}: data of shape {data.shape} does not match dimensions {vdims}")
        sizes.update(zip(vdims, data.shape))
    out = {}
    for d, n in sizes.items():
        if d in g:
            ds = g[d]
            if ds.shape[0] != n:
                raise ValueError(f"Unable to update size for existing dimension {d!r} ({n} != {ds.shape[0]})")
            out[d] = (ds, int(ds.attrs["_Netcdf4Dimid"]))
            continue
        dimid = _DimIds.take(f)
        if d in coords:
            ds = g.create_dataset(d, data=np.asarray(coords[d][1]))
            ds.attrs["_Netcdf4Dimid"] = np.int32(dimid)
            ds.make_scale(d)
            ds.attrs["_Netcdf4Coordinates"] = np.array([dimid], "int32")
        else:
            ds = g.create_dataset(d, shape=(n,), dtype=">f4")
            ds.attrs["_Netcdf4Dimid"] = np.int32(dimid)
            ds.make_scale(NOT_A_VARIABLE + b"%10d" % n)
        out[d] = (ds, dimid)
    return out


def _h5_encoding(encoding: dict) -> dict:
    """netCDF4-python style encoding (zlib, complevel, chunksizes) → h5py's keywords."""
    e = dict(encoding)
    if e.pop("zlib", False):
        e.setdefault("compression", "gzip")
    level = e.pop("complevel", 0)
    if level:
        e["compression_opts"] = level
    if "chunksizes" in e:
        e["chunks"] = e.pop("chunksizes")
    return e


def write_grid(f: h5py.File, grid: Grid) -> None:
    """/grid (the cell centres x, z and the grid's attributes) and the file's CF conventions."""
    f.attrs["Conventions"] = CONVENTIONS
    _put(f, "grid", {}, {"x": grid.x, "z": grid.z}, dims=("z", "x"))
    for k, v in grid.attrs().items():
        f["grid"].attrs[k] = v


def write_var(f: h5py.File, group: str, name: str, data: np.ndarray, *,
              stderr: np.ndarray | None = None, phase: np.ndarray | None = None,
              time: np.ndarray | None = None, attrs: dict | None = None) -> None:
    """Write one variable (and its standard error, linked as ancillary variable) into `group`."""
    if group not in GROUPS:
        raise ValueError(f"unknown field group {group!r}")
    lead = {"phase": ("phase",), "phase_sample": ("phase",), "snapshots": ("time",)}.get(group, ())
    dims = lead + ("z", "x")
    data = np.asarray(data, dtype=np.float64)
    grid = f["grid"].attrs
    if data.shape[-2:] != (int(grid["nz"]), int(grid["nx"])) or data.ndim != len(dims):
        raise ValueError(f"{group}/{name}: shape {data.shape} does not match the grid {dims}")
    scale = si_scale(f)
    a = var_attrs(name, scale, attrs)
    variables = {name: (dims, data, a)}
    if stderr is not None:
        a["ancillary_variables"] = f"{name}_stderr"
        own = {k: v for k, v in (attrs or {}).items() if k != "long_name"}
        variables[f"{name}_stderr"] = (dims, np.asarray(stderr, np.float64), var_attrs(f"{name}_stderr", scale, own))
    _put(f, group, variables, {"phase": phase, "time": time})


def write_array(f: h5py.File, group: str, name: str, data: np.ndarray, dims: tuple[str, ...], *,
                attrs: dict | None = None, encoding: dict | None = None, coords: dict | None = None) -> None:
    """A variable that is not a field on the grid (per-bin counts, block means, per-period series),
    with named dimensions; x, z come from /grid, a new phase or time coordinate from `coords`."""
    data = np.asarray(data)
    if data.ndim != len(dims):
        raise ValueError(f"{group}/{name}: shape {data.shape} does not match dimensions {dims}")
    _put(f, group, {name: (tuple(dims), data, var_attrs(name, si_scale(f), attrs))}, coords, encoding)


def dim_names(d: h5py.Dataset) -> tuple[str, ...]:
    """The netCDF dimension names of an HDF5 dataset (its attached dimension scales)."""
    out = []
    for i, dim in enumerate(d.dims):
        name = dim[0].name.rsplit("/", 1)[-1] if len(dim) else f"dim_{i}"
        out.append(name)
    return tuple(out)


def _field_names(group: h5py.Group, shape: tuple) -> list[str]:
    return [n for n, d in group.items() if isinstance(d, h5py.Dataset) and d.shape == shape
            and "CLASS" not in d.attrs and not n.endswith("_bounds")]


def _xdmf_grid(name: str, h5_name: str, path: str, names: list[str], nz: int, nx: int, dx: float, dz: float,
               time: tuple[int, int, float] | None = None) -> str:
    """One uniform XDMF grid in the x–z plane (one cell thick in y), cell data, velocity as a vector.

    `time` = (bin k, number of bins, phase): a hyperslab [k] of the (phase, z, x) arrays."""
    def item(var):
        src = f'<DataItem Dimensions="{"%d " % time[1] if time else ""}{nz} {nx}" NumberType="Float" ' \
              f'Precision="8" Format="HDF">{h5_name}:/{path}/{var}</DataItem>'
        if not time:
            return src.replace(f'Dimensions="{nz} {nx}"', f'Dimensions="{nz} 1 {nx}"', 1)
        return (f'<DataItem ItemType="HyperSlab" Dimensions="{nz} 1 {nx}" Type="HyperSlab">'
                f'<DataItem Dimensions="3 3" Format="XML">{time[0]} 0 0 1 1 1 1 {nz} {nx}</DataItem>{src}</DataItem>')
    attrs = "".join(f'<Attribute Name="{n}" Center="Cell" AttributeType="Scalar">{item(n)}</Attribute>'
                    for n in names)
    if "vx" in names and "vz" in names:  # (vx, 0, vz); the parser wants the zero written as ($0 - $0)
        attrs += (f'<Attribute Name="velocity" Center="Cell" AttributeType="Vector"><DataItem ItemType="Function" '
                  f'Function="JOIN($0 , ($0 - $0) , $1)" Dimensions="{nz} 1 {nx} 3">{item("vx")}{item("vz")}'
                  f'</DataItem></Attribute>')
    stamp = f'<Time Value="{time[2]!r}"/>' if time else ""
    return (f'<Grid Name="{name}" GridType="Uniform">{stamp}<Topology TopologyType="3DCoRectMesh" '
            f'Dimensions="{nz + 1} 2 {nx + 1}"/><Geometry GeometryType="ORIGIN_DXDYDZ">'
            f'<DataItem Dimensions="3" Format="XML">0 0 0</DataItem>'
            f'<DataItem Dimensions="3" Format="XML">{dz!r} {dx!r} {dx!r}</DataItem></Geometry>{attrs}</Grid>')


def xdmf_text(f: h5py.File, h5_name: str) -> str:
    """XDMF text for an open field file named `h5_name`: the cycle-mean and drift fields as grids in
    the x–z plane (x = VTK x, z = VTK z, one cell thick in y) and the phase bins as a time series
    (time = the bin's phase in rad)."""
    g = f["grid"].attrs
    nx, nz, dx, dz = int(g["nx"]), int(g["nz"]), float(g["dx"]), float(g["dz"])
    grids = [_xdmf_grid(group, h5_name, group, _field_names(f[group], (nz, nx)), nz, nx, dx, dz)
             for group in ("cycle_mean", "drift") if group in f]
    if "phase" in f and "phase" in f["phase"]:
        ph = np.asarray(f["phase/phase"][()], float)
        names = _field_names(f["phase"], (len(ph), nz, nx))
        steps = "".join(_xdmf_grid(f"phase_{k}", h5_name, "phase", names, nz, nx, dx, dz, (k, len(ph), float(p)))
                        for k, p in enumerate(ph))
        grids.append(f'<Grid Name="phase" GridType="Collection" CollectionType="Temporal">{steps}</Grid>')
    return '<?xml version="1.0" ?>\n<Xdmf Version="3.0"><Domain>' + "".join(grids) + "</Domain></Xdmf>\n"


def write_xdmf(h5_path: str | Path, xdmf_path: str | Path | None = None) -> Path:
    """An XDMF sidecar so ParaView opens the fields directly (written atomically)."""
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


def _is_field_entry(name: str, d) -> bool:
    """A variable of a field group for readers: not the x/z coordinates, bounds or bare dimensions."""
    if not isinstance(d, h5py.Dataset) or name.endswith("_bounds"):
        return False
    return name in ("phase", "time") or "CLASS" not in d.attrs


def read_fields(path: str | Path, what: str = "field file") -> FieldSet:
    """Read a fields.h5 or solution.h5, checking the shared layout; problems → InputError."""
    with open_artifact(path, what) as f:
        if "grid" not in f:
            raise InputError(f"{what} {path}: no /grid group, not a granconv field file")
        grid = _read_grid(f["grid"], f"{what} {path}")
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        groups = {}
        for name in GROUPS:
            if name in f:
                groups[name] = {k: d[()] for k, d in f[name].items() if _is_field_entry(k, d)}
    _check_required(groups, grid, f"{what} {path}")
    return FieldSet(Path(path), grid, attrs, groups)


def _read_grid(g, where: str) -> Grid:
    """/grid's attributes, each present and of its kind, as a Grid; else one InputError line."""
    vals = {}
    for k, kind in (("width", float), ("height", float), ("nx", int), ("nz", int)):
        if k not in g.attrs:
            raise InputError(f"{where}: /grid has no attribute {k!r}; allowed: a granconv field file (grid "
                             "width, height, nx, nz)")
        v = np.asarray(g.attrs[k])
        if v.shape != () or not (np.issubdtype(v.dtype, np.integer) or (kind is float and np.issubdtype(v.dtype, np.floating))):
            raise InputError(f"{where}: /grid attribute {k} = {g.attrs[k]!r} is invalid; allowed: one "
                             f"{'integer' if kind is int else 'number'}")
        vals[k] = kind(v)
    try:
        return Grid(**vals)
    except InputError as e:
        raise InputError(f"{where}: {e}") from None


def _check_required(groups: dict, grid: Grid, where: str) -> None:
    """The required variables are there, on the grid, and hold some finite values (an all-NaN
    field is no measurement: comparing with it would only produce NaN errors and warnings)."""
    for group, names in REQUIRED.items():
        for n in names:
            if n not in groups.get(group, {}):
                raise InputError(f"{where}: missing {group}/{n}")
            a = np.asarray(groups[group][n])
            if a.shape != (grid.nz, grid.nx):
                raise InputError(f"{where}: {group}/{n} has shape {a.shape}; allowed: the grid's ({grid.nz}, {grid.nx})")
            if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).any():
                raise InputError(f"{where}: {group}/{n} holds no finite value (all NaN or inf); allowed: a field "
                                 "with finite values")


def velocity(rho: np.ndarray, j: np.ndarray, floor: float) -> np.ndarray:
    """v = j/ρ where ρ ≥ floor, NaN (masked) elsewhere; never divides by zero."""
    out = np.full(np.shape(j), np.nan)
    ok = rho >= floor
    np.divide(j, rho, out=out, where=ok)
    return out


@functools.lru_cache(maxsize=8)
def _sine_basis(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The DST-II matrix S[k, m] = sin(π(k+1)(2m+1)/2n) and its inverse Sᵀ·diag(2/n, ..., 2/n, 1/n), read-only.

    Dense products stand in for scipy.fft's dstn/idstn (round-off agreement, tested): no scipy import
    (0.16 s) for every solve, at O(n³) that stays below a few ms for the grids in use (n ≤ 512). Cached per
    n: the roll finder's noise draws call `stream_function` again and again on one grid, and building the
    two bases was 38 % of a call at 169 × 254."""
    k, m = np.arange(n)[:, None], np.arange(n)[None, :]
    S = np.sin(np.pi * (k + 1) * (2 * m + 1) / (2 * n))
    d = np.full(n, 2.0 / n)
    d[-1] = 1.0 / n
    inv = S.T * d[None, :]
    S.setflags(write=False)
    inv.setflags(write=False)
    return S, inv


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
    (sz, iz), (sx, ix) = _sine_basis(nz), _sine_basis(nx)
    psi = iz @ ((sz @ rhs @ sx.T) / lam) @ ix.T
    div = np.gradient(jx, dx, axis=1) + np.gradient(jz, dz, axis=0)
    scale = np.sqrt(np.mean(djx_dz**2 + djz_dx**2)) + 1e-300
    return psi, float(np.sqrt(np.mean(div**2)) / scale)


def vorticity(vx: np.ndarray, vz: np.ndarray, grid: Grid) -> np.ndarray:
    """Planar vorticity ∂vz/∂x − ∂vx/∂z (positive = counter-clockwise, x right, z up)."""
    return np.gradient(vz, grid.dx, axis=1) - np.gradient(vx, grid.dz, axis=0)
