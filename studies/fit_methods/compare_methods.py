"""Three fit methods on the same DEM fields: constitutive, equation (momentum residual), forward.

    PYTHONPATH=. python studies/fit_methods/compare_methods.py CASE.toml FIELDS.h5 [MORE.h5 ...] \\
        --json docs/bench/fit_methods_dem.json --figure docs/figures/compare_fit_methods_dem.png

Writes the results JSON (--json) and the figure (--figure), nowhere else: the measured
pressure against density with the fitted laws, T(φ), b(φ) and the fraction of variance explained
per phase bin, the pressure relation's residual map, and each method's misfit and CPU cost.
The forward fit is attempted on the case grid and recorded as not run when the solver refuses it.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from granconv.artifacts import write_json_atomic
from granconv.case import load_case
from granconv.errors import InputError
from granconv.fields import read_fields

from compare.fit.common import case_value, default_free
from compare.fit.constitutive import fit_constitutive
from compare.fit.equation import fit_equation

FREE = {"A": ("T", "R", "b"), "B": default_free("B")}


def forward_attempt(fs, case, model, free, start):
    from compare.fit.forward import default_forward, fit_forward
    c = case["continuum"]
    t0 = time.process_time()
    try:
        fw = fit_forward(fs, case, model, free, start, forward=default_forward(model, nx=c["nx"], nz=c["nz"]),
                         grid_note=f"{c['nx']}x{c['nz']}", fallback=start, max_nfev=10, n_boot=0)
        return fw.to_dict()
    except InputError as e:
        return {"method": "forward", "params": {}, "converged": False, "message": f"not run: {e}",
                "cpu_time_s": time.process_time() - t0, "misfit": None}


def run(case_path, paths) -> dict:
    case = load_case(case_path)
    fss = [read_fields(p) for p in paths]
    out = {"case": str(case_path), "fields": [str(p) for p in paths], "models": {}}
    for model in ("A", "B"):
        free = FREE[model]
        res = {}
        eq = fit_equation(fss[0], case, model, tuple(n for n in free if n != "b"))
        res["equation"] = eq.to_dict()
        maps = Path(paths[0]).with_name(f"fit_{model}_constitutive_maps.h5")
        res["constitutive_seed1"] = fit_constitutive(fss[:1], case, model, free, maps_path=maps).to_dict()
        if len(fss) > 1:
            res["constitutive_all_seeds"] = fit_constitutive(fss, case, model, free).to_dict()
        start = {n: case_value(case, model, n) for n in free if n != "b"}
        res["forward"] = forward_attempt(fss[0], case, model, tuple(start), start)
        out["models"][model] = res
        print(model, json.dumps({k: (v["params"], v["converged"], v["message"][:200]) for k, v in res.items()},
                                default=str), flush=True)
    return out


def _pressure_panel(ax, fs, fit):
    rho = np.asarray(fs.get("cycle_mean", "rho"))
    p = np.asarray(fs.get("cycle_mean", "p"))
    share = np.asarray(fs.get("cycle_mean", "p_c")) / np.where(p > 0, p, np.nan)
    m = rho >= 0.01
    sc = ax.scatter(rho[m], p[m], c=share[m], s=6, cmap="viridis", vmin=0.5, vmax=1.0)
    r = np.linspace(0.01, rho.max(), 200)
    ex = fit["extra"]
    T, b = fit["params"]["T"]["value"], fit["params"]["b"]["value"]
    ax.plot(r, T * r / (1 - b * r), "r-", lw=1.2, label=f"all phase bins (1/σ weights): T = {T:.3g}, b = {b:.3g}")
    cm = ex["pressure_cycle_mean"]
    ax.plot(r, cm["T"] * r / (1 - cm["b"] * r), "k--", lw=1.2,
            label=f"cycle mean: T = {cm['T']:.3g}, b = {cm['b']:.3g} (FVE {cm['fve']:.2f})")
    b0 = ex["pressure_with_b_0"]
    ax.plot(r, b0["T"] * r, "b:", lw=1.2, label=f"b = 0: T = {b0['T']:.3g} (FVE {b0['fve']:.2f})")
    ax.set_ylim(0, np.nanmax(p[m]) * 1.1)
    ax.set_xlabel("cycle-mean solid fraction ρ")
    ax.set_ylabel("cycle-mean total pressure p")
    ax.legend(fontsize=7, loc="upper left")
    ax.figure.colorbar(sc, ax=ax, label="contact share p_c / p")
    ax.set_title("model A pressure law against the measured stress", fontsize=9)


def _phase_panel(ax, fit):
    rel = fit["extra"]["relations"]
    pp = rel["pressure"]["per_phase"]
    k = [q["phase_bin"] for q in pp if "theta" in q]
    n = len(pp)
    phase = 2 * np.pi * np.array(k) / n
    ax.plot(phase, [q["fve"] for q in pp if "theta" in q], "o-", label="pressure law (T, b per bin)")
    dp = rel["deviatoric"]["per_phase"]
    ax.plot(phase, [q["fve"] for q in dp if "theta" in q], "s-", label="deviatoric law (1/R per bin)")
    ax.axhline(0.5, color="grey", ls="--", lw=0.8)
    ax2 = ax.twinx()
    ax2.semilogy(phase, [max(q["theta"][0], 1e-3) for q in pp if "theta" in q], "r^:", label="T per bin")
    ax2.set_ylabel("T per phase bin (red)", color="r")
    ax.set_xlabel("phase ωt (rad)")
    ax.set_ylabel("fraction of variance explained")
    ax.set_ylim(-0.2, 1.05)
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title("per phase bin: where the laws hold in the cycle", fontsize=9)


def _cost_panel(ax, res):
    """Explained fraction of every relation (constitutive) and of the momentum balance (equation), with CPU cost."""
    rows = []
    for model, r in res["models"].items():
        for name, m in r.items():
            if name == "forward":
                rows.append((f"{model} forward", np.nan, m.get("cpu_time_s"), "not run: grid " + m["message"].split("allowed: ")[-1][:-1]))
            elif name == "equation":
                rows.append((f"{model} equation (momentum residual)", 1 - m["misfit"], m["cpu_time_s"], ""))
            else:
                for rel, v in m["extra"]["relations"].items():
                    rows.append((f"{model} {name.replace('constitutive_', 'constit. ').replace('_', ' ')}: {rel}",
                                 v["fve"], m["cpu_time_s"], ""))
    y = np.arange(len(rows))[::-1]
    for yi, (lab, f, cost, note) in zip(y, rows):
        col = "#1f77b4" if "constit" in lab else ("#ff7f0e" if "equation" in lab else "#999999")
        if np.isfinite(f):
            ax.barh(yi, max(f, -0.45), color=col)
        txt = (f"{f:.2f}" if np.isfinite(f) else note) + (f"   ({cost:.1f} s CPU)" if cost else "")
        ax.text(0.52, yi, txt, va="center", fontsize=6.5)
    ax.set_yticks(y, [r[0] for r in rows], fontsize=6.5)
    ax.axvline(0.5, color="grey", ls="--", lw=0.8)
    ax.axvline(0.0, color="black", lw=0.5)
    ax.set_xlim(-0.5, 1.0)
    ax.set_xlabel("fraction of variance explained (bars clipped at −0.45)")
    ax.set_title("each method on the same fields: explained fraction and cost", fontsize=9)


def plot(res, fs, path):
    import matplotlib
    matplotlib.use("Agg")
    import h5py
    import matplotlib.pyplot as plt
    fit = res["models"]["A"]["constitutive_seed1"]
    fig, axes = plt.subplots(1, 4, figsize=(21, 4.8), constrained_layout=True,
                             gridspec_kw={"width_ratios": [1.1, 1.0, 0.8, 1.3]})
    _pressure_panel(axes[0], fs, fit)
    _phase_panel(axes[1], fit)
    with h5py.File(fit["extra"]["residual_maps"]) as f:
        rel = f["cycle_mean/pressure_resid_rel"][()]
        width, height = float(f["grid"].attrs["width"]), float(f["grid"].attrs["height"])
    im = axes[2].imshow(rel, origin="lower", vmin=0, vmax=1, extent=[0, width, 0, height], cmap="magma")
    fig.colorbar(im, ax=axes[2], label="rms residual / rms p per cell")
    axes[2].set_title("pressure law: residual map (all phase bins)", fontsize=9)
    axes[2].set_xlabel("x")
    axes[2].set_ylabel("z")
    _cost_panel(axes[3], res)
    fig.suptitle("Default DEM case (Γ = 3, 25 Hz, 761 grains): constitutive fits from the total stress against "
                 "the momentum-residual fit", fontsize=10)
    fig.savefig(path, dpi=130, facecolor="white")
    plt.close(fig)


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python studies/fit_methods/compare_methods.py", description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", help="case TOML of the DEM runs")
    ap.add_argument("fields", nargs="*", help="fields.h5 of the runs (seeds)")
    ap.add_argument("--json", required=True, help="results JSON (e.g. docs/bench/fit_methods_dem.json)")
    ap.add_argument("--figure", required=True, help="figure PNG (e.g. docs/figures/compare_fit_methods_dem.png)")
    ap.add_argument("--plot-only", action="store_true", help="redraw the figure from the stored --json results")
    a = ap.parse_args(argv)
    out = Path(a.json)
    if a.plot_only:
        res = json.loads(out.read_text())
        plot(res, read_fields(res["fields"][0]), Path(a.figure))
        return 0
    if not a.case or not a.fields:
        ap.error("give CASE.toml and at least one FIELDS.h5 (or --plot-only)")
    res = run(a.case, a.fields)
    write_json_atomic(out, res)
    plot(res, read_fields(a.fields[0]), Path(a.figure))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
