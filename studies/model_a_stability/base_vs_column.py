"""Cross-check of the 1D base state against the 2D solver's horizontally uniform column (slow).

    python -m studies.model_a_stability.base_vs_column --out OUT.json [--nz2d 128 --cycles 12]

Two independent schemes for the same bouncing state at Gamma = 1.2, T = R = 10, H = 10: this
package's staggered centred FV + RK4 (`continuum.floquet.base_state`, periodic by Newton) and the 2D solver's
MUSCL/Rusanov + SSP-RK3 run as a periodic-x column (`continuum.api.solve_case`, x_boundary =
periodic, nx = 1) for `cycles` cycles. Both are averaged over the same 16 phase bins; the script
prints the relative L1 difference of the phase-binned density and records it in --out
(docs/figures/stability_base_vs_column.json holds the last run).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from granconv.artifacts import atomic_path


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nz2d", type=int, default=128)
    ap.add_argument("--nz1d", type=int, default=400)
    ap.add_argument("--cycles", type=int, default=12)
    ap.add_argument("--out", required=True, help="results JSON, e.g. docs/figures/stability_base_vs_column.json")
    a = ap.parse_args()
    from granconv.case import load_case
    from continuum.api import solve_case
    from continuum.floquet.base_state import Column, base_state

    case = load_case("dem_cases/examples/paper_reference.toml")
    H = float(case["derived"]["continuum_height"])
    sol = solve_case(case, "A", overrides={"drive.gamma": 1.2, "continuum.x_boundary": "periodic"},
                     nx=1, nz=a.nz2d, cycles=a.cycles, average_cycles=2)
    nph = sol.phase["rho"].shape[0]
    rho2 = sol.phase["rho"][:, :, 0] / float(case["derived"]["mean_density"])  # b = 0: scale-free
    bs = base_state(Column.of("A", gamma=1.2, H=H), a.nz1d)
    n = bs.grid.nz
    t = np.arange(bs.nsteps) * bs.dt
    rho = bs.stages[:, 0, :n] / bs.model.mean_density
    bins = (t / (2 * math.pi) * nph).astype(int) % nph
    rho1 = np.array([rho[bins == k].mean(axis=0) for k in range(nph)])
    # conservative remap of the fine 1D profile onto the 2D cells (nz1d a multiple of nz2d, or interp)
    z2 = (np.arange(a.nz2d) + 0.5) * H / a.nz2d
    rho1c = np.array([np.interp(z2, bs.grid.zc, r) for r in rho1])
    diff = float(np.abs(rho1c - rho2).sum() / np.abs(rho1c).sum())
    peak = [float(rho1c.max()), float(rho2.max())]
    res = {"nz2d": a.nz2d, "nz1d": a.nz1d, "cycles": a.cycles, "phase_bins": nph,
           "relative_L1_difference": diff, "peak_rho_over_mean_1d_2d": peak,
           "solved_as": sol.params.get("solved_as"), "wall_s_2d": sol.stats.get("wall_s")}
    with atomic_path(a.out) as tmp:
        tmp.write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
