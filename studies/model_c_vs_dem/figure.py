"""Model C against the DEM of one case: the contact value the DEM measures against the closure's g0(ν),
the stress share of enduring contacts, and the laterally averaged ρ, T_g profiles of both (1σ error bars: the DEM's seed-combined stderr,
the solution's own from its convergence criterion).

    python studies/model_c_vs_dem/figure.py CASE_DIR OUT.png [--json OUT.json]

CASE_DIR holds case.toml and fields.h5 (seeds combined, with p_c, p_kin, T_g) and, optionally,
solution_C.h5. Nothing is fitted: the closures are evaluated at the case's grains.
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
from granconv.fields import read_fields, velocity  # noqa: E402

from continuum.models import declaration, get_model  # noqa: E402

NU_BINS = np.arange(0.10, 0.901, 0.05)


def contact_value(fs, knu: float, e: float, nu_j: float) -> dict:
    """g0 the DEM measures, p_c/((1 + e)ν ρ T_g) per phase cell, binned in ν: median and 16–84 %."""
    ph = fs.groups["phase"]
    r, T, pc, pk = (np.asarray(ph[k], float) for k in ("rho", "T_g", "p_c", "p_kin"))
    ok = (r > 0.05) & np.isfinite(T) & (T > 0) & np.isfinite(pc)
    nu, geff, ratio = knu * r[ok], pc[ok] / ((1 + e) * knu * r[ok] * r[ok] * T[ok]), pc[ok] / pk[ok]
    out = {"nu": [], "median": [], "lo": [], "hi": [], "n": [], "ratio_median": [], "ratio_lo": [], "ratio_hi": []}
    for lo in NU_BINS[:-1]:
        s = (nu >= lo) & (nu < lo + 0.05)
        if s.sum() < 5:
            continue
        out["nu"].append(float(np.median(nu[s])))
        out["median"].append(float(np.median(geff[s])))
        out["lo"].append(float(np.percentile(geff[s], 16)))
        out["hi"].append(float(np.percentile(geff[s], 84)))
        out["n"].append(int(s.sum()))
        out["ratio_median"].append(float(np.median(ratio[s])))
        out["ratio_lo"].append(float(np.percentile(ratio[s], 16)))
        out["ratio_hi"].append(float(np.percentile(ratio[s], 84)))
    out["cells"] = int(ok.sum())
    out["cells_beyond_nu_c"] = int(np.sum(nu >= declaration("C").NU_C))
    out["cells_beyond_nu_J"] = int(np.sum(nu >= nu_j))
    return out


def profile(fs, name: str, floor: float):
    """Lateral mean of a cycle-mean field over cells with ρ ≥ floor, and its 1σ (stderr added in quadrature / n)."""
    cm = fs.groups["cycle_mean"]
    rho = np.asarray(cm["rho"], float)
    if name in ("vx", "vz"):
        val = velocity(rho, cm["j" + name[1]], floor)
        se = cm.get("j" + name[1] + "_stderr")
        se = None if se is None else np.asarray(se, float) / np.maximum(rho, floor)
    else:
        val = np.asarray(cm[name], float)
        se = cm.get(name + "_stderr")
    m = np.where(rho >= floor, val, np.nan)
    n = np.maximum(np.sum(np.isfinite(m), axis=1), 1)
    mean = np.nanmean(m, axis=1) if np.isfinite(m).any() else np.full(rho.shape[0], np.nan)
    err = None if se is None else np.sqrt(np.nansum(np.where(np.isfinite(m), np.asarray(se, float), 0) ** 2, axis=1)) / n
    return fs.grid.z, mean, err


def _g0_panel(ax, g, model):
    decl, p, nuj = model.decl, model.eos_params, model.values["jamming_fraction"]
    rigid = p.copy()
    rigid[decl.IKC] = 0.0
    nus = np.linspace(0.01, nuj - 2e-3, 400)
    ax.semilogy(nus, decl.g0.py_func(nus, 1.0, rigid), "-", color="tab:green", lw=1.6,
                label=f"Henderson → Torquato, rigid disks (pole at the slab's ν_J = {nuj:.3f})")
    nn = np.linspace(0.01, 0.92, 400)
    for T, ls in ((0.01, "--"), (1.0, "-.")):
        ax.semilogy(nn, decl.g0.py_func(nn, T, p), ls, color="tab:olive", lw=1.2,
                    label=f"model C, soft grains (collisional overlap) at T = {T:g}")
    hend = lambda x: (1 - 7 * x / 16) / (1 - x) ** 2  # noqa: E731
    nh = np.linspace(0.01, 0.9, 300)
    ax.semilogy(nh, hend(nh), ":", color="grey", lw=1.2, label="Henderson alone (diverges at ν = 1)")
    lo = np.array(g["median"]) - np.array(g["lo"])
    hi = np.array(g["hi"]) - np.array(g["median"])
    ax.errorbar(g["nu"], g["median"], yerr=[lo, hi], fmt="o", color="k", ms=4, capsize=2,
                label="DEM: p_c / ((1+e) ν ρ T_g), median, 16–84 %")
    for x, lab, y in ((decl.NU_F, "ν_f", 2e3), (decl.NU_C, "ν_c", 2e3), (nuj, "ν_J", 4.5e3)):
        ax.axvline(x, color="tab:green", ls="--", lw=0.8)
        ax.text(x, y, " " + lab, color="tab:green", fontsize=8)
    ax.set_xlabel("disk area fraction ν = kν ρ")
    ax.set_ylabel("contact value g0")
    ax.set_ylim(0.5, 1e4)
    ax.set_xlim(0, 0.92)
    ax.set_title("(a) contact value measured in the DEM vs the closure", fontsize=9.5)
    ax.legend(frameon=False, fontsize=7, loc="upper left")


def jammed_over_cycle(fs, knu: float) -> dict:
    """Per phase bin: the share of the bed's cells (ρ > 0.05) at ν ≥ ν_c, and their median T_g."""
    ph = fs.groups["phase"]
    r, T = np.asarray(ph["rho"], float), np.asarray(ph["T_g"], float)
    nu_c = declaration("C").NU_C
    share, tj, tf = [], [], []
    for k in range(r.shape[0]):
        bed = r[k] > 0.05
        jam = bed & (knu * r[k] >= nu_c)
        share.append(float(jam.sum() / max(bed.sum(), 1)))
        tj.append(float(np.nanmedian(T[k][jam])) if jam.any() else float("nan"))
        tf.append(float(np.nanmedian(T[k][bed & ~jam])))
    return {"phase": [float(x) for x in np.asarray(ph["phase"], float)], "share": share, "T_jammed": tj,
            "T_rest": tf}


