"""Are two run directories the same result? Every artifact compared bit for bit, with the few
timestamps, wall times and run records that differ between any two runs listed here, and why.

HDF5 files by content (every group and dataset: dtype, shape, bytes; every attribute of every
object), JSON by value, everything else (CSV, TOML, XDMF, HTML, PNG, text) byte for byte.
Nothing else is ignored: a key or attribute not named below that differs is a difference.
"""
from __future__ import annotations

import fnmatch
import json
import re
from pathlib import Path

# run records, not results: logs of every attempt (a killed run's attempts are in them by design,
# appended, never rewritten), the sweep's live markers, lock and Dask scratch space, the DEM's
# restart/dump scratch directory (kept for a resume; its logs hold wall times)
IGNORED_PATHS = ("logs/", ".sweep/", ".sweep.lock", ".dask-scratch/", "dem/")
# HDF5 attributes (any object) and JSON keys (any depth) that are wall-clock readings
IGNORED_H5_ATTRS = {
    "dem_wall_time_s",   # particles.h5: wall time of LIGGGHTS
}
# keys inside the JSON-valued HDF5 attributes (`*_json`, compared by value): solution_X.h5 stats_json
IGNORED_H5_JSON_KEYS = {"wall_s", "cell_updates_per_s"}  # the solver's wall time, and updates per wall second
IGNORED_JSON_KEYS = {  # by file name (fnmatch pattern), at any depth
    # wall and CPU time of each fit method, in fit_X.json and in the fit records compare.json copies
    "*.json": {"wall_time_s", "cpu_time_s"},
    "sweep_state.json": {
        "seconds",                # a task's wall time
        "started", "updated",     # wall clock of the sweep's start and of its last write
        "pid",                    # the sweep's process id
        "engine",                 # the cluster's description: its dashboard's port is any free one
        "estimated_dem_bytes",    # disk the DEM still needs when the sweep starts: 0 after the DEM is done
    },
}
# any JSON: a task a rerun found done is "up-to-date" instead of "done" — the same result
SAME_STATUS = {"up-to-date": "done"}
# index.html: the generation time in the subtitle, and the cells marked as clock readings (a fit's
# wall time: class "clock"); nothing else in the page
HTML_CLOCK = re.compile(rb'generated \d{4}-\d\d-\d\d \d\d:\d\d UTC|<td class="clock">[^<]*</td>')


def frozen_code(snap: Path) -> dict:
    """A copy of the packages outside git, first on PYTHONPATH: every process of both runs is the same code
    with the same recorded code version, however the tree moves meanwhile. The numba caches come along
    (copied with their sources' times, numba's staleness check): no kernel is compiled again. The
    environment to use."""
    import shutil

    root = Path(__file__).resolve().parents[2]
    for pkg in ("granconv", "dem_cases", "coarse_grain", "continuum", "compare"):
        shutil.copytree(root / pkg, snap / pkg, ignore=shutil.ignore_patterns("*.pyc"))
    return {"PYTHONPATH": str(snap)}


def artifacts(root: Path) -> list[str]:
    """Relative paths of every file under root but the ignored run records."""
    out = []
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_file() and not any(rel == i or rel.startswith(i) or f"/{i}" in f"/{rel}" for i in IGNORED_PATHS):
            out.append(rel)
    return out


def h5_content(p: Path) -> dict:
    """{object name: (kind, dtype, shape, bytes, attributes)} of every object of an HDF5 file."""
    import h5py

    def attrs(o):
        return {k: _canonical(json.loads(v), IGNORED_H5_JSON_KEYS) if k.endswith("_json") and isinstance(v, str)
                else _attr(v, f) for k, v in sorted(o.attrs.items()) if k not in IGNORED_H5_ATTRS}

    with h5py.File(p, "r") as f:
        out = {"/": ("group", attrs(f))}

        def visit(name, o):
            if isinstance(o, h5py.Dataset):
                out[name] = ("dataset", str(o.dtype), o.shape, _attr(o[()], f), attrs(o))
            else:
                out[name] = ("group", attrs(o))
        f.visititems(visit)
    return out


def _attr(v, f):
    """An attribute's or dataset's value: dtype, shape, bytes; object references (netCDF dimension scales) by the name they point to."""
    import h5py
    import numpy as np

    if isinstance(v, h5py.Reference):
        return f"ref:{f[v].name}" if v else "ref:null"
    if isinstance(v, np.void) and v.dtype.names:  # a compound record (REFERENCE_LIST: a reference and an index)
        return tuple(_attr(v[n], f) for n in v.dtype.names)
    if isinstance(v, np.ndarray) and v.dtype.hasobject:
        return (str(v.dtype), v.shape, [_attr(x, f) for x in v.ravel()])
    return (str(v.dtype), v.shape, v.tobytes()) if isinstance(v, np.ndarray) else repr(v)


def _json(o, ignored: set):
    if isinstance(o, dict):
        return {k: SAME_STATUS.get(v, v) if k == "status" else _json(v, ignored)
                for k, v in o.items() if k not in ignored}
    if isinstance(o, list):
        return [_json(v, ignored) for v in o]
    return o


def _canonical(o, ignored: set) -> str:
    """JSON by value (NaN equal to NaN: compared as canonical text, keys sorted, floats in full)."""
    return json.dumps(_json(o, ignored), sort_keys=True)


def content(p: Path):
    """What must be identical in one artifact."""
    if p.suffix == ".h5":
        return h5_content(p)
    if p.suffix == ".json":
        ignored = set().union(*(v for k, v in IGNORED_JSON_KEYS.items() if fnmatch.fnmatch(p.name, k)))
        return _canonical(json.loads(p.read_text()), ignored)
    if p.suffix == ".html":
        return HTML_CLOCK.sub(b"(clock)", p.read_bytes())
    return p.read_bytes()


def differences(a: Path, b: Path) -> list[str]:
    """Every artifact (relative path) that differs between run directories a and b, or exists in one only;
    for an HDF5 file, the objects that differ."""
    fa, fb = artifacts(a), artifacts(b)
    diff = [f"{r} (only in {a.name})" for r in fa if r not in fb] + [f"{r} (only in {b.name})" for r in fb if r not in fa]
    for rel in (r for r in fa if r in fb):
        ca, cb = content(a / rel), content(b / rel)
        if ca == cb:
            continue
        if isinstance(ca, dict) and rel.endswith(".h5"):
            objs = sorted(k for k in ca.keys() | cb.keys() if ca.get(k) != cb.get(k))
            diff.append(f"{rel}: {', '.join(objs[:8])}{' ...' if len(objs) > 8 else ''}")
        elif rel.endswith(".json"):
            ja, jb = json.loads(ca), json.loads(cb)
            keys = sorted(k for k in ja.keys() | jb.keys() if json.dumps(ja.get(k)) != json.dumps(jb.get(k)))
            diff.append(f"{rel}: keys {', '.join(map(str, keys[:8]))}")
        else:
            diff.append(rel)
    return diff
