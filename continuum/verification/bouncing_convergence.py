"""Grid convergence of the horizontally uniform bouncing state (1D column, nx = 1, periodic x).

The bouncing state of model A at T = R = 10 is strongly nonlinear: the bed slams into the
bottom and into the lid with shock-like fronts whose viscous width is ~ν/Δv ≈ 0.02.
This study runs the column on nz = 64 … 2048 from the same start, compares the phase-
resolved fields of the same cycle against the finest grid (block-averaged onto each
coarse grid, L1 relative), and reports observed orders. `python -m continuum.verification.bouncing_convergence`
writes docs/figures/continuum_bouncing_convergence.png and a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from granconv.case import load_case

from continuum.api import solve_case

ROOT = Path(__file__).resolve().parents[3]


def restrict(f: np.ndarray, n: int) -> np.ndarray:
    """Block-average the z axis (axis −2) of f onto n cells."""
    k = f.shape[-2] // n
    return f.reshape(f.shape[:-2] + (n, k) + f.shape[-1:]).mean(axis=-2)


def run(case_path: Path, grids=(64, 128, 256, 512, 1024, 2048), cycles: int = 4,
        integrator: str = "imex", phase_bins: int = 32) -> dict:
    case = load_case(case_path)
    sols, walls = {}, {}
    for nz in grids:
        t0 = time.perf_counter()
        sols[nz] = solve_case(case, "A", nx=1, nz=nz, cycles=cycles, average_cycles=1, integrator=integrator,
                              overrides={"continuum.x_boundary": "periodic", "continuum.phase_bins": phase_bins})
        walls[nz] = time.perf_counter() - t0
        print(f"nz = {nz}: {sols[nz].stats['steps']} steps, {walls[nz]:.1f} s", file=sys.stderr)
    fine = max(grids)
    out = {"case": str(case_path), "cycles": cycles, "integrator": integrator, "grids": list(grids),
           "wall_s": [walls[n] for n in grids], "steps": [sols[n].stats["steps"] for n in grids]}
    for var in ("rho", "jz"):
        ref = sols[fine].phase[var]
        scale = float(np.mean(np.abs(ref)))
        errs = [float(np.mean(np.abs(sols[n].phase[var] - restrict(ref, n))) / scale) for n in grids[:-1]]
        out[f"L1_{var}"] = errs
        out[f"order_{var}"] = [math.log2(a / b) for a, b in zip(errs[:-1], errs[1:])]
    out["rho_peak"] = [float(np.max(sols[n].phase["rho"])) for n in grids]
    out["mass_drift_max"] = max(sols[n].stats["mass_drift_max"] for n in grids)
    out["profiles"] = {"coarse": sols[grids[0]].phase["rho"][:, :, 0].tolist(),
                       "fine": sols[fine].phase["rho"][:, :, 0].tolist()}
    out["phase"] = sols[fine].phase["phase"].tolist()
    out["z_fine"] = sols[fine].grid.z.tolist()
    out["z_coarse"] = sols[grids[0]].grid.z.tolist()
    return out


def plot(res: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    g = res["grids"][:-1]
    for var, mk in (("rho", "o-"), ("jz", "s-")):
        ax[0].loglog(g, res[f"L1_{var}"], mk, label=f"{var}: L1 vs nz = {res['grids'][-1]}")
    ref = np.array(g, float)
    ax[0].loglog(ref, res["L1_rho"][0] * (ref / ref[0]) ** -1, "k:", label="slope 1")
    ax[0].loglog(ref, res["L1_rho"][0] * (ref / ref[0]) ** -2, "k--", label="slope 2")
    ax[0].set_xlabel("nz (H = 10)")
    ax[0].set_ylabel("relative L1 error, phase-resolved, cycle %d" % res["cycles"])
    ax[0].legend(fontsize=8)
    ax[0].set_title("bouncing state (1D column) grid convergence")
    ph = np.array(res["phase"])
    fine = np.array(res["profiles"]["fine"])
    coarse = np.array(res["profiles"]["coarse"])
    for j in range(0, len(ph), max(1, len(ph) // 4)):
        line, = ax[1].plot(res["z_fine"], fine[j], lw=1.2, label=f"phase {ph[j]:.2f}")
        ax[1].plot(res["z_coarse"], coarse[j], "--", color=line.get_color(), lw=0.9)
    ax[1].set_xlabel("z")
    ax[1].set_ylabel("rho (phase bin mean)")
    ax[1].set_title(f"solid: nz = {res['grids'][-1]}, dashed: nz = {res['grids'][0]}")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", default=str(ROOT / "dem_cases/examples/paper_reference.toml"))
    p.add_argument("--grids", default="64,128,256,512,1024,2048")
    p.add_argument("--cycles", type=int, default=4)
    p.add_argument("--json", default=str(ROOT / "docs/bench/continuum_bouncing_convergence.json"))
    p.add_argument("--figure", default=str(ROOT / "docs/figures/continuum_bouncing_convergence.png"))
    a = p.parse_args(argv)
    res = run(Path(a.case), tuple(int(g) for g in a.grids.split(",")), a.cycles)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.figure).parent.mkdir(parents=True, exist_ok=True)
    plot(res, Path(a.figure))
    summary = {k: v for k, v in res.items() if k not in ("profiles", "z_fine", "z_coarse", "phase")}
    Path(a.json).write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
