"""DEM cost against accuracy: the roll metrics and fields of two stiffness/step settings, 2 seeds each.

    granconv sweep studies/dem_stiffness/sweep.toml --out runs/dem_stiffness --workers 2
    python -m studies.dem_stiffness.figures --runs runs/dem_stiffness --out OUT

For every setting: the per-seed roll metrics (the campaign's roll finder and flow profile), their
mean and seed-to-seed standard error, the LIGGGHTS CPU time per run; for the cheaper setting, the
difference from the reference setting in units of the combined standard error (|z| < 2: the change
is inside the seeds' own scatter), and the cycle-mean fields' difference against the seed-to-seed
difference of the reference (rel. L2 of ρ and of the mass flux). Writes OUT/dem_stiffness.json and
OUT/dem_stiffness.png (cost against the largest |z| and the field differences).
"""
from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

from granconv.case import load_case, units_of
from granconv.fields import read_fields
from compare.campaign.collect import dem_metrics_of
from compare.comparison.rolls import find_rolls

METRICS = ("circulation", "strongest_height_over_bed", "strongest_wall_distance_over_width",
           "mean_height_over_bed", "wall_layer_over_width", "centre_decay_over_d")
LOG_TIME = re.compile(r"LIGGGHTS ([0-9.]+) s")


def liggghts_seconds(seed_dir: Path) -> float:
    """LIGGGHTS wall time of the last completed DEM run of a seed (its dem.log line)."""
    times = LOG_TIME.findall((seed_dir / "logs" / "dem.log").read_text())
    return float(times[-1])


def significances(fs, case: dict) -> dict:
    """The roll finder's threshold and the largest |ψ|/σψ of a cw and a ccw candidate (kept or not)."""
    bed = min(units_of(case).length(case["derived"]["bed_height_mm"] * 1e-3), fs.grid.height)
    r = find_rolls(fs, bed_height=bed).to_dict()
    cands = r["rolls"] + r["rejected"]
    best = {sense: max((c["significance"] for c in cands if c["sense"] == sense), default=0.0)
            for sense in ("cw", "ccw")}
    return {"k_sigma": r["k_sigma"], "found": len(r["rolls"]), **best}


def setting_of(case_dir: Path) -> dict:
    """Per-seed metrics, fields and costs of one case directory (seed_K/ below it)."""
    seeds = sorted(case_dir.glob("seed_*/fields.h5"))
    cases = [load_case(f.parent / "case.toml") for f in seeds]
    field_sets = [read_fields(f) for f in seeds]
    return {"label": case_dir.name.split("-")[1], "dir": str(case_dir),
            "youngs_modulus_pa": cases[0]["grains"]["youngs_modulus_pa"],
            "timestep_fraction": cases[0]["run"]["timestep_fraction"],
            "liggghts_s": [liggghts_seconds(f.parent) for f in seeds],
            "metrics": [dem_metrics_of(f, c) for f, c in zip(seeds, cases)],
            "fields": [fs.groups["cycle_mean"] for fs in field_sets],
            "significance": [significances(fs, c) for fs, c in zip(field_sets, cases)]}


def mean_err(values) -> tuple[float, float]:
    v = np.array([x for x in values if x is not None], float)
    if v.size < 2:
        return (float(v.mean()) if v.size else float("nan")), float("nan")
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(v.size))


