"""Aspect-ratio studies of models A and B at the same Γ (Hayakawa & Hong's two model-B claims).

    python -m studies.aspect_ratio.aspect_study --out runs/aspect [--quick] [--jobs 2] [--figures docs/figures]

(1) vertical: W = 10, H/W = 1, 1.5, 2, 3 — do the rolls move toward the top in B and stay in the bulk in A?
(2) horizontal: H = 10, W/H = 1, 2, 4 — are bulk rolls suppressed in B, surviving only near the side walls?
(3) every box is run with both models at the same Γ, c0² = T, μ = 1/R (only the relaxation differs).

Parameter point (stated, not tuned): the paper's Γ = 1.2, T = c0² = 10, R = 1/μ = 10, L = 10;
model B τ = 1, ρc = 0.6, β = 0.5 (case defaults, see docs/model_b.md); mean density 0.36
(paper_reference fill) in every box; a 1 % seeded density perturbation to allow symmetry breaking.
Grids keep dx = dz = 10/N. Every run is one `continuum.api.solve_case` call, stored as
OUT/<run>/solution_<model>.h5 (skipped when up to date). Convergence: the square, the
tallest and the widest boxes are repeated on a 1.5× finer grid (the square also 2×) and with
twice the cycles and twice the averaging window. Results → OUT/results.json (+ figures).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from granconv.artifacts import set_aside, up_to_date, write_json_atomic
from granconv.case import load_case
from granconv.errors import SolverBlowUp
from granconv.fields import read_fields

from studies.aspect_ratio.aspect_rolls import roll_metrics

ROOT = Path(__file__).resolve().parents[2]
BASE_CASE = ROOT / "dem_cases" / "examples" / "paper_reference.toml"
PARAMS = {"drive.gamma": 1.2, "continuum.T": 10.0, "continuum.R": 10.0, "continuum.b": 0.0, "continuum.chi": 0.0,
          "continuum.mean_density": 0.36, "continuum.perturbation": 0.01,
          "model_b.tau": 1.0, "model_b.rho_c": 0.6, "model_b.beta": 0.5}
L = 10.0


def plan(quick: bool = False) -> list[dict]:
    """The runs: (study, model, W, H, N cells per length 10, cycles, averaged cycles)."""
    if quick:  # the cheap version `make validate` runs: coarse, few cycles, fewer boxes
        N, C, A = 24, 4, 2
        boxes = [("vertical", 10, 10), ("vertical", 10, 20), ("horizontal", 40, 10)]
        extra = [("grid", 10, 10, 32, C, A), ("cycles", 10, 10, N, 2 * C, 2 * A)]
    else:
        N, C, A = 32, 30, 10
        boxes = [("vertical", 10, H) for H in (10, 15, 20, 30)] + [("horizontal", W, 10) for W in (20, 40)]
        extra = [("grid", 10, 10, 48, C, A), ("grid", 10, 10, 64, C, A), ("grid", 10, 20, 48, C, A),
                 ("grid", 40, 10, 48, C, A),
                 ("cycles", 10, 10, N, 2 * C, 2 * A), ("cycles", 10, 30, N, 2 * C, 2 * A),
                 ("cycles", 40, 10, N, 2 * C, 2 * A)]
    runs = []
    for model in ("A", "B"):
        for study, W, H in boxes:
            runs.append(dict(study=study, model=model, W=W, H=H, N=N, cycles=C, avg=A))
        for study, W, H, n, c, a in extra:
            runs.append(dict(study=study, model=model, W=W, H=H, N=n, cycles=c, avg=a))
    if not quick:  # sensitivity: a denser fill whose bottom reaches ρc (model B only; b = 0 makes A
        # invariant under ρ → cρ, so its flow pattern cannot change with the fill)
        for W, H in ((10, 20), (40, 10)):
            runs.append(dict(study="density", model="B", W=W, H=H, N=N, cycles=C, avg=A,
                             extra={"continuum.mean_density": 0.5}))
            for tau in (0.1, 10.0):  # and the relaxation time a decade either side of the default
                runs.append(dict(study="tau", model="B", W=W, H=H, N=N, cycles=C, avg=A,
                                 extra={"model_b.tau": tau}))
        for H in (10, 15, 30):  # τ = 0.1 locks the lower bed: the vertical series again at that τ
            runs.append(dict(study="tau", model="B", W=10, H=H, N=N, cycles=C, avg=A, extra={"model_b.tau": 0.1}))
        # ... with its grid and cycle checks at H/W = 2
        runs.append(dict(study="tau", model="B", W=10, H=20, N=48, cycles=C, avg=A, extra={"model_b.tau": 0.1}))
        runs.append(dict(study="tau", model="B", W=10, H=20, N=N, cycles=2 * C, avg=2 * A, extra={"model_b.tau": 0.1}))
    for r in runs:
        r["name"] = f"{r['model']}_W{r['W']:g}_H{r['H']:g}_N{r['N']}_C{r['cycles']}_A{r['avg']}"
        if r.get("extra"):
            r["name"] += "_" + "_".join(f"{k.split('.')[-1]}{v:g}" for k, v in r["extra"].items())
    return runs


def run_case(base: dict, run: dict):
    """The validated case of one run (box in mm from the paper-unit size)."""
    from continuum.api import apply_overrides
    mm_per_unit = base["box"]["width_mm"] / base["derived"]["continuum_width"]
    ov = dict(PARAMS)
    ov["box.width_mm"] = run["W"] * mm_per_unit
    ov["box.height_mm"] = run["H"] * mm_per_unit
    ov["continuum.cycles"] = run["cycles"]
    ov["continuum.average_cycles"] = run["avg"]
    ov.update(run.get("extra", {}))
    return apply_overrides(base, ov)


def grid_size(run: dict) -> tuple[int, int]:
    return int(round(run["N"] * run["W"] / L)), int(round(run["N"] * run["H"] / L))


def solve_one(run: dict, out: str) -> dict:
    """Solve (or reuse) one run; returns its measurements."""
    from continuum.api import solution_hash, solve_case
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    base = load_case(BASE_CASE)
    case = run_case(base, run)
    nx, nz = grid_size(run)
    opts = {"nx": nx, "nz": nz, "cycles": run["cycles"], "average_cycles": run["avg"], "integrator": "imex"}
    d = Path(out) / run["name"]
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"solution_{run['model']}.h5"
    h = solution_hash(case, run["model"], opts)
    t0 = time.perf_counter()
    if not (path.exists() and up_to_date(path, h)):
        try:
            sol = solve_case(case, run["model"], **opts)
        except SolverBlowUp as e:
            return {**run, "error": f"SolverBlowUp: {e}"}
        if path.exists():
            set_aside(path)
        sol.write(path, h, case)
    fs = read_fields(path)
    stats = json.loads(fs.attrs["stats_json"])
    psi = fs.get("cycle_mean", "psi")
    jx, jz = fs.get("cycle_mean", "jx"), fs.get("cycle_mean", "jz")
    jx_se = fs.groups["cycle_mean"].get("jx_stderr")
    met = roll_metrics(psi, fs.grid)
    e2 = jx**2 + jz**2
    Z = fs.grid.z[:, None] * np.ones_like(e2)
    met["flux_sq_weighted_height_frac"] = float((Z * e2).sum() / max(e2.sum(), 1e-300) / fs.grid.height)
    met["mean_flux_profile"] = np.sqrt(e2).mean(axis=1).tolist()
    prof = fs.get("cycle_mean", "rho").mean(axis=1)
    met["rho_profile"] = prof.tolist()
    # bed surface: highest row whose mean density is at least half the densest row's; locked rows:
    # row-mean ρ within 0.005 of ρc (model B only); share of |ψ| in the locked rows
    z, a = fs.grid.z, np.abs(psi)
    surface = float(z[np.nonzero(prof >= 0.5 * prof.max())[0].max()])
    met["bed_surface_frac"] = surface / fs.grid.height
    met["psi_weighted_height_over_surface"] = float((z[:, None] * a).sum() / max(a.sum(), 1e-300) / surface)
    if run["model"] == "B":
        rc = float(case["model_b"]["rho_c"])
        locked = z[prof >= rc - 0.005]
        top = float(locked.max()) if locked.size else 0.0
        met["locked_top_frac"] = top / fs.grid.height
        met["psi_share_locked_rows"] = float(a[z <= top].sum() / max(a.sum(), 1e-300)) if top > 0 else 0.0
    rel_se = None
    if jx_se is not None:
        jzs = fs.groups["cycle_mean"].get("jz_stderr")
        rel_se = float(np.sqrt(np.mean(jx_se**2 + jzs**2)) / max(np.sqrt(np.mean(e2)), 1e-300))
    return {**run, "nx": nx, "nz": nz, "metrics": met, "flux_rel_stderr": rel_se,
            "wall_s": stats["wall_s"], "steps": stats["steps"], "cell_updates": stats["cell_updates"],
            "dt_mean": stats["dt_mean"], "mass_drift_max": stats["mass_drift_max"],
            "nonuniformity_max": stats["nonuniformity_max"], "elapsed_s": time.perf_counter() - t0,
            "path": str(path)}


def run_all(out: Path, quick: bool, jobs: int) -> list[dict]:
    runs = plan(quick)
    out.mkdir(parents=True, exist_ok=True)
    # biggest first, so two workers finish together
    order = sorted(runs, key=lambda r: -grid_size(r)[0] * grid_size(r)[1] * r["N"] * r["cycles"])
    results = {}
    if jobs <= 1:
        for r in order:
            results[r["name"]] = solve_one(r, str(out))
            print(f"done {r['name']}", file=sys.stderr, flush=True)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            futs = {ex.submit(solve_one, r, str(out)): r["name"] for r in order}
            for f, name in futs.items():
                results[name] = f.result()
                print(f"done {name}", file=sys.stderr, flush=True)
    res = [results[r["name"]] for r in runs]
    write_json_atomic(out / "results.json", {"params": PARAMS, "quick": quick, "runs": res})
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.aspect_ratio.aspect_study")
    p.add_argument("--out", default="runs/aspect")
    p.add_argument("--quick", action="store_true", help="cheap version (coarse grid, few cycles)")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--figures", default=None, help="directory for aspect_*.png (omit: no figures)")
    a = p.parse_args(argv)
    res = run_all(Path(a.out), a.quick, a.jobs)
    if a.figures:
        from studies.aspect_ratio.aspect_figures import make_figures
        make_figures(Path(a.out) / "results.json", Path(a.figures))
    from studies.aspect_ratio.aspect_report import tables
    print(tables(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
