"""Roll significance against the number of DEM cycles averaged (docs/compare.md, "How many DEM cycles").

    python -m studies.dem_cycles.roll_convergence --particles RUN1/particles.h5 RUN2/particles.h5 --out OUT
        [--mark runs/default/CASE/fields.h5]      # adds a finished (seeds-combined) fields file to the figure

Per particles.h5 one coarse-graining pass (the case's grid and kernel, as `granconv cg`) that also keeps
every cycle's mean ρ, jx, jz. For N = 5 … all cycles after the transient, the mean and the cycle-to-cycle
standard error of the first N cycles (what `granconv cg` writes for a run of N cycles) go through the one
roll finder: significance |ψ|/σψ of the strongest counter-clockwise and clockwise extremum inside the
bed, the family-wise threshold k, and the rolls the finder reports. Writes OUT/roll_convergence.json (runs
already in it are not recomputed), OUT/dem_roll_convergence.png and OUT/fields_<run>.h5 (the full-length
fields, a check of the recording).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from coarse_grain import pipeline
from compare.comparison.rolls import find_rolls
from granconv.case import validate
from granconv.fields import FieldSet, read_fields
from granconv.units import Units

COUNTS = (5, 10, 15, 20, 30, 40, 50, 60, 80, 100, 130, 160, 200, 240, 280)


def per_cycle_means(particles: Path, out: Path) -> np.ndarray:
    """(cycles, 3, nz, nx) per-cycle means of ρ, jx, jz from one `run_cg` pass (which writes `out`)."""
    record = []

    class Recording(pipeline._Accumulator):
        def end_cycle(self):
            if self.cycle_n:
                record.append(self.cycle_sum[:3] / self.cycle_n)  # Q_BASE starts rho, jx, jz
            super().end_cycle()

    plain, pipeline._Accumulator = pipeline._Accumulator, Recording
    try:
        pipeline.run_cg(particles, out, force=True, progress=False)
    finally:
        pipeline._Accumulator = plain
    return np.stack(record)


def significance(fs: FieldSet, bed_height: float) -> dict:
    """Strongest ccw / cw extremum of ψ in the bed, in units of its σψ, and the roll finder's count."""
    rr = find_rolls(fs, bed_height=bed_height)
    inside = fs.grid.z[:, None] <= bed_height
    z = np.where(rr.psi_err > 0, rr.psi / np.where(rr.psi_err > 0, rr.psi_err, 1.0), 0.0)
    z = np.where(inside, z, 0.0)
    return {"ccw": float(z.max()), "cw": float(-z.min()), "k_sigma": float(rr.k_sigma),
            "rolls_in_bed": int(sum(r.in_bed for r in rr.rolls)),
            "senses": "".join("+" if r.sense == "ccw" else "-" for r in rr.rolls if r.in_bed)}


def curve(particles: Path, out: Path) -> dict:
    fields_path = out / f"fields_{particles.parent.name}.h5"
    cyc = per_cycle_means(particles, fields_path)
    full = read_fields(fields_path, "fields")
    assert np.allclose(cyc[:, 1].mean(axis=0), full.get("cycle_mean", "jx"), atol=1e-12)  # recording = cg
    case = validate(json.loads(full.attrs["case_json"]))
    bed = Units(case["drive"]["frequency_hz"]).length(case["derived"]["bed_height_mm"] * 1e-3)  # as compare
    rows = []
    for n in [c for c in COUNTS if c <= len(cyc)] + ([len(cyc)] if len(cyc) not in COUNTS else []):
        sub = cyc[:n]
        mean, se = sub.mean(axis=0), sub.std(axis=0, ddof=1) / np.sqrt(n)
        groups = {"cycle_mean": {"rho": mean[0], "jx": mean[1], "jz": mean[2],
                                 "jx_stderr": se[1], "jz_stderr": se[2]}}
        fs = FieldSet(full.path, full.grid, dict(full.attrs), groups)
        rows.append({"cycles": n, **significance(fs, bed)})
        print(f"{particles.parent.name}: N = {n:3d}  ccw {rows[-1]['ccw']:6.2f}  cw {rows[-1]['cw']:6.2f}  "
              f"k {rows[-1]['k_sigma']:.2f}  rolls {rows[-1]['senses']}", flush=True)
    return {"particles": str(particles), "bed_height": bed, "seed": case["run"]["seed"],
            "n_grains": int(full.attrs["n_grains"]), "rows": rows}


