"""CPU per period of model C on a bed, explicit against IMEX: steps, cut steps, where the time goes.

    python studies/model_c_imex/cost.py CASE_DIR --integrator imex --periods 3 [--nx 22 --nz 33]

Prints one line per period (CPU s, steps, diffusion-cut steps, load average) and the final state's
max |ψ| of the last period's mean; writes CASE_DIR/cost_<integrator>.json (per-period series, the last
period's mean state) so that two integrators' fields can be compared (studies/model_c_imex/compare.py).
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from continuum.api import build
from continuum.fv.initial import initial_state
from continuum.fv.timeloop import integrate
from granconv.case import load_case


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case_dir", type=Path)
    ap.add_argument("--integrator", default="explicit")
    ap.add_argument("--periods", type=int, default=3)
    ap.add_argument("--nx", type=int)
    ap.add_argument("--nz", type=int)
    a = ap.parse_args(argv)
    case = load_case(a.case_dir / "case.toml")
    d, c = case["derived"], case["continuum"]
    m, grid, sch, st = build(case, "C", nx=a.nx or d["cg_nx"], nz=a.nz or d["cg_nz"], integrator=a.integrator)
    U0 = initial_state(m, grid, float(d["mean_density"]), float(c["perturbation"]), periodic=sch.periodic)
    nph = int(c["phase_bins"])
    rows, mark = [], {"cpu": time.process_time(), "rhs": 0}
    stages = 6 if a.integrator == "imex" else 3  # right-hand sides per step (IMEX: two half SSP-RK3 steps)

    def callback(e, t, U):
        if (e + 1) % nph:
            return
        cpu = time.process_time()
        rows.append({"period": (e + 1) // nph, "cpu_s": round(cpu - mark["cpu"], 2), "load": os.getloadavg()[0],
                     "steps": (sch.rhs_calls - mark["rhs"]) // stages, "rho_min": float(U[0].min())})
        mark["cpu"], mark["rhs"] = cpu, sch.rhs_calls
        print(json.dumps(rows[-1]), flush=True)

    res = integrate(sch, st, U0, cycles=a.periods, average_cycles=1, phase_bins=nph, callback=callback)
    s = res.stats
    out = {"integrator": a.integrator, "nx": grid.nx, "nz": grid.nz, "periods": rows,
           "steps": s["steps"], "face_diffusion_cut_steps": s["face_diffusion_cut_steps"],
           "rejected_steps": s["rejected_steps"], "visc_limited_steps": s["visc_limited_steps"],
           "wall_s": s["wall_s"], "mean": res.cycles_mean[-1].tolist()}
    tr = getattr(st, "transport", None)
    if tr is not None:
        out["transport_substeps"] = tr.solves
    print(json.dumps({k: v for k, v in out.items() if k != "mean"}), flush=True)
    (a.case_dir / f"cost_{a.integrator}_{grid.nx}x{grid.nz}.json").write_text(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
