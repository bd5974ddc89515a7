"""`granconv seeds FIELDS.h5... --case CASE.toml --out fields.h5`: one field file from several DEM seeds.

The same case run with different seeds (every setting equal but run.seed) gives independent
fields. Combined, per cell: the mean weighted by the cycles each seed averaged; the standard
error is the larger of the seed-to-seed one, std over seeds / √S, and the pooled within-seed
(cycle-to-cycle) one, √Σ(nₛ eₛ)² / Σnₛ. With two or three seeds the seed-to-seed estimate has one
or two degrees of freedom, so it alone would often be far too small; the pooled error is the floor.
Both are stored (`X_stderr_seeds`, `X_stderr_cycles`). Velocities are ratios of the combined
means (⟨j⟩/⟨ρ⟩), ψ and the vorticity are recomputed from the combined fields. The output is in the
layout of fields.h5 (granconv.fields) with attributes `seeds` and `n_seeds`, belongs to CASE.toml
(the case of the first seed's run); the lifecycle (`granconv.stage`) hashes, skips, sets aside
and writes atomically.
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from granconv.artifacts import open_artifact
from granconv.case import case_config, load_case
from granconv.errors import InputError
from granconv.fields import (GROUPS, Grid, dim_names, stream_function, velocity, vorticity, write_array, write_grid,
                             write_var)
from granconv.stage import Inputs, Stage, Writer

VERSION = 2
OWN_ATTRS = {"input_hash", "code_version", "stage", "stage_version", "case_json", "case_hash",
             "upstream_json", "settings_json"}
RATIOS = {"vx": "jx", "vz": "jz"}


def add_arguments(p) -> None:
    p.add_argument("fields", nargs="+", help="fields.h5 of the same case, one per DEM seed")
    p.add_argument("--case", required=True, help="the case the combined fields belong to")
    p.add_argument("--out", required=True, help="output fields.h5")
    p.add_argument("--force", action="store_true", help="recombine even if the output is up to date")


def _check_same_experiment(case: dict, sources: list[h5py.File], paths) -> list[int]:
    """Seeds of the sources; InputError unless they are this case but for run.seed (and the name)."""
    want = case_config(case)
    seeds = []
    for f, p in zip(sources, paths):
        got = json.loads(f.attrs["case_json"])
        seeds.append(int(got["run"]["seed"]))
        for sec in want:
            if sec in ("name", "description"):
                continue
            a, b = dict(want[sec]) if isinstance(want[sec], dict) else want[sec], got.get(sec)
            if sec == "run":
                a, b = {k: v for k, v in a.items() if k != "seed"}, {k: v for k, v in b.items() if k != "seed"}
            if a != b:
                raise InputError(f"seeds: {p} is not a run of case {case['name']!r} (differs in [{sec}]); "
                                 "allowed: runs that differ only in run.seed")
    if len(set(seeds)) != len(seeds):
        raise InputError(f"seeds: run.seed repeats ({seeds}); allowed: distinct seeds")
    return seeds


def combine(values: list[np.ndarray], errors: list | None, weights: np.ndarray):
    """(mean, stderr, seed-to-seed stderr, pooled within-seed stderr) over seeds, cell by cell."""
    a = np.stack(values)
    w = weights.reshape((-1,) + (1,) * (a.ndim - 1))
    ok = np.isfinite(a)
    wsum = np.sum(np.where(ok, w, 0.0), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.sum(np.where(ok, w * a, 0.0), axis=0) / wsum
        n_ok = ok.sum(axis=0)
        seed_se = np.where(n_ok >= 2, np.nanstd(np.where(ok, a, np.nan), axis=0, ddof=1) / np.sqrt(n_ok), np.nan) \
            if len(values) >= 2 else np.full(mean.shape, np.nan)
        pooled = None
        if errors is not None:
            e = np.stack(errors)
            pooled = np.sqrt(np.sum(np.where(ok, (w * e) ** 2, 0.0), axis=0)) / wsum
    se = np.fmax(seed_se, pooled) if pooled is not None else seed_se
    return mean, se, seed_se, pooled


def _datasets(group: h5py.Group) -> list[str]:
    return [k for k, d in group.items() if isinstance(d, h5py.Dataset) and not k.endswith(("_stderr", "_seeds",
            "_cycles", "_bounds")) and k not in ("phase", "time") and "CLASS" not in d.attrs]


def _write_aux(out: h5py.File, var: str, sources: list[h5py.File], name: str) -> None:
    """A dataset that is not a field: counts add up over the seeds, anything else must agree."""
    vals = [np.asarray(f[name][var][()]) for f in sources]
    if "count" in var or vals[0].dtype.kind in "iu":
        data = np.sum(vals, axis=0)
    elif all(np.array_equal(v, vals[0]) for v in vals):
        data = vals[0]
    else:
        raise InputError(f"seeds: {name}/{var} differs between the seeds' fields; allowed: equal bookkeeping")
    src = sources[0][name][var]
    write_array(out, name, var, data, dim_names(src), attrs=dict(src.attrs))


def _write_group(out: h5py.File, name: str, sources: list[h5py.File], weights: np.ndarray, grid: Grid,
                 floor: float) -> None:
    first = sources[0][name]
    phase = first["phase"][()] if "phase" in first else None
    done, aux = {}, []
    for var in _datasets(first):
        if first[var].shape[-2:] != (grid.nz, grid.nx):  # per-bin bookkeeping (e.g. phase/count): summed
            aux.append(var)
            continue
        errs = [f[name][f"{var}_stderr"][()] for f in sources] if f"{var}_stderr" in first else None
        done[var] = combine([f[name][var][()] for f in sources], errs, weights)
    for var, jname in RATIOS.items():  # velocities: ratios of the combined means
        if var in done and jname in done and "rho" in done:
            m, se, s_se, pooled = done[var]
            done[var] = (velocity(done["rho"][0], done[jname][0], floor), se, s_se, pooled)
    if "psi" in done:
        done["psi"] = (stream_function(done["jx"][0], done["jz"][0], grid)[0], None, None, None)
    if "vorticity" in done and "vx" in done and "vz" in done:
        done["vorticity"] = (vorticity(np.nan_to_num(done["vx"][0]), np.nan_to_num(done["vz"][0]), grid),
                             None, None, None)
    for var, (m, se, s_se, pooled) in done.items():
        src_has_err = f"{var}_stderr" in first
        write_var(out, name, var, m, stderr=se if src_has_err else None, phase=phase,
                  attrs={k: v for k, v in first[var].attrs.items() if k not in ("DIMENSION_LIST", "REFERENCE_LIST")})
        if src_has_err:
            for suffix, arr in (("_stderr_seeds", s_se), ("_stderr_cycles", pooled)):
                if arr is not None:
                    write_array(out, name, var + suffix, arr, dim_names(first[var]),
                                attrs={k: v for k, v in first[var].attrs.items() if k != "long_name"})
    for var in aux:  # after the fields: their coordinates (phase) exist now
        _write_aux(out, var, sources, name)
    for k, v in first.attrs.items():
        out[name].attrs[k] = v


class SeedsStage(Stage):
    """Combine the fields of several seeds of one case (see the module doc)."""

    name = "seeds"
    version = VERSION
    same_kind = ("cg",)  # combined fields were recorded as cg output before this stage had its own name

    def __init__(self, paths, case, out, *, log=None):
        super().__init__(log=log)
        self.paths, self.case_path, self.out = [Path(p) for p in paths], case, Path(out)

    def outputs(self) -> list[Path]:
        return [self.out]

    def declare(self) -> Inputs:
        if not self.paths:
            raise InputError("seeds: no fields.h5 given; allowed: one or more")
        self.case = load_case(self.case_path)
        upstream = {f"fields.{i + 1}": p for i, p in enumerate(self.paths)}
        return Inputs(case=self.case, upstream=upstream, expect={r: (("cg",), None) for r in upstream})

    def _prepare(self) -> None:
        self.files = [self.hold(open_artifact(p, "fields")) for p in self.paths]
        self.seeds = _check_same_experiment(self.case, self.files, self.paths)
        g = self.files[0]["grid"].attrs
        self.grid = Grid(float(g["width"]), float(g["height"]), int(g["nx"]), int(g["nz"]))
        for f, p in zip(self.files, self.paths):
            if dict(f["grid"].attrs) != dict(g):
                raise InputError(f"seeds: {p} is on another grid than {self.paths[0]}; allowed: the same cg grid")

    def _compute(self) -> np.ndarray:
        """The weights (cycles each seed averaged); the combination itself streams into the output."""
        return np.array([float(f.attrs.get("n_cycles_used", 1)) for f in self.files])

    def _write(self, weights: np.ndarray, out: Writer) -> None:
        files = self.files
        attrs = {k: v for k, v in files[0].attrs.items() if k not in OWN_ATTRS}
        attrs.update({"seeds": json.dumps(self.seeds), "n_seeds": len(self.seeds), "n_cycles_used": int(weights.sum()),
                      "seed_input_hashes": json.dumps([str(f.attrs["input_hash"]) for f in files]),
                      "stderr": "max(seed-to-seed std/sqrt(S), pooled cycle-to-cycle) of the cycle-weighted mean"})
        with out.h5(self.out, attrs=attrs) as f:
            write_grid(f, self.grid)
            for name in GROUPS:
                if name != "snapshots" and all(name in s for s in files):
                    _write_group(f, name, files, weights, self.grid, float(attrs.get("density_floor", 0.0)))

    def _conclude(self, weights: np.ndarray) -> None:
        self.log(f"wrote {self.out}: seeds {self.seeds}, {int(weights.sum())} cycles in all")


def combine_seeds(paths, case_path, out, force: bool = False) -> Path:
    """Combine the fields of several seeds of one case into `out`; returns `out`."""
    return SeedsStage(paths, case_path, out).run(force=force, progress=False).outputs[0]


def stage_from_args(args):
    return SeedsStage(args.fields, args.case, args.out)


def main(args) -> int:
    stage_from_args(args).run(force=args.force, progress=False)
    return 0
