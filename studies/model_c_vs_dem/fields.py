"""Model C against the DEM field by field: ρ, v, T_g with the DEM's seed-to-seed error bars, and the
pressure law checked on the DEM's own (ρ, T_g) against its measured stress (the momentum balance).

    python studies/model_c_vs_dem/fields.py CASE_DIR OUT.png [--json OUT.json]

CASE_DIR holds case.toml, the seed-combined fields.h5 (with `*_stderr_seeds`, p_c, p_kin) and
solution_C.h5. Nothing is fitted: model C is solved at the case's grains. Bed cells: DEM ρ ≥ 0.05.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granconv.case import load_case  # noqa: E402
from granconv.fields import read_fields, velocity  # noqa: E402

from continuum.models import declaration, get_model  # noqa: E402

BED = 0.05  # DEM solid fraction above which a cell is counted as bed
FIELDS = (("rho", "ρ", "1"), ("vx", "v_x", "g/ω"), ("vz", "v_z", "g/ω"), ("T_g", "T_g", "(g/ω)²"))


def field(group, name: str, floor: float):
    """(value, seed-to-seed 1σ or None) of ρ, vx, vz or T_g in a fields group (velocities from j/ρ)."""
    rho = np.asarray(group["rho"], float)
    if name in ("vx", "vz"):
        j = "j" + name[1]
        se = group.get(j + "_stderr_seeds", group.get(j + "_stderr"))
        return velocity(rho, group[j], floor), None if se is None else np.asarray(se, float) / np.maximum(rho, floor)
    se = group.get(name + "_stderr_seeds", group.get(name + "_stderr"))
    return np.asarray(group[name], float), None if se is None else np.asarray(se, float)


def agreement(dem, sol, floor: float) -> dict:
    """Per field, cycle mean and phase-resolved, over bed cells: relative L1 difference Σ|C − D|/Σ|D|
    (velocities: over Σ|v_D| of both components), the median |z| = |C − D|/σ_seeds and the share |z| < 2."""
    out = {}
    for group in ("cycle_mean", "phase"):
        gd, gs = dem.groups[group], sol.groups[sol_group(sol, group)]
        bed = np.asarray(gd["rho"], float) >= BED
        speed = sum(np.nansum(np.abs(field(gd, v, floor)[0][bed])) for v in ("vx", "vz"))
        for name, _, _ in FIELDS:
            d, sd = field(gd, name, floor)
            c = field(gs, name, floor)[0]
            ok = bed & np.isfinite(d) & np.isfinite(c)
            scale = speed if name in ("vx", "vz") else np.nansum(np.abs(d[ok]))
            z = np.abs(c - d)[ok] / np.maximum(sd[ok], 1e-300) if sd is not None else np.array([np.nan])
            out[f"{group}.{name}"] = {"rel_L1": float(np.sum(np.abs(c - d)[ok]) / scale), "median_abs_z": float(np.median(z)),
                                      "share_z_below_2": float(np.mean(z < 2)), "cells": int(ok.sum())}
    return out


def seed_series(case_dir: Path, fn) -> tuple[np.ndarray, np.ndarray]:
    """fn(fields of one seed) over the seeds seed_*/fields.h5: mean and seed-to-seed standard error."""
    vals = [fn(read_fields(p, "fields")) for p in sorted(case_dir.glob("seed_*/fields.h5"))]
    a = np.array(vals)
    return a.mean(axis=0), a.std(axis=0, ddof=1) / np.sqrt(len(a)) if len(a) > 1 else np.zeros_like(a[0])


def sol_group(sol, group: str) -> str:
    """The solution's group matching the DEM's: its point samples at 2πk/N for the DEM's phase frames."""
    return "phase_sample" if group == "phase" and "phase_sample" in sol.groups else group


def bed_height(fs, group: str = "phase") -> np.ndarray:
    """Centre of mass of the bed per phase bin, Σρz/Σρ."""
    r = np.asarray(fs.groups[group]["rho"], float)
    return (r * fs.grid.z[None, :, None]).sum(axis=(1, 2)) / r.sum(axis=(1, 2))


def bed_temperature(fs, group: str = "phase") -> np.ndarray:
    """Mass-weighted granular temperature per phase bin, Σρ T_g/Σρ."""
    ph = fs.groups[group]
    r, T = np.asarray(ph["rho"], float), np.nan_to_num(np.asarray(ph["T_g"], float))
    return (r * T).sum(axis=(1, 2)) / r.sum(axis=(1, 2))


