"""Equation fit of model B on point-sampled twins (20², noise-free) with 16 and 32 phase bins; bin means beside."""
import os, numpy as np
from multiprocessing import Pool
from pathlib import Path
from granconv.case import validate
from compare.fit.twin import bench_case
from twin_sampled import twin_file  # the point-sampled twin (switch_tried.diff)
from compare.fit.equation import fit_equation
from continuum.api import solve_case

TRUTH = {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0}

def case_n(nph):
    c = bench_case("B", 20, TRUTH)
    raw = dict(c["_raw"]) if "_raw" in c else None
    return c, nph

def solve(nph):
    from compare.fit.twin import bench_case as bc
    import copy
    c = bc("B", 20, TRUTH)
    c = copy.deepcopy(c); c["continuum"]["phase_bins"] = nph
    return nph, c, solve_case(c, "B")

if __name__ == "__main__":
    print("load", os.getloadavg(), flush=True)
    with Pool(2) as p:
        res = p.map(solve, [16, 32])
    for nph, case, sol in res:
        start = {"c0_sq": 7.0, "mu": 1.5, "tau": 0.7}
        import copy
        prior = bench_case("B", 20, start); prior = copy.deepcopy(prior); prior["continuum"]["phase_bins"] = nph
        for lab, pick in (("point samples", lambda s: s.phase_sample), ("bin means", lambda s: s.phase)):
            sol.phase_sample, keep = pick(sol), sol.phase_sample
            fs = twin_file(Path(f"/tmp/b{nph}{lab[0]}.h5"), case, "B", 0.0, sol=sol)
            sol.phase_sample = keep
            eq = fit_equation(fs, prior, "B", tuple(TRUTH), n_boot=20)
            print(f"phase bins {nph:2d} {lab:14s}", {k: f"{eq.values[k] / t - 1:+.4f}" for k, t in TRUTH.items()},
                  eq.converged, flush=True)
    print("load", os.getloadavg())
