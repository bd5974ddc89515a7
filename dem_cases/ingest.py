"""LIGGGHTS dumps → particles.h5 (H5MD 1.1), converted once to the paper's units, box frame.

Layout: see COMMON/docs/dem.md. Frames are the vibration dumps k = 0 … cycles·phases − 1
(step = start + k·dump_every), so frame k has phase 2π (k mod P)/P and cycle k // P exactly.
Lab-frame runs are shifted into the box frame with the plate position measured from the
mesh dumps (z − z_p) and the plate velocity A ω cos(ωt) (v_z − v_p).
"""
from __future__ import annotations

import getpass
import math
import os
import re
from pathlib import Path

import h5py
import numpy as np

from granconv.errors import InputError
from granconv.units import Units

from dem_cases.dumpread import iter_dump, read_local
from dem_cases.euler import write_euler
from dem_cases.params import RunPlan

H5MD_VERSION = (1, 1)
PARTICLE_GROUP = "all"
# HDF5 filter of the per-frame position/velocity datasets. None (no compression), by measurement
# (tests/coarse_grain/bench_cg.py, frames with LIGGGHTS' 6 significant digits): gzip-1+shuffle stores 0.905 of the
# raw size and lzf+shuffle 0.95, but reading a frame costs 6.9x more CPU with either (298 and 304 us
# against 43 us for 2018 grains); no filter also keeps the file readable by any HDF5 tool.
FRAME_COMPRESSION: dict = {}


def frame_steps(p: RunPlan) -> np.ndarray:
    return p.pre_steps + p.dump_every * np.arange(p.cycles * p.phases_per_cycle, dtype=np.int64)


def plate_positions(plate_dir: Path, steps: np.ndarray) -> np.ndarray:
    """Bottom-plate height (m) at each step, from the LIGGGHTS mesh/stl dumps of the bottom mesh."""
    out = np.empty(len(steps))
    for k, s in enumerate(steps):
        f = plate_dir / f"bottom_{int(s)}.stl"
        if not f.is_file():
            raise InputError(f"plate dump {f}: missing (LIGGGHTS run incomplete?)")
        zs = [float(ln.split()[3]) for ln in f.read_text().splitlines() if ln.strip().startswith("vertex")]
        out[k] = float(np.mean(zs))
    return out


def _select(steps: np.ndarray, want: np.ndarray, what: str) -> np.ndarray:
    idx = np.searchsorted(steps, want)
    ok = (idx < len(steps)) & (steps[np.minimum(idx, len(steps) - 1)] == want)
    if not ok.all():
        missing = want[~ok][:3].tolist()
        raise InputError(f"{what}: steps {missing} missing from the dump (run incomplete?)")
    return idx