def pressure_check(dem, model) -> dict:
    """Model C's P(ρ, T_g) at the DEM's own phase cells against the DEM's p = p_kin + p_c (ν bins):
    median ratio and 16–84 %; the collisional and the contact (Hertz) parts separately."""
    decl, p, knu = model.decl, model.eos_params, model.values["area_fraction_per_density"]
    ph = dem.groups["phase"]
    r, T, pk, pc = (np.asarray(ph[k], float) for k in ("rho", "T_g", "p_kin", "p_c"))
    ok = (r > BED) & np.isfinite(T) & (T > 0) & np.isfinite(pc)
    r, T, pk, pc = r[ok], T[ok], pk[ok], pc[ok]
    P = decl.eos.py_func(r, T, p)[0]
    Pel = decl.contact_pressure.py_func(r, p)[0]
    nu = knu * r
    rows = []
    for lo in np.arange(0.1, 0.90, 0.05):
        s = (nu >= lo) & (nu < lo + 0.05)
        if s.sum() < 5:
            continue
        ratio = P[s] / (pk[s] + pc[s])
        rows.append({"nu": float(np.median(nu[s])), "n": int(s.sum()), "ratio_median": float(np.median(ratio)),
                     "ratio_lo": float(np.percentile(ratio, 16)), "ratio_hi": float(np.percentile(ratio, 84)),
                     "dem_p": float(np.median(pk[s] + pc[s])), "model_p": float(np.median(P[s])),
                     "model_contact_share": float(np.median(Pel[s] / P[s]))})
    return {"bins": rows, "nu_J": float(model.values["jamming_fraction"]), "nu_max_dem": float(nu.max())}


def energy_terms(fs, model, gamma: float) -> np.ndarray:
    """Per cycle, over the box (per unit gap area, ρ_s = 1): the work of the vibration on the DEM's bed,
    2π⟨Σ j_z (Γ sin φ − 1)⟩ over its phase frames, and what model C's closures dissipate at the DEM's own
    ρ, T_g: bulk cooling Σ D(ρ, T_g) and the wall losses of the cells along the four walls. The work from
    the even and the odd frames alone (8 each) shows the quadrature error of the 16 frames (impacts are sharp)."""
    decl, p = model.decl, model.eos_params
    ph = fs.groups["phase"]
    phase = np.asarray(ph["phase"], float)
    r, jz = np.asarray(ph["rho"], float), np.asarray(ph["jz"], float)
    T = np.nan_to_num(np.asarray(ph["T_g"], float))
    dx, dz = fs.grid.x[1] - fs.grid.x[0], fs.grid.z[1] - fs.grid.z[0]
    acc = gamma * np.sin(phase)[:, None, None] - 1.0
    per_frame = np.sum(jz * acc, axis=(1, 2)) * dx * dz
    work, even, odd = (2 * np.pi * np.mean(w) for w in (per_frame, per_frame[0::2], per_frame[1::2]))
    cool = 2 * np.pi * np.mean(np.sum(decl.cooling.py_func(r, T, p), axis=(1, 2))) * dx * dz
    q = decl.wall_loss.py_func(r, T, p)
    walls = 2 * np.pi * np.mean((q[:, 0, :].sum(1) + q[:, -1, :].sum(1)) * dx + (q[:, :, 0].sum(1) + q[:, :, -1].sum(1)) * dz)
    return np.array([work, cool, walls, even, odd])


def lateral(group, name: str, floor: float):
    """Lateral mean over cells with ρ ≥ floor and its 1σ (cell errors in quadrature / n)."""
    val, se = field(group, name, floor)
    m = np.where(np.asarray(group["rho"], float) >= floor, val, np.nan)
    n = np.maximum(np.sum(np.isfinite(m), axis=-1), 1)
    err = None if se is None else np.sqrt(np.nansum(np.where(np.isfinite(m), se, 0) ** 2, axis=-1)) / n
    return np.nanmean(m, axis=-1), err


def _profiles(axes, dem, sol, floor):
    for ax, (name, sym, unit), tag in zip(axes, (FIELDS[0], FIELDS[3]), "ab"):
        for fs, lab, col, ls in ((dem, "DEM (seeds combined, ±1σ seed to seed)", "k", "-"),
                                 (sol, "model C (±1σ, its convergence)", "tab:green", "--")):
            mean, err = lateral(fs.groups["cycle_mean"], name, floor)
            ax.plot(mean, fs.grid.z, ls, color=col, lw=1.5, label=lab)
            if err is not None:
                ax.fill_betweenx(fs.grid.z, mean - err, mean + err, color=col, alpha=0.3, lw=0)
        ax.set_xlabel(f"{sym}  [{unit}]")
        ax.set_ylabel("z  [g/ω²]")
        ax.set_title(f"({tag}) cycle mean, lateral mean", fontsize=9.5)
    axes[1].set_xscale("log")
    axes[0].legend(frameon=False, fontsize=7.5)


def _roll(ax, dem, sol, floor):
    """Cycle-mean v_z across the box at the height where the DEM's |v_z| is largest (the rolls)."""
    vd, sd = field(dem.groups["cycle_mean"], "vz", floor)
    k = int(np.nanargmax(np.nanmean(np.abs(vd), axis=1)))
    vc = field(sol.groups["cycle_mean"], "vz", floor)[0]
    x = dem.grid.x
    ax.errorbar(x, vd[k], yerr=None if sd is None else sd[k], fmt="o-", color="k", ms=3, capsize=2, lw=1,
                label="DEM ± 1σ")
    kc = int(np.argmin(np.abs(sol.grid.z - dem.grid.z[k])))
    ax.plot(sol.grid.x, vc[kc], "s--", color="tab:green", ms=3, lw=1.2, label="model C")
    ax.axhline(0, color="grey", lw=0.6)
    ax.set_xlabel("x  [g/ω²]")
    ax.set_ylabel("cycle-mean v_z  [g/ω]")
    ax.set_title(f"(c) the rolls: v_z at z = {dem.grid.z[k]:.1f} g/ω²", fontsize=9.5)
    ax.legend(frameon=False, fontsize=7.5)


