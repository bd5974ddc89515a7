"""Two model-C solutions of one bed (e.g. IMEX against explicit), field by field, beside a grid error.

    python studies/model_c_imex/compare.py A/solution_C.h5 B/solution_C.h5

Prints, for the cycle means of ρ, v_x, v_z, T_g and ψ: the L1 difference relative to B's mean |f|, the max
difference (cells below the density floor, NaN, left out), and max|ψ| of each; and the periods and steps of each solve.
"""
from __future__ import annotations

import sys

import h5py
import numpy as np


def main(argv=None) -> int:
    a, b = (argv or sys.argv[1:])[:2]
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        for k in ("rho", "vx", "vz", "T_g", "psi"):
            x, y = fa["cycle_mean"][k][...], fb["cycle_mean"][k][...]
            se = fb["cycle_mean"][k + "_stderr"][...] if k + "_stderr" in fb["cycle_mean"] else np.zeros_like(y)
            d = np.abs(x - y)  # NaN where a cell is below the density floor (no velocity, no T_g): left out
            print(f"{k:4s} rel L1 {np.nanmean(d) / np.nanmean(np.abs(y)):.3g}  max|diff| {np.nanmax(d):.3g}"
                  f"  max|B| {np.nanmax(np.abs(y)):.4g}  max B stderr {np.nanmax(se):.3g}  NaN cells {int(np.isnan(d).sum())}")
        print(f"max|psi|: A {np.abs(fa['cycle_mean']['psi'][...]).max():.4f}, B {np.abs(fb['cycle_mean']['psi'][...]).max():.4f}")
        for name, f in (("A", fa), ("B", fb)):
            c = f["convergence"]
            print(f"{name}: {len(c['period'])} periods, last periodic residual {c['periodic_residual'][-1]:.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