def rel_l2(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def field_differences(ref: dict, other: dict) -> dict:
    """rel. L2 of the seed-mean ρ and |j| of `other` against `ref`, and ref's own seed 1 vs seed 2."""
    def mean(s, k):
        return np.mean([f[k] for f in s["fields"]], axis=0)

    def flux(fs):
        return np.hypot(fs["jx"], fs["jz"])

    out = {}
    for name, get in (("rho", lambda f: f["rho"]), ("mass_flux", flux)):
        r = np.mean([get(f) for f in ref["fields"]], axis=0)
        o = np.mean([get(f) for f in other["fields"]], axis=0)
        seeds = [get(f) for f in ref["fields"]]
        out[name] = {"setting": rel_l2(o, r), "seed_to_seed_ref": rel_l2(seeds[1], seeds[0])}
    return out


def compare_settings(ref: dict, other: dict, metrics=METRICS) -> dict:
    """Each metric's mean ± seed error per setting and the z of their difference."""
    rows = {}
    for m in metrics:
        a, ea = mean_err(s.get(m) for s in ref["metrics"])
        b, eb = mean_err(s.get(m) for s in other["metrics"])
        z = (b - a) / np.hypot(ea, eb) if np.isfinite(ea) and np.isfinite(eb) and np.hypot(ea, eb) > 0 else float("nan")
        rows[m] = {"ref": [a, ea], "other": [b, eb], "z": float(z),
                   "rel": float((b - a) / a) if a else float("nan")}
    return rows


def plot(summary: dict, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
    ms = list(summary["metrics"])
    for i, m in enumerate(ms):
        r = summary["metrics"][m]
        ax0.errorbar([0 + 0.04 * i, 1 + 0.04 * i], [1.0, r["other"][0] / r["ref"][0]],
                     yerr=[r["ref"][1] / abs(r["ref"][0]), r["other"][1] / abs(r["ref"][0])],
                     marker="o", capsize=3, label=m.replace("_", " "))
    ax0.set_xticks([0, 1], [f"E = {summary['ref']['E']:.0e} Pa, dt = {summary['ref']['dt']} t_R",
                            f"E = {summary['other']['E']:.0e} Pa, dt = {summary['other']['dt']} t_R"])
    ax0.axhline(1.0, color="0.6", lw=0.8)
    ax0.set_ylabel("roll metric / reference (± seed-to-seed error)")
    ax0.legend(fontsize=7, loc="lower left")
    lines = [f"{k}: rolls found {' + '.join(str(x['found']) for x in v)}, |ψ|/σψ of the pair "
             + ", ".join(f"{x['cw']:.1f}/{x['ccw']:.1f}" for x in v) + f" (threshold {v[0]['k_sigma']:.1f})"
             for k, v in summary["significance"].items()]
    ax0.set_title("\n".join(lines), fontsize=7)
    cost = [np.mean(summary["ref"]["liggghts_s"]), np.mean(summary["other"]["liggghts_s"])]
    fd = summary["fields"]
    ax1.bar([0, 1, 2, 3], [fd["rho"]["setting"], fd["rho"]["seed_to_seed_ref"],
                           fd["mass_flux"]["setting"], fd["mass_flux"]["seed_to_seed_ref"]],
            color=["C1", "0.6", "C1", "0.6"])
    ax1.set_xticks([0, 1, 2, 3], ["ρ: settings", "ρ: seeds", "|j|: settings", "|j|: seeds"])
    ax1.set_ylabel("rel. L2 difference of the cycle-mean field")
    ax1.set_title(f"LIGGGHTS per run: {cost[0]:.0f} s → {cost[1]:.0f} s ({cost[0] / cost[1]:.2f}× cheaper)", fontsize=9)
    fig.savefig(out, dpi=150, metadata={"Software": None})
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args(argv)
    settings = {s["label"]: s for s in map(setting_of, sorted(p for p in a.runs.iterdir() if (p / "case.toml").is_file()))}
    ref, other = settings["stiff"], settings["soft"]
    summary = {"ref": {"E": ref["youngs_modulus_pa"], "dt": ref["timestep_fraction"], "liggghts_s": ref["liggghts_s"]},
               "other": {"E": other["youngs_modulus_pa"], "dt": other["timestep_fraction"], "liggghts_s": other["liggghts_s"]},
               "metrics": compare_settings(ref, other), "fields": field_differences(ref, other),
               "per_seed": {k: s["metrics"] for k, s in settings.items()},
               "significance": {k: s["significance"] for k, s in settings.items()}}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "dem_stiffness.json").write_text(json.dumps(summary, indent=1, default=float))
    plot(summary, a.out / "dem_stiffness.png")
    print(json.dumps({k: summary[k] for k in ("ref", "other", "fields")}, default=float))
    for m, r in summary["metrics"].items():
        print(f"{m:38s} ref {r['ref'][0]:.4g} ± {r['ref'][1]:.2g}  other {r['other'][0]:.4g} ± {r['other'][1]:.2g}  z {r['z']:+.2f}")


if __name__ == "__main__":
    main()
