"""2D cross-check of the Floquet analysis (slow; not a test): roll amplitude vs Gamma in the full solver.

    python -m studies.model_a_stability.roll_onset --out OUT.json [--nx 24 --nz 32 --cycles 30] [--gammas 1.0,1.1,...]

For each Gamma it runs the 2D model A solver (`continuum.api.solve_case`) on the paper's reference
case (T = R = 10, square L = 10 box, no-slip walls, rigid lid) from a seeded density perturbation,
and records the amplitude of the cycle-averaged circulation (max |psi| of the mean mass flux,
`continuum.api.circulation`) and the horizontal non-uniformity. A supercritical onset would show as
circulation ~ sqrt(Gamma - Gamma_c) above a small side-wall-driven background.
Results: --out (docs/figures/stability_roll_onset.json holds the last run).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from granconv.artifacts import atomic_path
from granconv.case import load_case


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="dem_cases/examples/paper_reference.toml")
    ap.add_argument("--nx", type=int, default=24)
    ap.add_argument("--nz", type=int, default=32)
    ap.add_argument("--cycles", type=int, default=30)
    ap.add_argument("--average-cycles", type=int, default=10)
    ap.add_argument("--gammas", default="1.0,1.1,1.2,1.3,1.5")
    ap.add_argument("--perturbation", type=float, default=0.01)
    ap.add_argument("--out", required=True, help="results JSON, e.g. docs/figures/stability_roll_onset.json")
    a = ap.parse_args()
    from continuum.api import solve_case, circulation

    case = load_case(a.case)
    out = Path(a.out)
    data = json.loads(out.read_text()) if out.exists() else {}
    key = f"nx{a.nx}_nz{a.nz}_c{a.cycles}"
    runs = data.setdefault(key, {})
    for g in [float(x) for x in a.gammas.split(",")]:
        if str(g) in runs:
            continue
        t0 = time.perf_counter()
        sol = solve_case(case, "A", overrides={"drive.gamma": g, "continuum.perturbation": a.perturbation},
                         nx=a.nx, nz=a.nz, cycles=a.cycles, average_cycles=a.average_cycles)
        runs[str(g)] = {"circulation": circulation(sol), "nonuniformity_max": float(sol.stats["nonuniformity_max"]),
                        "mass_drift_max": float(sol.stats["mass_drift_max"]), "wall_s": time.perf_counter() - t0,
                        "steps": int(sol.stats["steps"])}
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(data, indent=1))
        print(f"Gamma = {g}: circulation {runs[str(g)]['circulation']:.4g} ({runs[str(g)]['wall_s']:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