def _jammed_panel(ax, j):
    """When in the cycle the DEM's bed is beyond the closure's ν_c, and how cold it is there."""
    ph = np.array(j["phase"]) / (2 * np.pi)
    ax.plot(ph, j["share"], "o-", color="k", ms=4, label="share of bed cells at ν ≥ ν_c")
    ax.set_ylim(0, 1)
    ax.set_xlabel("phase  t ω / 2π")
    ax.set_ylabel("share of the bed beyond ν_c")
    a2 = ax.twinx()
    a2.semilogy(ph, j["T_jammed"], "s--", color="tab:purple", ms=4, label="median T_g there")
    a2.semilogy(ph, j["T_rest"], "^:", color="tab:orange", ms=4, label="median T_g, rest of the bed")
    a2.set_ylabel("T_g  [(g/ω)²]")
    a2.spines["right"].set_visible(True)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = a2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, frameon=False, fontsize=7.5, loc="upper right", bbox_to_anchor=(0.86, 1.0))
    ax.set_title("(b) DEM bed beyond random close packing of disks", fontsize=9.5)


def _profile_panel(ax, sources, name, floor, label, tag):
    for who, (fs, style) in sources.items():
        if name == "T_g" and "T_g" not in fs.groups["cycle_mean"]:
            continue
        z, mean, err = profile(fs, name, floor)
        ax.plot(mean, z, style["ls"], color=style["color"], lw=1.5, label=who)
        if err is not None:
            ax.fill_betweenx(z, mean - err, mean + err, color=style["color"], alpha=0.3, lw=0)
    ax.set_xlabel(label)
    ax.set_ylabel("z  [g/ω²]")
    ax.set_title(f"({tag}) lateral mean, cycle mean (band: 1σ)", fontsize=9.5)
    ax.legend(frameon=False, fontsize=7.5)


def fs_height(fs) -> float:
    return float(fs.grid.height)


def make_figure(case_dir: Path, out: Path) -> dict:
    case = load_case(case_dir / "case.toml")
    m = get_model("C", case)
    knu, e = m.values["area_fraction_per_density"], m.values["restitution"]
    dem = read_fields(case_dir / "fields.h5", "fields")
    floor = float(case["cg"]["density_floor"])
    g = contact_value(dem, knu, e, m.values["jamming_fraction"])
    sources = {"DEM (3 seeds)": (dem, {"color": "k", "ls": "-"})}
    sol_path = case_dir / "solution_C.h5"
    if sol_path.exists():
        sources["model C"] = (read_fields(sol_path, "solution C"), {"color": "tab:green", "ls": "--"})
    plt.rcParams.update({"font.size": 9, "axes.spines.top": False, "axes.spines.right": False})
    fig, axes = plt.subplots(1, 4, figsize=(16.5, 4.4), constrained_layout=True,
                             gridspec_kw={"width_ratios": [1.5, 1, 1, 1]})
    _g0_panel(axes[0], g, m)
    jam = jammed_over_cycle(dem, knu)
    _jammed_panel(axes[1], jam)
    _profile_panel(axes[2], sources, "rho", floor, "solid fraction ρ", "c")
    _profile_panel(axes[3], sources, "T_g", floor, "granular temperature T_g  [(g/ω)²]", "d")
    axes[2].axvline(declaration("C").NU_C / knu, color="tab:green", ls=":", lw=0.8)
    axes[2].text(declaration("C").NU_C / knu, 0.02 * fs_height(dem), " ν_c", color="tab:green", fontsize=8)
    axes[2].axvline(m.values["jamming_fraction"] / knu, color="tab:olive", ls="--", lw=0.8)
    axes[2].text(m.values["jamming_fraction"] / knu, 0.1 * fs_height(dem), " ν_J", color="tab:olive", fontsize=8)
    fig.suptitle(f"{case['name']}: DEM (seeds combined) against model C's closures at the grains' own parameters "
                 f"(e = {e:g}, e_w = "
                 f"{m.values['wall_restitution']:g}, σ = {m.values['diameter']:.3g} g/ω², kν = {knu:.3g}), no fit",
                 fontsize=10.5)
    fig.savefig(out, dpi=140, facecolor="white")
    plt.close(fig)
    return {"contact_value": g, "jammed": jam, "solution": sol_path.exists()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case_dir", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    res = make_figure(a.case_dir, a.out)
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
