"""Candidate default steppers on the eight study scenes and on make run's bed, against a fine reference.

    PYTHONPATH=. python studies/integrator_defaults/beds.py [--out docs/bench/integrator_defaults_beds.json]

Scenes: tests/continuum/bench_continuum.py's integrator study (models A, B × Γ 1.2, 3 × R 0.3, 10, the
paper box at 48², 2 periods, against explicit SSP-RK3 at CFL 0.05), here with `auto`, `auto-rk2`,
`explicit` and `explicit-rk2` at CFL 0.4, recording how many steps `auto` made IMEX. Bed: make run's
square bed (compare/examples/default.toml's [set] on its base case) at the case's parameters on the
grid `--grid auto` gives (as make run solves when its fits are unusable), 2 periods, against explicit
CFL 0.1. Cost is process CPU time; the load average is printed with every row.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from granconv.case import load_case, with_overrides  # noqa: E402

SETTINGS = [("auto", 0.4), ("auto-rk2", 0.4), ("explicit", 0.4), ("explicit-rk2", 0.4)]


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def bed_case():
    """make run's bed: the sweep file's [set] applied to its base case."""
    sweep = ROOT / "compare/examples/default.toml"
    raw = tomllib.loads(sweep.read_text())
    return with_overrides(load_case((sweep.parent / raw["base"]).resolve()), raw["set"])


def bed_rows(cycles=2):
    from continuum.api import resolution_grid, solve_case
    from granconv.errors import SolverBlowUp
    case, rows = bed_case(), []
    for model in ("A", "B"):
        nx, nz = resolution_grid(case, model)
        runs = {}
        for integ, cfl in [("explicit", 0.1)] + SETTINGS:
            c0 = time.process_time()
            try:
                sol = solve_case(case, model, nx=nx, nz=nz, cycles=cycles, average_cycles=1, integrator=integ,
                                 converge="off", overrides={"continuum.cfl": cfl})
            except SolverBlowUp as e:
                rows.append({"model": model, "integrator": integ, "cfl": cfl, "failure": str(e)[:160]})
                continue
            runs[(integ, cfl)] = sol
            row = {"scene": "make run bed", "model": model, "nx": nx, "nz": nz, "integrator": integ, "cfl": cfl,
                   "cpu_s": time.process_time() - c0, "steps": sol.stats["steps"],
                   "imex_steps": sol.stats["imex_steps"], "load": load()}
            ref = runs.get(("explicit", 0.1))
            if ref is not None and (integ, cfl) != ("explicit", 0.1):
                for var in ("rho", "jx", "jz"):
                    r = ref.phase[var]
                    row[f"err_{var}"] = float(np.mean(np.abs(sol.phase[var] - r)) / np.mean(np.abs(r)))
                pr = float(np.max(np.abs(ref.cycle_mean["psi"])))
                row["err_psi"] = abs(float(np.max(np.abs(sol.cycle_mean["psi"]))) - pr) / pr
            print(json.dumps(row), flush=True)
            rows.append(row)
    return rows


def scene_rows():
    from tests.continuum.bench_continuum import REF, integrator_study
    rows = integrator_study(load_case(REF), settings=SETTINGS)
    for r in rows:
        r["load"] = load()
        print(json.dumps(r), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--only", choices=["beds", "scenes"], default=None)
    a = ap.parse_args(argv)
    res = {"load_before": load()}
    if a.only != "scenes":
        res["bed"] = bed_rows()
    if a.only != "beds":
        res["scenes"] = scene_rows()
    res["load_after"] = load()
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
