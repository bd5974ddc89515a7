"""Reproduce the forward stall: model A twin 20², 2 % noise, point-sampled, forward from the prior."""
import os, sys, time, numpy as np
from pathlib import Path
from compare.fit.twin import bench_case
from twin_sampled import twin_file  # the point-sampled twin (switch_tried.diff)
from compare.fit.equation import fit_equation
from compare.fit.forward import default_forward, fit_forward, _Data, model_on_data
from continuum.api import solve_case
print("load", os.getloadavg())
truth = {"T": 10.0, "R": 1.0}; start = {"T": 7.0, "R": 1.5}
case = bench_case("A", 20, truth); prior = bench_case("A", 20, start)
t0 = time.time(); sol = solve_case(case, "A"); print("solve s", time.time() - t0)
print("phase_sample keys", sorted(sol.phase_sample), "nan in sample vx:", np.isnan(sol.phase_sample["vx"]).sum(),
      "nan in bin vx:", np.isnan(sol.phase["vx"]).sum())
fs = twin_file(Path("/tmp/twin_stall.h5"), case, "A", 0.02, sol=sol)
eq = fit_equation(fs, prior, "A", ("T", "R"))
print("eq", eq.values, eq.converged, eq.message)
def prog(n, p, c): print(f"  call {n} {p} cost {c:.6g}", flush=True)
fw = fit_forward(fs, prior, "A", ("T", "R"), eq.values if eq.converged else start,
                 forward=default_forward("A"), fallback=start, progress=prog, max_nfev=int(sys.argv[1]) if len(sys.argv) > 1 else 40)
print("fw", fw.values, fw.converged, fw.message, fw.extra["status"], fw.extra["nfev"], fw.misfit)
