"""Verification figures for model B: manufactured-solution convergence and a locking run.

    python -m studies.model_b.figures --out OUT

model_b_mms.png      L1 errors of ρ, vx, vz vs grid for τ = 0.5 and τ = 0.05, both integrators;
model_b_locking.png  phase-resolved row-mean density of a dense bed driven hard (ρ passes ρc).
Prints the numbers it plots (JSON).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granconv.case import load_case  # noqa: E402

from continuum.verification import mms_b as mms  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
REF = ROOT / "dem_cases" / "examples" / "paper_reference.toml"
LOCK = {"continuum.mean_density": 0.55, "model_b.rho_c": 0.6, "model_b.beta": 0.5, "model_b.tau": 0.05,
        "drive.gamma": 3.0, "continuum.perturbation": 0.05, "continuum.phase_bins": 16}


def mms_numbers(ns=(16, 32, 64)) -> dict:
    from continuum.api import apply_overrides
    from continuum.models import get_model
    case = load_case(REF)
    out = {}
    for tau in (0.5, 0.05):
        m = get_model("B", apply_overrides(case, {"model_b.tau": tau, "model_b.rho_c": 1.0, "model_b.c0_sq": 1.0,
                                                  "model_b.mu": 0.05, "model_b.beta": 0.5, "drive.gamma": 1.2}))
        for integ in ("explicit", "imex"):
            errs = [mms.run(m, n, integ, t_end=0.5)[0] for n in ns]
            out[f"tau={tau:g} {integ}"] = {"n": list(ns), "L1": [e.tolist() for e in errs],
                                           "orders": mms.orders(errs).tolist()}
    return out


def locking_run(nx=32, nz=32, cycles=4):
    from continuum.api import solve_case
    sol = solve_case(load_case(REF), "B", overrides=LOCK, nx=nx, nz=nz, cycles=cycles, average_cycles=1)
    return sol


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.model_b.figures")
    p.add_argument("--out", required=True, help="directory for the figures")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    nums = mms_numbers()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, tau in zip(axes, ("0.5", "0.05")):
        for integ, ls in (("explicit", "-"), ("imex", "--")):
            d = nums[f"tau={tau} {integ}"]
            e = np.array(d["L1"])
            for j, var in enumerate(("ρ", "vx", "vz")):
                ax.loglog(d["n"], e[:, j], ls, marker="os^"[j], label=f"{integ} {var}")
        n = np.array(nums[f"tau={tau} explicit"]["n"], float)
        ax.loglog(n, 0.3 * n[0] ** 2 * np.array(nums[f"tau={tau} explicit"]["L1"])[0, 0] / n**2, "k:", label="slope 2")
        ax.set_title(f"model B manufactured solution, τ = {tau}", fontsize=9)
        ax.set_xlabel("cells per side")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("L1 error at t = 0.5")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "model_b_mms.png", dpi=110)
    plt.close(fig)

    sol = locking_run()
    rho = sol.phase["rho"].mean(axis=2)  # (phase, z)
    g = sol.grid
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    im = axes[0].imshow(rho.T, origin="lower", aspect="auto", extent=(0, 2 * np.pi, 0, g.height), cmap="viridis")
    axes[0].contour(sol.phase["phase"], g.z, rho.T, levels=[0.6], colors="w", linewidths=1)
    plt.colorbar(im, ax=axes[0], label="row-mean ρ (white: ρc = 0.6)")
    axes[0].set_xlabel("phase t mod 2π")
    axes[0].set_ylabel("z")
    axes[0].set_title("locking run: mean density 0.55, ρc 0.6, β 0.5, τ 0.05, Γ 3", fontsize=9)
    for j in range(0, rho.shape[0], 4):
        axes[1].plot(rho[j], g.z, label=f"phase {sol.phase['phase'][j]:.2f}")
    axes[1].axvline(0.6, color="k", ls=":", label="ρc")
    axes[1].set_xlabel("row-mean ρ")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "model_b_locking.png", dpi=110)
    plt.close(fig)
    lock = {"rho_max_phase": float(sol.phase["rho"].max()), "rho_min_phase": float(sol.phase["rho"].min()),
            "rho_max_snap": float(sol.snapshots["rho"].max()), "rho_min_snap": float(sol.snapshots["rho"].min()),
            "locked_cell_fraction_snap": float((sol.snapshots["rho"] >= 0.6).mean()),
            "max_abs_vz_snap": float(np.nanmax(np.abs(sol.snapshots["vz"]))),
            "mass_drift_max": sol.stats["mass_drift_max"], "steps": sol.stats["steps"]}
    print(json.dumps({"mms": nums, "locking": lock}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