def ingest(f, dem_dir: Path, p: RunPlan, units: Units, record_contacts: bool, dump_name: str,
           plate_dir: str, pair_name: str, wall_name: str, creator_version: str, euler_check: bool = False) -> int:
    """Stream the run's dumps into the open HDF5 file `f` (H5MD layout); returns the frame count.

    One dump frame in memory at a time, so multi-GB dumps of the big cases ingest in
    constant memory. Positions/velocities are converted once: metres → g/ω², m/s → g/ω,
    and for the lab frame shifted into the box frame.
    """
    want = frame_steps(p)
    F, N = len(want), p.n_grains
    index = {int(s): k for k, s in enumerate(want)}
    t_s = (want - p.pre_steps) * p.dt
    wt = p.omega * t_s
    L, V = units.length_m, units.velocity_m_s
    if p.frame == "lab":
        zp = plate_positions(dem_dir / plate_dir, want)
        vp = p.amplitude * p.omega * np.cos(wt)
    else:
        zp = np.zeros(F)
        vp = np.zeros(F)
    P = p.phases_per_cycle
    k = np.arange(F)
    edges = np.array([p.width, p.gap, p.height]) / L
    arr = {"step": want, "time": units.time(t_s), "phase": 2 * math.pi * (k % P) / P, "cycle": k // P,
           "plate_z": zp / L, "box_edges": edges}
    pos_ds, vel_ds = _write_layout(f, arr, N, creator_version, units)
    seen = np.zeros(F, dtype=bool)
    ids = rad = None
    dump = dem_dir / dump_name
    for step, lo, hi, cols, rows in iter_dump(dump):
        kf = index.get(int(step))
        if kf is None:
            continue
        if rows.shape[0] != N:
            raise InputError(f"dump {dump}: {rows.shape[0]} grains at step {step}, the case asks for {N}")
        c = {name: cols.index(name) for name in ("id", "x", "y", "z", "vx", "vy", "vz", "radius")}
        if ids is None:
            ids = rows[:, c["id"]].astype(np.int64)
            rad = rows[:, c["radius"]].copy()
        elif not np.array_equal(rows[:, c["id"]], ids):
            raise InputError(f"dump {dump}: grain ids change at step {step} (lost or inserted grains)")
        x = rows[:, [c["x"], c["y"], c["z"]]]
        v = rows[:, [c["vx"], c["vy"], c["vz"]]]
        x[:, 2] -= zp[kf]
        v[:, 2] -= vp[kf]
        if not (np.isfinite(x).all() and np.isfinite(v).all()):
            raise InputError(f"dump {dump}: non-finite positions or velocities at step {step}")
        pos_ds[kf] = x / L
        vel_ds[kf] = v / V
        seen[kf] = True
    if not seen.all():
        raise InputError(f"dump {dump}: steps {want[~seen][:3].tolist()} missing (run incomplete?)")
    g = f[f"particles/{PARTICLE_GROUP}"]
    g.create_dataset("id", data=ids)
    g.create_dataset("radius", data=rad / L).attrs["unit"] = f"{L:.17g} m"
    if record_contacts:
        parts = {"id": ids, "position": pos_ds, "box_edges": edges}
        _write_contacts(f, _contacts(dem_dir, p, units, want, parts, pair_name, wall_name), arr)
    if euler_check:
        write_euler(f, dem_dir, want, arr["time"], p, units)
    return F


def force_unit_n(units: Units, density: float) -> float:
    """One paper force unit in newtons: ρ_s (g/ω²)³ g, the weight of a solid cube one length unit wide."""
    return density * units.length_m**3 * units.g


def read_virial(dem_dir: Path, want: np.ndarray, unit_nm: float) -> np.ndarray:
    """LIGGGHTS' whole-box pair virial Σ r_ij f_ij (xx, zz, xz) at the frame steps, in paper units.

    From `fix ave/time` files dump.virial (and dump.virial.<step> of resumed runs; the later file
    wins for a step both hold). NaN for frames no file holds (e.g. a run from before this output).
    """
    out = np.full((len(want), 3), np.nan)
    index = {int(s): k for k, s in enumerate(want)}
    files = sorted(dem_dir.glob("dump.virial*"), key=lambda f: int(f.name.split(".")[-1]) if f.name.count(".") > 1 else -1)
    for fv in files:
        for line in fv.read_text().splitlines():
            a = line.split()
            if len(a) == 4 and not line.startswith("#") and int(a[0]) in index:
                out[index[int(a[0])]] = [float(v) / unit_nm for v in a[1:]]
    return out


