"""granconv cg against LIGGGHTS's fix ave/euler on the run of sweep.toml; JSON + figure.

    granconv sweep studies/cg_crosscheck/sweep.toml --out runs/cg_crosscheck
    python studies/cg_crosscheck/crosscheck.py runs/cg_crosscheck --out docs/results/cg_crosscheck
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coarse_grain.crosscheck import crosscheck, euler_phase_means, footprint_average, interior_cells  # noqa: E402
from granconv.fields import read_fields  # noqa: E402


def case_dir(sweep_dir: Path) -> Path:
    dirs = [p.parent for p in sweep_dir.glob("*/fields.h5")]
    if len(dirs) != 1:
        raise SystemExit(f"{sweep_dir}: expected one case with fields.h5, found {len(dirs)}")
    return dirs[0]


def profile_figure(case: Path, out: Path) -> None:
    """Phase-resolved v_z and solid fraction in the centre column: both routes with error bars."""
    fs = read_fields(case / "fields.h5")
    a = fs.attrs
    cycles = (int(a["cycles_used_first"]), int(a["cycles_used_last"]))
    phase = fs.get("phase", "phase")
    eu = euler_phase_means(case / "particles.h5", cycles, len(phase))
    cells = interior_cells(eu, fs.grid.width, fs.grid.height, 0.55 * float(a["grain_diameter"]))
    phi = eu["per_cycle"]["phi"].mean((0, 1))
    centre = min(cells, key=lambda c: (abs(eu["x"][c[1]] - fs.grid.width / 2), -phi[c]))
    iz, ix = centre
    box = cells[centre]
    pc = eu["per_cycle"]
    n = pc["phi"].shape[0]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), constrained_layout=True)
    for ax, (num, label) in zip(axes, (("jz", "v_z (g/ω)"), ("phi", "solid fraction"))):
        lg = pc[num][:, :, iz, ix] / (pc["phi"][:, :, iz, ix].mean(0) if num == "jz" else 1.0)
        ax.errorbar(phase, lg.mean(0), yerr=lg.std(0, ddof=1) / np.sqrt(n), fmt="o", ms=4, capsize=2,
                    color="black", label="LIGGGHTS fix ave/euler")
        if num == "jz":
            cg = footprint_average(fs.get("phase", "jz"), fs.grid, box) / footprint_average(fs.get("phase", "rho"), fs.grid, box)
        else:
            cg = footprint_average(fs.get("phase", "rho"), fs.grid, box)
        ax.plot(phase, cg, "-", color="tab:red", label="granconv cg (footprint average)")
        ax.set_xlabel("phase ωt mod 2π")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8, frameon=False)
    fig.suptitle(f"cell at x = {eu['x'][ix]:.1f}, z = {eu['z'][iz]:.1f} (paper units), {n} cycles", fontsize=10)
    fig.savefig(out, dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python studies/cg_crosscheck/crosscheck.py")
    p.add_argument("sweep_dir", type=Path)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    case = case_dir(args.sweep_dir)
    args.out.mkdir(parents=True, exist_ok=True)
    res = crosscheck(case / "particles.h5", case / "fields.h5")
    res["case"] = case.name
    (args.out / "crosscheck.json").write_text(json.dumps(res, indent=2) + "\n")
    profile_figure(case, args.out / "crosscheck_profile.png")
    for k, v in res.items():
        if isinstance(v, dict) and v.get("n"):
            print(f"{k:18s} n={v['n']:4d}  median|z|={v['median_abs_z']:.2f}  within 2σ {v['fraction_within_2sigma']:.0%}"
                  f"  rms diff/signal {v['rms_difference_over_signal']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