def marked_point(path: Path) -> dict:
    """Significance of the rolls in a finished fields.h5 (e.g. make run's seeds combined), at its cycle count."""
    fs = read_fields(path, "fields")
    case = validate(json.loads(fs.attrs["case_json"]))
    bed = Units(case["drive"]["frequency_hz"]).length(case["derived"]["bed_height_mm"] * 1e-3)
    seeds = json.loads(fs.attrs["seeds"]) if "seeds" in fs.attrs else [case["run"]["seed"]]
    return {"fields": str(path), "cycles": int(fs.attrs["n_cycles_used"]), "seeds": seeds,
            "cycles_per_seed": int(fs.attrs["n_cycles_used"]) // len(seeds), **significance(fs, bed)}


def figure(runs: list[dict], marks: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

    plt.rcParams.update({"font.size": 9.5, "axes.spines.top": False, "axes.spines.right": False})
    fig, (ax, strip) = plt.subplots(2, 1, figsize=(6.6, 5.0), sharex=True, constrained_layout=True,
                                    gridspec_kw={"height_ratios": [5, 1.1]})
    colours = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
    for i, (run, col) in enumerate(zip(runs, colours)):
        n = np.array([r["cycles"] for r in run["rows"]])
        ax.plot(n, [r["ccw"] for r in run["rows"]], "-o", ms=3.5, color=col,
                label=f"seed {run['seed']}: counter-clockwise roll")
        ax.plot(n, [r["cw"] for r in run["rows"]], "--s", ms=3.5, color=col, mfc="white",
                label=f"seed {run['seed']}: clockwise roll")
        found = np.array([len(set(r["senses"]) & {"+", "-"}) for r in run["rows"]])
        for count in (2, 1, 0):
            sel = found == count
            strip.plot(n[sel], np.full(sel.sum(), i), "o", ms=6, mfc=col if count == 2 else "white",
                       mec=col if count else "#bbbbbb", ls="")
    strip.set_yticks(range(len(runs)), [f"seed {r['seed']}" for r in runs])
    strip.set_ylim(-0.6, len(runs) - 0.4)
    strip.set_title("rolls the roll finder reports in the bed (filled: both of the pair; open: one; grey: none)",
                    fontsize=8.5, loc="left")
    strip.spines["left"].set_visible(False)
    strip.tick_params(axis="y", length=0)
    n = np.array([r["cycles"] for r in runs[0]["rows"]])
    ax.plot(n, [r["k_sigma"] for r in runs[0]["rows"]], ":", color="k", lw=1.2, label="threshold k (family-wise 99 %)")
    grow = np.sqrt(n / n[-1]) * max(runs[0]["rows"][-1]["ccw"], runs[0]["rows"][-1]["cw"])
    ax.plot(n, grow, color="grey", lw=0.8, alpha=0.6, label="∝ √N")
    for m in marks:
        lab = f"make run: seeds {', '.join(map(str, m['seeds']))} × {m['cycles_per_seed']} cycles, combined"
        ax.plot([m["cycles"]] * 2, [m["ccw"], m["cw"]], "*", ms=11, color="#ff7f0e", mec="k", mew=0.6, label=lab,
                ls="")
        both = set(m["senses"]) >= {"+", "-"}
        strip.plot([m["cycles"]], [len(runs) - 0.5], "*", ms=10, color="#ff7f0e" if both else "white", mec="k",
                   mew=0.6, clip_on=False)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(FixedLocator([2, 3, 4, 6, 8, 10, 15, 20, 30]))
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.set_ylim(1.8, None)
    strip.set_xlabel("DEM cycles averaged, N (after the transient; seeds combined: their sum)")
    ax.set_ylabel("roll significance |ψ| / σ_ψ at the centre")
    ax.set_title(f"Roll significance vs cycles averaged ({runs[0]['n_grains']} grains, square bed, Γ = 3)",
                 fontsize=10)
    ax.grid(alpha=0.25, which="both")
    ax.legend(frameon=False, fontsize=7.6, loc="upper left")
    fig.savefig(path, dpi=150, facecolor="white")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--particles", nargs="*", default=[], help="particles.h5 of long DEM runs")
    p.add_argument("--mark", nargs="*", default=[], help="finished fields.h5 to mark (e.g. make run's, seeds combined)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    data = out / "roll_convergence.json"
    old = json.loads(data.read_text()) if data.is_file() else {"runs": [], "marks": []}
    done = {r["particles"] for r in old["runs"]}
    runs = old["runs"] + [curve(Path(x), out) for x in a.particles if str(Path(x)) not in done]
    marks = [marked_point(Path(x)) for x in a.mark] or old["marks"]
    data.write_text(json.dumps({"runs": runs, "marks": marks}, indent=1))
    figure(runs, marks, out / "dem_roll_convergence.png")


if __name__ == "__main__":
    main()
