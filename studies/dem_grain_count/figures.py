"""DEM cost against accuracy, the grain-count axis: make run's square bed with 1.5, 1 and 0.75 mm grains.

    granconv sweep studies/dem_grain_count/sweep.toml --out runs/dem_grain_count --workers 1
    python -m studies.dem_grain_count.figures --runs runs/dem_grain_count runs/dem_stiffness --out OUT

The d = 1 mm bed is the dem_stiffness study's "stiff" setting (the case's own); its "soft" setting is
ignored here. The reference is the finest bed (most grains). For every bed: the per-seed roll
metrics in box units (the centre decay length, which the roll finder gives in grain diameters, is
converted to a fraction of the width so that beds of other grains compare), their mean and seed-to-seed
error, the cost per run (grains × steps; LIGGGHTS wall times are recorded but depend on the load the
run shared), and against the reference the z of each metric's difference and the
cycle-mean fields' rel. L2 difference beside the reference's own seed-to-seed difference. The knee is
the cheapest bed whose metrics all lie within |z| < 2 of the reference. Writes OUT/dem_grain_count.json
and OUT/dem_grain_count.png.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import h5py
import numpy as np

from granconv.case import load_case
from studies.dem_stiffness.figures import METRICS, compare_settings, field_differences, setting_of

Z_OK = 2.0
BOX_METRICS = tuple("centre_decay_over_width" if m == "centre_decay_over_d" else m for m in METRICS)


def particle_steps(particles: Path) -> int:
    """Grains × LIGGGHTS steps (settling and vibration) of one run, from its particles.h5 record: the
    cost that does not depend on the load of the machine the run shared."""
    with h5py.File(particles, "r") as f:
        a = f.attrs
        return int(a["n_grains"]) * (int(a["vibration_start_step"]) + int(a["cycles"]) * int(a["steps_per_cycle"]))


def bed_of(case_dir: Path) -> dict:
    """setting_of plus the grain size and count; the decay length moved to box units."""
    s = setting_of(case_dir)
    case = load_case(next(case_dir.glob("seed_*/case.toml")))
    d_mm, w_mm = case["grains"]["diameter_mm"], case["box"]["width_mm"]
    for m in s["metrics"]:
        v = m.pop("centre_decay_over_d", None)
        m["centre_decay_over_width"] = None if v is None else v * d_mm / w_mm
    steps = [particle_steps(p) for p in sorted(case_dir.glob("seed_*/particles.h5"))]
    return {**s, "diameter_mm": d_mm, "n_grains": int(case["derived"]["n_grains"]),
            "width_over_d": w_mm / d_mm, "particle_steps": float(np.mean(steps))}


def beds(run_dirs: list[Path]) -> list[dict]:
    """Every case directory below the given sweep outputs, the soft-stiffness setting left out."""
    dirs = [p for r in run_dirs for p in sorted(r.iterdir()) if (p / "case.toml").is_file()]
    return sorted((bed_of(p) for p in dirs if "-soft-" not in p.name), key=lambda b: b["n_grains"])


def summarise(bs: list[dict]) -> dict:
    ref = bs[-1]
    rows = []
    for b in bs:
        cmp = compare_settings(ref, b, BOX_METRICS) if b is not ref else None
        zs = [abs(r["z"]) for r in cmp.values() if np.isfinite(r["z"])] if cmp else [0.0]
        rows.append({"label": b["label"], "diameter_mm": b["diameter_mm"], "n_grains": b["n_grains"],
                     "width_over_d": b["width_over_d"], "liggghts_s": b["liggghts_s"],
                     "liggghts_mean_s": float(np.mean(b["liggghts_s"])), "particle_steps": b["particle_steps"],
                     "metrics": cmp, "max_abs_z": float(max(zs)),
                     "fields": field_differences(ref, b) if b is not ref else None,
                     "significance": b["significance"], "per_seed": b["metrics"]})
    within = [r for r in rows if r["max_abs_z"] < Z_OK]
    knee = min(within, key=lambda r: r["particle_steps"])["label"]
    return {"reference": ref["label"], "z_ok": Z_OK, "knee": knee, "beds": rows}


def plot(summary: dict, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.6), constrained_layout=True,
                                   gridspec_kw={"width_ratios": [1.2, 1]})
    rows = summary["beds"]
    cost = [r["particle_steps"] for r in rows]
    for r, c in zip(rows, cost):
        ok = r["max_abs_z"] < summary["z_ok"]
        ax0.plot(c, r["max_abs_z"], "o" if ok else "x", color="C2" if ok else "C3", ms=8)
        tag = "\n(reference)" if r["label"] == summary["reference"] else ("\n← knee" if r["label"] == summary["knee"] else "")
        worst = max(r["metrics"].items(), key=lambda kv: abs(kv[1]["z"]) if np.isfinite(kv[1]["z"]) else -1)[0] \
            if r["metrics"] else None
        what = f"\nlargest: {worst.replace('_', ' ')}" if worst else ""
        ax0.annotate(f"d = {r['diameter_mm']:g} mm, {r['n_grains']} grains{tag}{what}", (c, r["max_abs_z"]),
                     textcoords="offset points", xytext=(-8, 6), ha="right", fontsize=8)
    ax0.axhline(summary["z_ok"], color="0.5", ls="--", lw=0.8)
    ax0.set_xscale("log")
    ax0.set_xlim(min(cost) / 2.5, max(cost) * 1.5)
    ax0.set_ylim(-0.5, max(r["max_abs_z"] for r in rows) * 1.25 + 0.5)
    ax0.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax0.set_xlabel("DEM cost per run: grains × LIGGGHTS steps")
    ax0.set_ylabel("largest |z| of a roll metric against the reference")
    ax0.set_title("roll metrics (box units) against the finest bed, seed-to-seed errors", fontsize=9)
    labels, vals, cols = [], [], []
    for r in rows[:-1]:
        for name in ("rho", "mass_flux"):
            labels.append(f"{'ρ' if name == 'rho' else '|j|'}, d = {r['diameter_mm']:g}")
            vals.append(r["fields"][name]["setting"])
            cols.append("C1")
    ref_seeds = rows[0]["fields"] if rows[0]["fields"] else None
    if ref_seeds:
        for name in ("rho", "mass_flux"):
            labels.append(f"{'ρ' if name == 'rho' else '|j|'}: reference seed 1 vs 2")
            vals.append(ref_seeds[name]["seed_to_seed_ref"])
            cols.append("0.6")
    ax1.barh(range(len(vals)), vals, color=cols)
    ax1.set_yticks(range(len(vals)), labels, fontsize=8)
    ax1.set_xlabel("rel. L2 difference of the cycle-mean field\n(orange: from the reference; grey: the reference's own seeds)")
    ax1.set_title(f"reference: d = {rows[-1]['diameter_mm']:g} mm ({rows[-1]['n_grains']} grains)", fontsize=9)
    fig.savefig(out, dpi=150, metadata={"Software": None})
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", required=True, type=Path, nargs="+")
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args(argv)
    summary = summarise(beds(a.runs))
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "dem_grain_count.json").write_text(json.dumps(summary, indent=1, default=float))
    plot(summary, a.out / "dem_grain_count.png")
    for r in summary["beds"]:
        print(f"{r['label']:8s} d {r['diameter_mm']:.2f} mm  {r['n_grains']:5d} grains  "
              f"{r['particle_steps']:.3g} particle-steps  LIGGGHTS {r['liggghts_mean_s']:.0f} s  "
              f"max|z| {r['max_abs_z']:.2f}")
        for m, v in (r["metrics"] or {}).items():
            print(f"    {m:36s} ref {v['ref'][0]:.4g} ± {v['ref'][1]:.2g}  this {v['other'][0]:.4g} ± "
                  f"{v['other'][1]:.2g}  z {v['z']:+.2f}")
    print("knee:", summary["knee"])


if __name__ == "__main__":
    main()