def wall_contacts(columns: list[str], rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(wall id 0..5, grain id, force on the grain in N) of one frame's wall dump, either form:
    the mesh walls' `dump local` (mesh id, triangle id, grain id, fx fy fz), or the primitive walls'
    per-grain `dump custom` (id, then fx fy fz of each wall in wall-id order; a wall touching the
    grain is one whose force is not zero)."""
    if columns and columns[0] == "id":
        n_walls = (len(columns) - 1) // 3
        per_wall = rows[:, 1:].reshape(len(rows), n_walls, 3)
        touch = np.any(per_wall != 0.0, axis=2)                   # (grains, walls)
        wall, k = np.nonzero(touch.T)                             # wall-major: all bottom contacts first
        return wall.astype(np.int64), rows[k, 0].astype(np.int64), per_wall[k, wall]
    return rows[:, 0].astype(np.int64), rows[:, 2].astype(np.int64), rows[:, 3:6]


def _contacts(dem_dir, p, units, want, parts, pair_name, wall_name) -> dict:
    """Per-frame contact lists; forces on grain i in paper force units, branch vectors in paper lengths."""
    fu = force_unit_n(units, p.density)
    L = units.length_m
    pr = read_local(dem_dir / pair_name)
    wl = read_local(dem_dir / wall_name)
    pidx = _select(pr.steps, want, f"pair dump {dem_dir / pair_name}")
    widx = _select(wl.steps, want, f"wall dump {dem_dir / wall_name}")
    row_of = {int(i): r for r, i in enumerate(parts["id"])}
    pair_rows, wall_rows, poff, woff = [], [], [0], [0]
    for f in range(len(want)):
        a = pr.data[pr.offsets[pidx[f]]:pr.offsets[pidx[f] + 1]]
        # columns: x1 y1 z1 x2 y2 z2 id1 id2 fx fy fz (force on grain 1)
        i, j = a[:, 6].astype(np.int64), a[:, 7].astype(np.int64)
        key = np.minimum(i, j) * (1 << 32) + np.maximum(i, j)
        _, first = np.unique(key, return_index=True)   # newton off under MPI can list a pair twice
        a, i, j = a[np.sort(first)], i[np.sort(first)], j[np.sort(first)]
        branch = (a[:, 0:3] - a[:, 3:6]) / L
        pair_rows.append((i, j, a[:, 8:11] / fu, branch))
        poff.append(poff[-1] + len(i))
        mesh, gid, force = wall_contacts(wl.columns, wl.data[wl.offsets[widx[f]]:wl.offsets[widx[f] + 1]])
        r = np.array([row_of[int(g)] for g in gid], dtype=np.int64)
        x = parts["position"][f][r] if len(r) else np.zeros((0, 3))
        W, Y, H = parts["box_edges"]
        br = np.zeros((len(r), 3))
        for m_id, (ax, wall_pos) in enumerate(((2, 0.0), (2, H), (0, 0.0), (0, W), (1, 0.0), (1, Y))):
            sel = mesh == m_id
            br[sel, ax] = wall_pos - x[sel, ax]
        wall_rows.append((gid, mesh, force / fu, br))
        woff.append(woff[-1] + len(gid))

    def cat(rows, k, shape):
        return np.concatenate([r[k] for r in rows]) if rows else np.zeros(shape)

    return {
        "force_unit_N": fu, "virial": read_virial(dem_dir, want, fu * L),
        "pair": {"offsets": np.array(poff), "i": cat(pair_rows, 0, (0,)), "j": cat(pair_rows, 1, (0,)),
                 "force": cat(pair_rows, 2, (0, 3)), "branch": cat(pair_rows, 3, (0, 3))},
        "wall": {"offsets": np.array(woff), "i": cat(wall_rows, 0, (0,)), "wall": cat(wall_rows, 1, (0,)),
                 "force": cat(wall_rows, 2, (0, 3)), "branch": cat(wall_rows, 3, (0, 3))},
    }


WALL_NAMES = ["bottom", "lid", "left", "right", "front", "back"]


def h5md_author() -> str:
    """Who ran it (H5MD /h5md/author/name): $GRANCONV_AUTHOR (`granconv dem --author`), else the login name."""
    name = os.environ.get("GRANCONV_AUTHOR", "").strip()
    if not name:
        try:
            name = getpass.getuser()
        except (KeyError, OSError):
            name = "unknown"
    return name


def fixed_string(obj, key: str, value: str) -> None:
    """A fixed-length UTF-8 string attribute, as H5MD asks for its /h5md strings."""
    raw = value.encode()
    obj.attrs.create(key, np.array(raw, dtype=h5py.string_dtype("utf-8", max(len(raw), 1))))


def _write_h5md_header(f, creator_version: str) -> None:
    h = f.create_group("h5md")
    h.attrs["version"] = np.array(H5MD_VERSION, dtype=np.int32)
    fixed_string(h.create_group("author"), "name", h5md_author())
    c = h.create_group("creator")
    fixed_string(c, "name", "granconv dem_cases")
    fixed_string(c, "version", creator_version)
    u = h.create_group("modules/units")
    u.attrs["version"] = np.array([1, 0], dtype=np.int32)
    fixed_string(u, "system", "SI")


def _series(g, name: str, clock: dict, value=None, **create) -> "h5py.Dataset":
    """An H5MD time-dependent element: step and time hard-linked to the position's, then value."""
    s = g.create_group(name)
    s["step"], s["time"] = clock["step"], clock["time"]
    return s.create_dataset("value", data=value, **create) if value is not None else s.create_dataset("value", **create)


def _write_layout(f, arr: dict, N: int, creator_version: str, units: Units):
    """H5MD 1.1 groups and the time series; returns the (F, N, 3) position and velocity datasets.

    Values are in the paper's units. `unit` attributes (H5MD units module, scaled SI, e.g.
    "0.000397 m" for g/ω²) go on every element except position, velocity, their time and the box
    edges: MDAnalysis 2.11 refuses any unit name outside its fixed table there, even with
    convert_units=False, so those carry the conversion in the root attributes (`unit_length_m`, …)
    and in `paper_unit_si` (the same scaled-SI string under a name MDAnalysis does not read)."""
    _write_h5md_header(f, creator_version)
    L, T = units.length_m, units.time_s
    g = f.create_group(f"particles/{PARTICLE_GROUP}")
    F = len(arr["step"])
    pos = g.create_group("position")
    clock = {"step": pos.create_dataset("step", data=arr["step"]), "time": pos.create_dataset("time", data=arr["time"])}
    out = [pos.create_dataset("value", shape=(F, N, 3), dtype="f8", chunks=(1, N, 3), **FRAME_COMPRESSION)]
    out.append(_series(g, "velocity", clock, shape=(F, N, 3), dtype="f8", chunks=(1, N, 3), **FRAME_COMPRESSION))
    for d, si in ((out[0], f"{L:.17g} m"), (out[1], f"{L / T:.17g} m s-1"), (clock["time"], f"{T:.17g} s")):
        d.attrs["paper_unit_si"] = si
    box = g.create_group("box")
    box.attrs["dimension"] = np.int32(3)
    box.attrs["boundary"] = np.array([b"none", b"none", b"none"])  # fixed-length strings
    # edges as a time series (F, 3), every row [W, gap, H]: MDAnalysis reads box/edges/value per frame
    _series(box, "edges", clock, np.tile(arr["box_edges"], (F, 1)))
    for name, unit in (("phase", "rad"), ("cycle", None), ("plate_z", f"{L:.17g} m")):
        v = _series(f.require_group("observables"), name, clock, arr[name])
        if unit:
            v.attrs["unit"] = unit
    return out


def _write_contacts(f, ct: dict, arr: dict) -> None:
    cg = f.create_group("contacts")
    cg.attrs["force_unit_N"] = ct["force_unit_N"]
    cg.attrs["layout"] = ("per frame k rows offsets[k]:offsets[k+1]; pair: force on grain i by grain j, "
                          "branch = x_i - x_j; wall: force on grain i by wall, branch = contact point - x_i; "
                          "paper units (force in rho_s (g/omega^2)^3 g)")
    cg.attrs["wall_names"] = np.array([w.encode() for w in WALL_NAMES])
    cg.create_dataset("step", data=arr["step"])
    cg.create_dataset("time", data=arr["time"])
    v = cg.create_dataset("liggghts_pair_virial", data=ct["virial"])
    v.attrs["columns"] = "xx zz xz"
    v.attrs["definition"] = ("LIGGGHTS compute pressure (virial) x domain volume: sum over grain pairs of r_ij f_ij "
                             "(paper force x length units); NaN where not recorded; the check of /contacts/pair")
    for kind in ("pair", "wall"):
        sg = cg.create_group(kind)
        for k, v in ct[kind].items():
            sg.create_dataset(k, data=v, compression="gzip" if v.size > 1000 else None)
