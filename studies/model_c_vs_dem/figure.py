"""Model C against the DEM of one case: the contact value the DEM measures against the closure's g0(ν),
and the laterally averaged ρ, T_g, v_z profiles of both (1σ error bars: the DEM's seed-combined stderr,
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


def contact_value(fs, knu: float, e: float) -> dict:
    """g0 the DEM measures, p_c/((1 + e)ν ρ T_g) per phase cell, binned in ν: median and 16–84 %."""
    ph = fs.groups["phase"]
    r, T, pc, pk = (np.asarray(ph[k], float) for k in ("rho", "T_g", "p_c", "p_kin"))
    ok = (r > 0.05) & np.isfinite(T) & (T > 0) & np.isfinite(pc)
    nu, geff, ratio = knu * r[ok], pc[ok] / ((1 + e) * knu * r[ok] * r[ok] * T[ok]), pc[ok] / pk[ok]
    out = {"nu": [], "median": [], "lo": [], "hi": [], "n": [], "ratio_median": []}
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
    out["cells"] = int(ok.sum())
    out["cells_beyond_nu_c"] = int(np.sum(nu >= declaration("C").NU_C))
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


def row_profile(fs, floor: float, z_lo: float, z_hi: float):
    """v_z(x) averaged over the rows z_lo ≤ z ≤ z_hi (the bed's middle), and its 1σ."""
    cm = fs.groups["cycle_mean"]
    rho = np.asarray(cm["rho"], float)
    rows = (fs.grid.z >= z_lo) & (fs.grid.z <= z_hi)
    vz = velocity(rho, cm["jz"], floor)[rows]
    se = cm.get("jz_stderr")
    err = None if se is None else np.sqrt(np.sum((np.asarray(se, float)[rows] / rho[rows]) ** 2, axis=0)) / rows.sum()
    return fs.grid.x, np.nanmean(vz, axis=0), err


def _vz_panel(ax, sources, floor, z_lo, z_hi):
    for who, (fs, style) in sources.items():
        x, mean, err = row_profile(fs, floor, z_lo, z_hi)
        ax.plot(x, mean, style["ls"], color=style["color"], lw=1.5, label=who)
        if err is not None:
            ax.fill_between(x, mean - err, mean + err, color=style["color"], alpha=0.3, lw=0)
    ax.axhline(0, color="grey", lw=0.6)
    ax.set_xlabel("x  [g/ω²]")
    ax.set_ylabel("mean vertical velocity v_z  [g/ω]")
    ax.set_title(f"(d) v_z across the bed, rows z = {z_lo:.0f}–{z_hi:.0f}", fontsize=9.5)
    ax.legend(frameon=False, fontsize=7.5)


def _g0_panel(ax, g, e):
    decl = declaration("C")
    nus = np.linspace(0.01, decl.NU_C - 2e-3, 400)
    ax.semilogy(nus, [decl.g0.py_func(x) for x in nus], "-", color="tab:green", lw=1.6,
                label="model C: Henderson → Torquato (jams at ν_c = 0.82)")
    hend = lambda x: (1 - 7 * x / 16) / (1 - x) ** 2  # noqa: E731
    nh = np.linspace(0.01, 0.9, 300)
    ax.semilogy(nh, hend(nh), ":", color="grey", lw=1.2, label="Henderson alone (diverges at ν = 1)")
    lo = np.array(g["median"]) - np.array(g["lo"])
    hi = np.array(g["hi"]) - np.array(g["median"])
    ax.errorbar(g["nu"], g["median"], yerr=[lo, hi], fmt="o", color="k", ms=4, capsize=2,
                label="DEM: p_c / ((1+e) ν ρ T_g), median, 16–84 %")
    for x, lab in ((decl.NU_F, "ν_f"), (decl.NU_C, "ν_c")):
        ax.axvline(x, color="tab:green", ls="--", lw=0.8)
        ax.text(x, 2e3, " " + lab, color="tab:green", fontsize=8)
    ax.set_xlabel("disk area fraction ν = kν ρ")
    ax.set_ylabel("contact value g0")
    ax.set_ylim(0.5, 1e4)
    ax.set_xlim(0, 0.92)
    ax.set_title("(a) pressure law: collisional stress measured in the DEM", fontsize=9.5)
    ax.legend(frameon=False, fontsize=7.5, loc="upper left")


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


def make_figure(case_dir: Path, out: Path) -> dict:
    case = load_case(case_dir / "case.toml")
    m = get_model("C", case)
    knu, e = m.values["area_fraction_per_density"], m.values["restitution"]
    dem = read_fields(case_dir / "fields.h5", "fields")
    floor = float(case["cg"]["density_floor"])
    g = contact_value(dem, knu, e)
    sources = {"DEM (3 seeds)": (dem, {"color": "k", "ls": "-"})}
    sol_path = case_dir / "solution_C.h5"
    if sol_path.exists():
        sources["model C"] = (read_fields(sol_path, "solution C"), {"color": "tab:green", "ls": "--"})
    plt.rcParams.update({"font.size": 9, "axes.spines.top": False, "axes.spines.right": False})
    fig, axes = plt.subplots(1, 4, figsize=(15, 4.2), constrained_layout=True,
                             gridspec_kw={"width_ratios": [1.5, 1, 1, 1]})
    _g0_panel(axes[0], g, e)
    _profile_panel(axes[1], sources, "rho", floor, "solid fraction ρ", "b")
    _profile_panel(axes[2], sources, "T_g", floor, "granular temperature T_g  [(g/ω)²]", "c")
    bed = float(case["derived"]["bed_height_mm"]) * 1e-3 / float(case["derived"]["unit_length_m"])
    _vz_panel(axes[3], sources, floor, bed / 3, 2 * bed / 3)
    axes[1].axvline(declaration("C").NU_C / knu, color="tab:green", ls=":", lw=0.8)
    fig.suptitle(f"{case['name']}: model C at the grains' own parameters (e = {e:g}, e_w = "
                 f"{m.values['wall_restitution']:g}, σ = {m.values['diameter']:.3g} g/ω², kν = {knu:.3g}), no fit",
                 fontsize=10.5)
    fig.savefig(out, dpi=140, facecolor="white")
    plt.close(fig)
    return {"contact_value": g, "solution": sol_path.exists()}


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
