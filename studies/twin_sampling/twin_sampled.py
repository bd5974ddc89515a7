"""The point-sampled twin tried in compare/fit/twin.py (switch_tried.diff), kept here for the scripts."""
import numpy as np
from granconv.artifacts import atomic_h5
from granconv.case import case_config
from granconv.fields import read_fields, write_grid, write_var
from compare.fit.twin import dem_like_phase


def twin_file(path, case, model, noise=0.0, seed=0, sol=None):
    """Solver fields with known coefficients, phase-resolved as a DEM run's are (`dem_like_phase`),
    optionally with DEM-like noise; `sol` reuses a solution already made for `case`."""
    from continuum.api import solve_case
    sol = sol if sol is not None else solve_case(case, model)
    phase = dem_like_phase(sol)
    rng = np.random.default_rng(seed)
    with atomic_h5(path, input_hash=f"twin-{model}-{noise}", case=case_config(case), stage="solve") as f:
        write_grid(f, sol.grid)
        for name in ("rho", "jx", "jz"):
            a = np.asarray(sol.cycle_mean[name], float)
            err = None
            if noise:
                pa = np.asarray(phase[name], float)
                s = noise * float(np.sqrt(np.mean(pa**2))) / np.sqrt(pa.shape[0])
                err = np.full(a.shape, s)
                a = a + s * rng.standard_normal(a.shape)
            write_var(f, "cycle_mean", name, a, stderr=err)
        ph = phase["phase"]
        for name in ("rho", "vx", "vz", "jx", "jz"):
            a = np.asarray(phase[name], float)
            err = None
            if noise:
                s = noise * float(np.sqrt(np.nanmean(a**2)))
                err = np.full(a.shape, s)
                a = a + s * rng.standard_normal(a.shape)
            write_var(f, "phase", name, a, stderr=err, phase=ph)
    return read_fields(path)