def _phases(axes, case_dir, dem, sol):
    ph = np.asarray(dem.groups["phase"]["phase"], float) / (2 * np.pi)
    sg = sol_group(sol, "phase")
    phs = np.asarray(sol.groups[sg]["phase"], float) / (2 * np.pi)
    for ax, fn, lab, tag in ((axes[0], bed_height, "bed centre of mass  [g/ω²]", "d"),
                             (axes[1], bed_temperature, "mass-weighted T_g  [(g/ω)²]", "e")):
        mean, err = seed_series(case_dir, fn)
        ax.errorbar(ph, mean, yerr=err, fmt="o-", color="k", ms=3, capsize=2, lw=1, label="DEM, seeds ± 1σ")
        ax.plot(phs, fn(sol, sg), "s--", color="tab:green", ms=3, lw=1.2, label="model C")
        ax.set_xlabel("phase  t ω / 2π")
        ax.set_ylabel(lab)
        ax.set_title(f"({tag}) over the cycle", fontsize=9.5)
        ax.legend(frameon=False, fontsize=7.5)
    axes[1].set_yscale("log")


def _pressure(ax, chk):
    b = chk["bins"]
    nu = [r["nu"] for r in b]
    med = np.array([r["ratio_median"] for r in b])
    lo, hi = med - [r["ratio_lo"] for r in b], np.array([r["ratio_hi"] for r in b]) - med
    ax.errorbar(nu, med, yerr=[lo, hi], fmt="o", color="k", ms=4, capsize=2)
    ax.axhline(1, color="grey", lw=0.6)
    ax.axvline(chk["nu_J"], color="tab:green", ls="--", lw=0.8)
    ax.text(chk["nu_J"], 0.012, " ν_J", color="tab:green", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylim(0.01, 100)
    ax.set_xlabel("disk area fraction ν (DEM)")
    ax.set_ylabel("P_C(ρ, T_g) / p_DEM")
    ax.set_title("(f) model C's pressure at the DEM's ρ, T_g\nover its measured p_kin + p_c (median, 16–84 %)",
                 fontsize=9.5)


def make_figure(case_dir: Path, out: Path) -> dict:
    case = load_case(case_dir / "case.toml")
    model = get_model("C", case)
    floor = float(case["cg"]["density_floor"])
    dem = read_fields(case_dir / "fields.h5", "fields")
    sol = read_fields(case_dir / "solution_C.h5", "solution C")
    chk = pressure_check(dem, model)
    plt.rcParams.update({"font.size": 9, "axes.spines.top": False, "axes.spines.right": False})
    fig, ax = plt.subplots(2, 3, figsize=(14, 8.4), constrained_layout=True)
    _profiles(ax[0, :2], dem, sol, floor)
    _roll(ax[0, 2], dem, sol, floor)
    _phases(ax[1, :2], case_dir, dem, sol)
    _pressure(ax[1, 2], chk)
    v = model.values
    fig.suptitle(f"{case['name']}: model C (Hertz contacts, ν_J = {v['jamming_fraction']:.3f}, K = "
                 f"{v['contact_modulus']:.3g}) against the DEM at the grains' own parameters, no fit", fontsize=10.5)
    fig.savefig(out, dpi=140, facecolor="white")
    plt.close(fig)
    gamma = float(case["drive"]["gamma"])
    en, en_err = seed_series(case_dir, lambda fs: energy_terms(fs, model, gamma))
    energy = {"dem_work": [en[0], en_err[0]], "closure_bulk_dissipation": [en[1], en_err[1]],
              "closure_wall_loss": [en[2], en_err[2]], "dem_work_even_frames": [en[3], en_err[3]],
              "dem_work_odd_frames": [en[4], en_err[4]], "solution_budget": solution_budget(case_dir)}
    return {"agreement": agreement(dem, sol, floor), "pressure": chk, "energy": energy, "load": os.getloadavg()[0]}


def solution_budget(case_dir: Path) -> dict:
    """The solution's own energy budget over its last period (work, dissipated, wall losses, floor)."""
    import h5py
    with h5py.File(case_dir / "solution_C.h5") as f:
        b = json.loads(f.attrs["stats_json"]).get("energy_budget", {})
    return {k: float(np.diff(v)[-1]) for k, v in b.items() if len(v) > 1}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case_dir", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    res = make_figure(a.case_dir, a.out)
    if a.json:
        a.json.write_text(json.dumps(res, indent=1, default=float))
    print(json.dumps({"agreement": res["agreement"], "energy": res["energy"]}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
