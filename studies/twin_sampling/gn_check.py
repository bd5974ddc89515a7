"""Would a 'linearised optimum within its standard errors' check tell the stall from a converged fit?
argv[1] = sampled | bins: the model A twin, 20², 2 % noise, forward from the prior (the test's setup)."""
import os, sys, numpy as np
from pathlib import Path
from scipy import optimize
import compare.fit.forward as F
from compare.fit.twin import bench_case, twin_file as bins_twin
from twin_sampled import twin_file as sampled_twin
from compare.fit.equation import fit_equation
from continuum.api import solve_case
caught = []
def ls(*a, **k):
    r = optimize.least_squares(*a, **k); caught.append(r); return r
F.optimize = type("O", (), {"least_squares": staticmethod(ls)})
kind = sys.argv[1]
print("load", os.getloadavg(), kind, flush=True)
if kind == "sampled":  # the tried switch: model_on_data on the point samples too
    orig = F.model_on_data
    def mod(sol, data):
        sol.phase = sol.phase_sample or sol.phase
        return orig(sol, data)
    F.model_on_data = mod
truth = {"T": 10.0, "R": 1.0}; start = {"T": 7.0, "R": 1.5}
case = bench_case("A", 20, truth); prior = bench_case("A", 20, start)
tw = sampled_twin if kind == "sampled" else bins_twin
fs = tw(Path(f"/tmp/gn_{kind}.h5"), case, "A", 0.02)
eq = fit_equation(fs, prior, "A", ("T", "R"))
print("eq", eq.values, eq.converged, flush=True)
fw = F.fit_forward(fs, prior, "A", ("T", "R"), eq.values if eq.converged else start,
                   forward=F.default_forward("A"), fallback=start, n_boot=20)
r = caught[-1]
J, res = r.jac, r.fun
dx = -np.linalg.lstsq(J, res, rcond=None)[0]
s2 = float(res @ res) / (res.size - 2)
sx = np.sqrt(np.diag(s2 * np.linalg.inv(J.T @ J)))
print("fw", fw.values, fw.converged, fw.message, "status", r.status, "nfev", r.nfev, "optimality", r.optimality)
print("GN step / stderr (log-params):", dx / sx, "load", os.getloadavg())
