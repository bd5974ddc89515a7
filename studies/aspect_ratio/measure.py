"""Measurements of the aspect-ratio study on the solutions a `granconv sweep` of sweep.toml,
sensitivity_b.toml or quick.toml left in its case directories.

Rolls come from the one roll finder, `compare.comparison.rolls.find_rolls` (local extrema of the
cycle-averaged stream function ψ that stand out of the cycle-to-cycle noise by the family-wise k σψ,
in value and in prominence). The field numbers are summaries of ψ and of the
mass flux: circulation max|ψ|, |ψ|-weighted height and wall distance, share of |ψ| in the top half,
|j|²-weighted height, the bulk ratio (largest |ψ| further than one box height H from both side walls
over max|ψ|), the bed surface and, for model B, the top of the locked rows (row-mean ρ within 0.005
of ρc) and the share of |ψ| in them.
"""
from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np

from granconv.fields import read_fields

from compare.comparison.rolls import find_rolls

L = 10.0  # reference length: grids have N cells per length 10
SENSITIVITY_KEYS = {"continuum.mean_density": "density", "model_b.tau": "tau"}


def reference_point() -> dict:
    """Values of the sensitivity keys at the study's parameter point ([set] of sweep.toml)."""
    data = tomllib.loads(Path(__file__).with_name("sweep.toml").read_text())
    return {k: float(data["set"][k]) for k in SENSITIVITY_KEYS}


def solution_paths(runs: list[Path]) -> list[Path]:
    """solution_A.h5 / solution_B.h5 of every case directory under the given sweep directories."""
    return sorted(p for d in runs for p in Path(d).glob("*/solution_[AB].h5"))


def _roll_rows(result, grid) -> list[dict]:
    rows = [{"x": r.x, "z": r.z, "z_frac": r.z / grid.height, "wall_dist": r.wall_distance,
             "wall_dist_frac_H": r.wall_distance / grid.height, "sense": r.sense, "strength": r.strength,
             "significance": r.significance} for r in result.rolls]
    return sorted(rows, key=lambda r: -r["strength"])


def roll_summary(psi: np.ndarray, rolls: list[dict], grid) -> dict:
    """Numbers of one cycle-averaged ψ field and its rolls (strongest first)."""
    a = np.abs(psi)
    Z = np.broadcast_to(grid.z[:, None], psi.shape)
    wall = np.broadcast_to(np.minimum(grid.x, grid.width - grid.x)[None, :], psi.shape)
    tot = float(a.sum()) or 1e-300
    bulk = wall > grid.height  # exists only for W > 2H
    nan = float("nan")
    return {
        "circulation": float(a.max()),
        "n_rolls": len(rolls),
        "n_ccw": sum(r["sense"] == "ccw" for r in rolls),
        "n_cw": sum(r["sense"] == "cw" for r in rolls),
        "psi_weighted_height_frac": float((Z * a).sum() / tot / grid.height),
        "psi_share_top_half": float(a[Z > 0.5 * grid.height].sum() / tot),
        "psi_weighted_wall_dist_frac_H": float((wall * a).sum() / tot / grid.height),
        "strongest_height_frac": rolls[0]["z_frac"] if rolls else nan,
        "strongest_wall_dist_frac_H": rolls[0]["wall_dist_frac_H"] if rolls else nan,
        "highest_roll_height_frac": max((r["z_frac"] for r in rolls), default=nan),
        "lowest_roll_height_frac": min((r["z_frac"] for r in rolls), default=nan),
        "bulk_max_psi_ratio": float(a[bulk].max() / a.max()) if bulk.any() and a.max() > 0 else nan,
        "bulk_rolls": sum(r["wall_dist"] > grid.height for r in rolls),
        "rolls": rolls,
    }


