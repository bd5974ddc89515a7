"""Fit accuracy against cost: twin experiments with the real solver, both methods side by side.

`python -m compare.fit.twin [--quick]` writes docs/bench/fit.json and
docs/figures/compare_fit_accuracy_cost.png. Twins: fields made by continuum.api.solve_case
with known coefficients on a reference grid, optionally with DEM-like noise (Gaussian,
σ = a fraction of each field's rms, recorded as *_stderr). Each is fitted back by method 1
(equation-based) and by method 2 (forward) on the reference grid and on a coarser grid;
recorded per fit: wall time, relative parameter errors, misfit, convergence, solver calls.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from granconv.artifacts import atomic_h5, write_json_atomic
from granconv.case import case_config, validate
from granconv.fields import read_fields, write_grid, write_var

from continuum.models import case_keys, declaration
from continuum.models.base import parameter_values

from compare.fit.constitutive import fit_constitutive, model_stress
from compare.fit.equation import fit_equation
from compare.fit.forward import default_forward, fit_forward

ROOT = Path(__file__).resolve().parents[2]
U5 = 9.81 / (2 * np.pi * 5.0) ** 2 * 1000  # one paper length unit at 5 Hz, mm


def bench_case(model: str, n: int, truth: dict, gamma=1.2, L=4.0, cycles=4) -> dict:
    raw = {"name": f"twin{model}", "drive": {"gamma": gamma, "frequency_hz": 5.0},
           "box": {"width_mm": L * U5, "height_mm": L * U5, "gap_mm": 1.2},
           "grains": {"diameter_mm": 1.0}, "fill": {"layers": 10.0},
           "continuum": {"T": 10.0, "R": 1.0, "mean_density": 0.3, "nx": n, "nz": n, "cycles": cycles,
                         "average_cycles": 2, "converge": "off"},
           "model_b": {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0, "rho_c": 0.6, "beta": 0.5}}
    keys = case_keys(model)
    for k, v in truth.items():
        sec, key = keys[k].split(".")
        raw.setdefault(sec, {})[key] = v
    return validate(raw)


def dem_like_phase(sol) -> dict:
    """The solution's phase-resolved fields sampled as a DEM run's are (the state at 2πk/N); the
    bin means for a solution written before those samples existed."""
    return sol.phase_sample or sol.phase


def twin_file(path, case, model, noise=0.0, seed=0, *, sol=None, dem_like: bool = False):
    """Solver fields with known coefficients as a fields file, optionally with DEM-like noise.

    The equation and forward twins keep the bin means (docs/compare.md, "Twin experiments");
    `dem_like` samples the phases as a DEM run's are (`dem_like_phase`). `sol` reuses a solution
    already made for `case`."""
    from continuum.api import solve_case
    sol = sol if sol is not None else solve_case(case, model)
    phase = dem_like_phase(sol) if dem_like else sol.phase
    rng = np.random.default_rng(seed)
    with atomic_h5(path, input_hash=f"twin-{model}-{noise}", case=case_config(case), stage="solve") as f:
        write_grid(f, sol.grid)
        for name in ("rho", "jx", "jz"):
            a = np.asarray(sol.cycle_mean[name], float)
            err = None
            if noise:
                pa = np.asarray(phase[name], float)
                s = noise * float(np.sqrt(np.mean(pa**2))) / np.sqrt(pa.shape[0])
                err = np.full(a.shape, s)
                a = a + s * rng.standard_normal(a.shape)
            write_var(f, "cycle_mean", name, a, stderr=err)
        ph = phase["phase"]
        for name in ("rho", "vx", "vz", "jx", "jz"):
            a = np.asarray(phase[name], float)
            err = None
            if noise:
                s = noise * float(np.sqrt(np.nanmean(a**2)))
                err = np.full(a.shape, s)
                a = a + s * rng.standard_normal(a.shape)
            write_var(f, "phase", name, a, stderr=err, phase=ph)
    return read_fields(path)


def twin_stress(sol, case, model) -> dict:
    """The twin's stress per phase from the model's own constitutive law on the solution's (ρ, v).

    The solver carries no stress (and no contacts): Π = P(ρ) I − η[(∇v + ∇vᵀ) + (χ − 1)∇·v I],
    P = Tρ/(1 − bρ), η = ρ/R (model A) or P = c0²ρ, η = ρμ, χ = 0 (model B); the same law the
    constitutive fit assumes, so this tests the estimator (masks, weights, strain rates, the
    profile over b, bootstrap), not the solver. τ is the exception: it comes from the solution's
    own momentum balance with this stress (compare.fit.constitutive.stress_balance).
    """
    phase = dem_like_phase(sol)
    rho = np.asarray(phase["rho"], float)
    vx, vz = (np.nan_to_num(np.asarray(phase[n], float)) for n in ("vx", "vz"))
    decl = declaration(model)
    values = parameter_values(decl, case)
    P = decl.eos(np.ascontiguousarray(rho), decl.eos_parameters(values))[0]  # the model's own law
    visc, chi = decl.viscosity(values)
    st = model_stress(rho, vx, vz, sol.grid, P, visc, chi)
    st["p"] = 0.5 * (st["sigma_xx"] + st["sigma_zz"])
    return st


def constitutive_twin_file(path, case, model, noise=0.0, seed=0):
    """Solver fields plus the twin stress (phase and cycle mean), optionally with noise on every field."""
    from continuum.api import solve_case
    sol = solve_case(case, model)
    st = twin_stress(sol, case, model)
    rng = np.random.default_rng(seed)

    def noisy(a):
        if not noise:
            return a, None
        s = noise * float(np.sqrt(np.nanmean(a**2)))
        return a + s * rng.standard_normal(a.shape), np.full(a.shape, s)
    with atomic_h5(path, input_hash=f"twin-constitutive-{model}-{noise}", case=case_config(case), stage="solve") as f:
        write_grid(f, sol.grid)
        for name in ("rho", "jx", "jz"):
            write_var(f, "cycle_mean", name, np.asarray(sol.cycle_mean[name], float))
        phase = dem_like_phase(sol)
        ph = phase["phase"]
        fields = {n: np.asarray(phase[n], float) for n in ("rho", "vx", "vz")}
        for name, a in list(fields.items()) + list(st.items()):
            a, err = noisy(a) if name != "rho" else (a, None)
            write_var(f, "phase", name, a, stderr=err, phase=ph)
            if name in st:
                write_var(f, "cycle_mean", name, a.mean(axis=0))
    return read_fields(path)


def constitutive_runs(n_ref: int, noises) -> list[dict]:
    """The constitutive route on twins of both models: relative errors of every coefficient, cost."""
    truths = [("A", {"T": 10.0, "R": 1.0, "b": 0.5, "chi": 0.5}), ("B", {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0})]
    runs = []
    tmp = Path(tempfile.mkdtemp())
    for model, truth in truths:
        case = bench_case(model, n_ref, truth)
        prior = bench_case(model, n_ref, {k: v * (0.7 if i % 2 == 0 else 1.5) for i, (k, v) in enumerate(truth.items())})
        for noise in noises:
            fs = constitutive_twin_file(tmp / f"c{model}{noise}.h5", case, model, noise)
            r = fit_constitutive([fs], prior, model, tuple(truth), n_boot=50)
            runs.append({"model": model, "noise": noise, "method": "constitutive", "grid": n_ref,
                         "wall_s": r.wall_time_s, "cpu_s": r.cpu_time_s, "rel_err": _rel_err(r.values, truth),
                         "values": r.values, "stderr": r.stderr, "stderr_bootstrap": r.stderr_bootstrap,
                         "fve": {k: v["fve"] for k, v in r.extra["relations"].items()},
                         "converged": r.converged, "message": r.message})
            print(json.dumps(runs[-1]), flush=True)
    return runs


def _rel_err(values, truth):
    return {n: abs(values[n] / t - 1) for n, t in truth.items()}


def run(quick=False) -> dict:
    setups = [("A", {"T": 10.0, "R": 1.0}), ("B", {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0})]
    n_ref, n_coarse = (12, 8) if quick else (20, 10)
    noises = (0.0,) if quick else (0.0, 0.02)
    out = {"n_ref": n_ref, "n_coarse": n_coarse, "runs": []}
    tmp = Path(tempfile.mkdtemp())
    for model, truth in setups:
        prior_vals = {k: v * (0.7 if i % 2 == 0 else 1.5) for i, (k, v) in enumerate(truth.items())}
        for noise in noises:
            case = bench_case(model, n_ref, truth)
            t0 = time.perf_counter()
            fs = twin_file(tmp / f"{model}{noise}.h5", case, model, noise)
            t_twin = time.perf_counter() - t0
            prior = bench_case(model, n_ref, prior_vals)
            free = tuple(truth)
            eq = fit_equation(fs, prior, model, free)
            out["runs"].append({"model": model, "noise": noise, "method": "equation", "grid": n_ref,
                                "wall_s": eq.wall_time_s, "cpu_s": eq.cpu_time_s, "rel_err": _rel_err(eq.values, truth),
                                "values": eq.values, "stderr": eq.stderr, "stderr_bootstrap": eq.stderr_bootstrap,
                                "converged": eq.converged, "twin_solve_s": t_twin})
            for n in (n_coarse, n_ref):
                start = eq.values if eq.converged else prior_vals
                fw = fit_forward(fs, prior, model, free, start, forward=default_forward(model, nx=n, nz=n),
                                 grid_note=f"{n}x{n}", fallback=prior_vals)
                out["runs"].append({"model": model, "noise": noise, "method": "forward", "grid": n,
                                    "wall_s": fw.wall_time_s, "cpu_s": fw.cpu_time_s, "rel_err": _rel_err(fw.values, truth),
                                    "values": fw.values, "stderr": fw.stderr,
                                    "stderr_bootstrap": fw.stderr_bootstrap, "converged": fw.converged,
                                    "solver_calls": fw.extra["solver_calls"], "misfit": fw.misfit})
                print(json.dumps(out["runs"][-1]), flush=True)
    out["runs"] += constitutive_runs(n_ref, noises)
    return out


def plot(res: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401
    plt.rcParams.update({"font.size": 9.5, "axes.spines.top": False, "axes.spines.right": False})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3), constrained_layout=True, sharey=True)
    floor = 1e-8
    for ax, model in zip(axes, ("A", "B")):
        runs = [r for r in res["runs"] if r["model"] == model]
        for r in runs:
            err = max(max(r["rel_err"].values()), floor)
            mk = {"equation": "o", "constitutive": "^"}.get(r["method"], "s" if r["grid"] == res["n_ref"] else "D")
            col = "#1f77b4" if r["noise"] == 0 else "#d62728"
            cost = r.get("cpu_s") or r["wall_s"]
            ax.loglog(cost, err, mk, color=col, ms=8, mfc=col if r["converged"] else "white", mew=1.5)
            lab = (r["method"] if r["method"] != "forward" else f"forward {r['grid']}²") + \
                (f", noise {r['noise']:.0%}" if r["noise"] else "") + ("" if r["converged"] else " (not conv.)")
            dy = 1.6 if r["noise"] else 0.55
            ax.annotate(lab, (cost, err), textcoords="offset points", xytext=(7, 9 if r["noise"] else -12),
                        fontsize=8, color=col)
        ax.axhline(0.01, color="grey", ls="--", lw=0.8)
        ax.text(0.01, 0.012, "1 %", fontsize=8, color="grey", ha="left", va="bottom",
                transform=ax.get_yaxis_transform())
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.set_xlim(min((r.get("cpu_s") or r["wall_s"]) for r in runs) / 1.6,
                    max((r.get("cpu_s") or r["wall_s"]) for r in runs) * 2.2)
        ax.axhline(floor, color="grey", ls=":", lw=0.8)
        ax.set_title(f"model {model}: twin fitted back (truth on {res['n_ref']}² cells)")
        ax.set_xlabel("CPU time of the fit incl. its bootstrap [s]")
        ax.grid(alpha=0.25, which="both")
        ax.set_ylim(floor / 3, 100)
    axes[0].set_ylabel("largest relative parameter error (≤ 1e-8 drawn at 1e-8)")
    fig.suptitle("Fit accuracy against cost — circles: equation-based; triangles: constitutive (twin stress from the "
                 "model's law); squares: forward on the twin's grid;\ndiamonds: forward on a 2× coarser grid; "
                 "blue: noise-free, red: 2 % noise", fontsize=10)
    fig.savefig(path, dpi=140, bbox_inches="tight", facecolor="white")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small grids, no noise (for the bench test)")
    ap.add_argument("--out", default=str(ROOT / "docs"), help="docs directory (bench/fit.json, figures/...)")
    ap.add_argument("--constitutive-only", action="store_true",
                    help="only the constitutive twins (20² cells, 0 and 2 %% noise) → bench/fit_constitutive_twin.json")
    a = ap.parse_args(argv)
    if a.constitutive_only:
        runs = constitutive_runs(12 if a.quick else 20, (0.0,) if a.quick else (0.0, 0.02))
        write_json_atomic(Path(a.out) / "bench" / "fit_constitutive_twin.json", {"runs": runs})
        return 0
    res = run(a.quick)
    docs = Path(a.out)
    (docs / "bench").mkdir(parents=True, exist_ok=True)
    (docs / "figures").mkdir(parents=True, exist_ok=True)
    write_json_atomic(docs / "bench" / ("fit_quick.json" if a.quick else "fit.json"), res)
    plot(res, docs / "figures" / ("compare_fit_accuracy_cost_quick.png" if a.quick else "compare_fit_accuracy_cost.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
