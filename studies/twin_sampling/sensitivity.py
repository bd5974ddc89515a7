"""How smooth is the forward objective? Model A, 20², truth T=10, R=1 and T·(1+1e-4): the change of the
point samples against the change of the bin means, cell by cell, and the residual the forward fit sees."""
import os, pickle, numpy as np
from multiprocessing import Pool
from pathlib import Path
from compare.fit.twin import bench_case
from twin_sampled import twin_file  # the point-sampled twin (switch_tried.diff)
from compare.fit.forward import _Data, model_on_data
from continuum.api import solve_case

def solve(T):
    return solve_case(bench_case("A", 20, {"T": T, "R": 1.0}), "A")

if __name__ == "__main__":
    print("load", os.getloadavg(), flush=True)
    out = Path("/tmp/twin_sens.pkl")
    if out.exists():
        s0, s1 = pickle.loads(out.read_bytes())
    else:
        with Pool(2) as p:
            s0, s1 = p.map(solve, [10.0, 10.0 * (1 + 1e-4)])
        out.write_bytes(pickle.dumps((s0, s1)))
    case = bench_case("A", 20, {"T": 10.0, "R": 1.0})
    floor = float(case["cg"]["density_floor"])
    for lab, g in (("bin means", "phase"), ("point samples", "phase_sample")):
        a, b = getattr(s0, g), getattr(s1, g)
        for n in ("rho", "vx", "vz", "jz"):
            d = np.abs(np.nan_to_num(b[n]) - np.nan_to_num(a[n]))
            rms = float(np.sqrt(np.nanmean(a[n] ** 2)))
            i = np.unravel_index(np.argmax(d), d.shape)
            print(f"{lab:14s} {n:3s} max|Δ|/rms {d.max() / rms:.3g}  rms|Δ|/rms {np.sqrt(np.mean(d**2)) / rms:.3g}"
                  f"  at (phase,z,x)={i} rho={a['rho'][i]:.3g}", flush=True)
    fs = twin_file(Path("/tmp/twin_sens.h5"), case, "A", 0.0, sol=s0)  # point-sampled twin, noise-free
    data = _Data(fs, case)
    mod = model_on_data(s1, data)
    for k, (m, d, s, nph) in data.blocks.items():
        r = (mod[k][m] - d) / s / np.sqrt(nph)
        print("resid block", k, "n", r.size, "sum r² %.4g" % float(r @ r), "max|r| %.3g" % np.abs(r).max(), flush=True)