def bed_summary(fs, psi: np.ndarray, rho_c: float | None) -> dict:
    """Flux and density profiles; bed surface (highest row with mean ρ ≥ half the densest row's);
    with rho_c (model B) the locked rows (row-mean ρ within 0.005 of ρc) and their share of |ψ|."""
    g = fs.grid
    jx, jz = fs.get("cycle_mean", "jx"), fs.get("cycle_mean", "jz")
    e2 = jx**2 + jz**2
    prof = fs.get("cycle_mean", "rho").mean(axis=1)
    z, a = g.z, np.abs(psi)
    surface = float(z[np.nonzero(prof >= 0.5 * prof.max())[0].max()])
    out = {"flux_sq_weighted_height_frac": float((z[:, None] * e2).sum() / max(e2.sum(), 1e-300) / g.height),
           "mean_flux_profile": np.sqrt(e2).mean(axis=1).tolist(), "rho_profile": prof.tolist(),
           "bed_surface_frac": surface / g.height,
           "psi_weighted_height_over_surface": float((z[:, None] * a).sum() / max(a.sum(), 1e-300) / surface)}
    if rho_c is not None:
        locked = z[prof >= rho_c - 0.005]
        top = float(locked.max()) if locked.size else 0.0
        out["locked_top_frac"] = top / g.height
        out["psi_share_locked_rows"] = float(a[z <= top].sum() / max(a.sum(), 1e-300)) if top > 0 else 0.0
    return out


def flux_rel_stderr(fs) -> float | None:
    """Cycle-to-cycle standard error of the mean mass flux, relative to its rms."""
    cm = fs.groups["cycle_mean"]
    if cm.get("jx_stderr") is None:
        return None
    e2 = fs.get("cycle_mean", "jx") ** 2 + fs.get("cycle_mean", "jz") ** 2
    se2 = cm["jx_stderr"] ** 2 + cm["jz_stderr"] ** 2
    return float(np.sqrt(np.mean(se2)) / max(np.sqrt(np.mean(e2)), 1e-300))


def describe_run(fs, reference: dict) -> dict:
    """Model, box W × H (paper units), N, cycles, and the sensitivity keys that differ from the reference."""
    case = json.loads(fs.attrs["case_json"])
    g, c = fs.grid, case["continuum"]
    W, H = round(g.width, 6), round(g.height, 6)
    values = {"continuum.mean_density": c["mean_density"], "model_b.tau": case["model_b"]["tau"]}
    extra = {k: v for k, v in values.items() if abs(float(v) - reference[k]) > 1e-12}
    return {"model": str(fs.attrs["model"]), "W": W, "H": H, "nx": g.nx, "nz": g.nz,
            "N": int(round(g.nx * L / W)), "cycles": int(fs.attrs["cycles"]),
            "avg": int(fs.attrs["average_cycles"]), "extra": extra,
            "rho_c": float(case["model_b"]["rho_c"])}


def measure(path: Path, reference: dict) -> dict:
    """One solution file → its run description, roll and field numbers, solver statistics."""
    fs = read_fields(path)
    run = describe_run(fs, reference)
    result = find_rolls(fs)
    met = roll_summary(result.psi, _roll_rows(result, fs.grid), fs.grid)
    met.update(bed_summary(fs, result.psi, run["rho_c"] if run["model"] == "B" else None))
    met["k_sigma"] = result.k_sigma
    stats = json.loads(fs.attrs["stats_json"])
    run["name"] = f"{path.parent.name}/{path.name}"
    return {**run, "metrics": met, "flux_rel_stderr": flux_rel_stderr(fs), "path": str(path),
            **{k: stats[k] for k in ("wall_s", "steps", "cell_updates", "dt_mean", "mass_drift_max",
                                     "nonuniformity_max")}}


def classify(results: list[dict]) -> list[dict]:
    """Label each run: vertical (W = 10) / horizontal (H = 10) at the base grid and cycles, grid,
    cycles, or the sensitivity key it changes (density, tau)."""
    base = [r for r in results if not r["extra"]]
    n0 = min((r["N"] for r in base), default=0)
    c0 = min((r["cycles"] for r in base), default=0)
    for r in results:
        if r["extra"]:
            r["study"] = SENSITIVITY_KEYS[next(iter(r["extra"]))]
        elif r["N"] != n0:
            r["study"] = "grid"
        elif r["cycles"] != c0:
            r["study"] = "cycles"
        else:
            r["study"] = "vertical" if r["W"] == L else "horizontal"
    return results


def measure_all(runs: list[Path]) -> list[dict]:
    ref = reference_point()
    return classify([measure(p, ref) for p in solution_paths(runs)])
