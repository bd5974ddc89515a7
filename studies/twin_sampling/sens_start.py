"""Sensitivity at the forward fit's start (T=7, R=1.5): point samples vs bin means under T·(1+1.36e-4)."""
import os, numpy as np
from multiprocessing import Pool
from compare.fit.twin import bench_case
from continuum.api import solve_case

def solve(T):
    return solve_case(bench_case("A", 20, {"T": T, "R": 1.5}), "A")

if __name__ == "__main__":
    print("load", os.getloadavg(), flush=True)
    with Pool(2) as p:
        s0, s1 = p.map(solve, [7.0, 7.0 * (1 + 1.36e-4)])
    for lab, g in (("bin means", "phase"), ("point samples", "phase_sample")):
        a, b = getattr(s0, g), getattr(s1, g)
        for n in ("rho", "vx", "vz"):
            d = np.abs(np.nan_to_num(b[n]) - np.nan_to_num(a[n]))
            rms = float(np.sqrt(np.nanmean(a[n] ** 2)))
            i = np.unravel_index(np.argmax(d), d.shape)
            print(f"{lab:14s} {n:3s} max|Δ|/rms {d.max() / rms:.3g}  rms|Δ|/rms {np.sqrt(np.mean(d**2)) / rms:.3g}"
                  f" at {tuple(int(j) for j in i)} rho={a['rho'][i]:.3g}; nan {int(np.isnan(a[n]).sum())}", flush=True)
    print("stats", {k: s0.stats.get(k) for k in ("steps", "dt_min", "dt_max")}, s1.stats.get("steps"))
