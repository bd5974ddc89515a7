"""Continuum solver benchmark (`make bench`): speeds side by side, speed vs accuracy, stability map.

Writes docs/bench/continuum.json, docs/figures/continuum_speed_accuracy.png and
docs/figures/continuum_stability_map.png. Everything is measured in this one run;
nothing here asserts a timing.
"""
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from granconv.case import load_case
from granconv.errors import SolverBlowUp
from granconv.fields import Grid

from continuum.api import solve_case
from continuum.fv.initial import initial_state
from continuum.fv.integrators import make_integrator
from continuum.models import get_model
from continuum.fv.timeloop import integrate
from continuum.fv.scheme import Scheme

from .conftest import EXAMPLES

ROOT = Path(__file__).resolve().parent.parent
REF = EXAMPLES / "paper_reference.toml"
OUT_JSON = ROOT / "docs/bench/continuum.json"
FIG = ROOT / "docs/figures"
pytestmark = pytest.mark.bench


def _best(f, reps=5, inner=None):
    """Best-of-reps wall time per call of f (seconds)."""
    f()
    if inner is None:
        t0 = time.perf_counter()
        f()
        inner = max(1, int(0.05 / max(time.perf_counter() - t0, 1e-7)))
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(inner):
            f()
        best = min(best, (time.perf_counter() - t0) / inner)
    return best


def memory_bandwidth() -> float:
    """Copy bandwidth (bytes read + written per second) of a 64 MB numpy copy."""
    a = np.random.rand(8 * 1024 * 1024)
    b = np.empty_like(a)
    t = _best(lambda: np.copyto(b, a), reps=7, inner=3)
    return 2 * a.nbytes / t


def kernel_speeds(case, bw, rounds=4):
    """RHS evaluations (hyperbolic + viscous) per second: numba vs numpy vs bandwidth bound.

    The two backends are timed alternately, `rounds` times, keeping each one's best, so a
    burst of load from other jobs on the shared machine does not land on one side only.
    """
    rows = []
    for n in (64, 256, 512):
        calls = {}
        for backend in ("numba", "numpy"):
            m = get_model("A", case)
            grid = Grid(10.0, 10.0, n, n)
            sch = Scheme(m, grid, backend=backend)
            U = initial_state(m, grid, 0.36, 0.05)
            U[1] += 0.1 * U[0] * np.sin(np.linspace(0, 6, n))[None, :]
            out = np.zeros_like(U)
            calls[backend] = (lambda sch=sch, U=U, out=out: sch.rhs(U, 1.0, out, True))
        best = {b: math.inf for b in calls}
        for _ in range(rounds):
            for b, f in calls.items():
                best[b] = min(best[b], _best(f, reps=2))
        sp = {b: n * n / t for b, t in best.items()}
        # minimal traffic of one RHS: read U (3 doubles) + write dU/dt (3 doubles) per cell
        bound = bw / 48.0
        rows.append({"n": n, "cells": n * n, "numba_cell_updates_per_s": sp["numba"],
                     "numpy_cell_updates_per_s": sp["numpy"], "bandwidth_bound_cell_updates_per_s": bound,
                     "numba_over_numpy": sp["numba"] / sp["numpy"], "bound_over_numba": bound / sp["numba"]})
    return rows


def step_speeds(case):
    """Whole time steps (cells × steps per second) for both integrators and backends, 64²."""
    rows = []
    for integ in ("explicit", "imex"):
        for backend in ("numba", "numpy"):
            sol = solve_case(case, "A", nx=64, nz=64, cycles=1, average_cycles=1, integrator=integ,
                             backend=backend, overrides={"continuum.phase_bins": 8})
            s = sol.stats
            rows.append({"integrator": integ, "backend": backend, "steps": s["steps"], "wall_s": s["wall_s"],
                         "cell_steps_per_s": s["cell_updates"] / s["wall_s"]})
    return rows


def speed_accuracy(case):
    """Error against the finest run (192², explicit) vs wall time, first cycle of the paper case at Γ = 1.2."""
    kw = dict(cycles=1, average_cycles=1, overrides={"continuum.phase_bins": 16})
    ref = solve_case(case, "A", nx=192, nz=192, integrator="explicit", **kw)

    def restrict(f, n):
        k = f.shape[-1] // n
        s = f.shape[:-2] + (n, k, n, k)
        return f.reshape(s).mean(axis=(-1, -3))

    rows = []
    for integ in ("explicit", "imex"):
        for n in (24, 48, 96):
            for cfl in ((0.4,) if integ == "explicit" else (0.4, 0.8)):
                o = dict(kw["overrides"], **{"continuum.cfl": cfl})
                sol = solve_case(case, "A", nx=n, nz=n, integrator=integ, cycles=1, average_cycles=1, overrides=o)
                err = {}
                for var in ("rho", "jz", "jx"):
                    r = restrict(ref.phase[var], n)
                    err[var] = float(np.mean(np.abs(sol.phase[var] - r)) / np.mean(np.abs(ref.phase[var])))
                psi_r = float(np.max(np.abs(ref.cycle_mean["psi"])))
                rows.append({"integrator": integ, "n": n, "cfl": cfl, "wall_s": sol.stats["wall_s"],
                             "steps": sol.stats["steps"], "err_rho": err["rho"], "err_jz": err["jz"],
                             "err_jx": err["jx"],
                             "circulation": float(np.max(np.abs(sol.cycle_mean["psi"]))), "circulation_ref": psi_r})
    return rows, {"n": 192, "wall_s": ref.stats["wall_s"], "steps": ref.stats["steps"]}


def largest_stable_dt(case, integrator, n=24, cycles=1.0, lo=1e-3, hi=0.3, iters=6):
    """Bisection (in log dt) for the largest fixed step that survives `cycles` without blow-up."""
    m = get_model("A", case)
    grid = Grid(case["derived"]["continuum_width"], case["derived"]["continuum_height"], n, n)
    sch = Scheme(m, grid)
    st = make_integrator(integrator, sch)
    U0 = initial_state(m, grid, case["derived"]["mean_density"])

    def stable(dt):
        try:
            r = integrate(sch, st, U0, cycles=cycles, average_cycles=0, phase_bins=4, dt_fixed=dt, cfl_hard=math.inf)
        except SolverBlowUp as e:
            return False, str(e)
        v = np.max(np.abs(r.U[1:] / r.U[0]))
        return bool(v < 50.0), f"max|v| = {v:.3g}"

    ok, _ = stable(lo)
    if not ok:
        return None, "unstable at the smallest step"
    why = ""
    for _ in range(iters):
        mid = math.sqrt(lo * hi)
        ok, msg = stable(mid)
        if ok:
            lo = mid
        else:
            hi, why = mid, msg
    return lo, why


def stability_map(case):
    from continuum.api import apply_overrides
    rows = []
    rho_top = None
    scans = [("T", "continuum.T", [2.0, 5.0, 10.0, 20.0, 50.0]),
             ("R", "continuum.R", [0.1, 0.3, 1.0, 3.0, 10.0, 100.0]),
             ("gamma", "drive.gamma", [0.0, 1.2, 3.0, 6.0]),
             ("b_rho_max", "continuum.b", [0.0, 0.5, 0.8, 0.9, 0.95])]
    for label, key, vals in scans:
        for v in vals:
            val = v
            if label == "b_rho_max":  # b chosen so that b·ρ_max(initial) = v
                if rho_top is None:
                    m0 = get_model("A", case)
                    g0 = Grid(case["derived"]["continuum_width"], case["derived"]["continuum_height"], 24, 24)
                    rho_top = float(initial_state(m0, g0, case["derived"]["mean_density"])[0].max())
                val = v / rho_top
            c = apply_overrides(case, {key: val})
            for integ in ("explicit", "imex"):
                dt, why = largest_stable_dt(c, integ)
                rows.append({"param": label, "value": v, "integrator": integ, "dt_max": dt, "failure": why})
    return rows


def plot_speed_accuracy(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for integ, cfl, mk in (("explicit", 0.4, "o-"), ("imex", 0.4, "s-"), ("imex", 0.8, "^-")):
        sel = [r for r in rows if r["integrator"] == integ and r["cfl"] == cfl]
        for a, var in zip(ax, ("err_rho", "err_jz")):
            a.loglog([r["wall_s"] for r in sel], [r[var] for r in sel], mk, label=f"{integ}, cfl {cfl}")
            for r in sel:
                a.annotate(f"{r['n']}²", (r["wall_s"], r[var]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    for a, var in zip(ax, ("rho", "jz")):
        a.set_xlabel("wall time [s] (1 cycle, 1 core, shared machine)")
        a.set_ylabel(f"relative L1 error of phase-resolved {var} vs 192²")
        a.legend(fontsize=8)
        a.grid(True, which="both", alpha=0.3)
    fig.suptitle("Model A, paper case (T = R = 10, L = 10, Γ = 1.2): speed vs accuracy")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_stability_map(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    params = ["T", "R", "gamma", "b_rho_max"]
    names = {"T": "T", "R": "R", "gamma": "Γ", "b_rho_max": "b·ρmax (initial)"}
    fig, ax = plt.subplots(1, 4, figsize=(15, 3.8))
    for a, p in zip(ax, params):
        for integ, mk in (("explicit", "o-"), ("imex", "s-")):
            sel = [r for r in rows if r["param"] == p and r["integrator"] == integ]
            x = [r["value"] for r in sel]
            y = [r["dt_max"] if r["dt_max"] else np.nan for r in sel]
            a.plot(x, y, mk, label=integ)
            for xi, yi, r in zip(x, y, sel):  # how the first unstable step failed
                f = r["failure"]
                code = ("ρ≤0" if "rho <= 0" in f else "ρ≥1/b" if "1/b" in f else "NaN" if "NaN" in f
                        else "CFL" if "CFL" in f else "|v|" if "max|v|" in f else "")
                a.annotate(code, (xi, yi), fontsize=6, xytext=(2, -9 if integ == "explicit" else 4),
                           textcoords="offset points")
        a.set_yscale("log")
        if p in ("T", "R"):
            a.set_xscale("log")
            vals = sorted({r["value"] for r in rows if r["param"] == p})
            a.set_xticks(vals, [f"{v:g}" for v in vals])
            a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        a.set_xlabel(names[p])
        a.set_ylabel("largest stable fixed dt (24², 1 cycle)")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Stability map: largest stable fixed step per integrator (others at the paper case); "
                 "labels: how the first unstable step failed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def test_bench_continuum():
    case = load_case(REF)
    t0 = time.perf_counter()
    bw = memory_bandwidth()
    kern = kernel_speeds(case, bw)
    steps = step_speeds(case)
    sa, sa_ref = speed_accuracy(case)
    smap = stability_map(case)
    res = {"machine": {"cpu_count": os.cpu_count(), "copy_bandwidth_GB_s": bw / 1e9,
                       "note": "2 cores shared with other jobs; best-of-N timings"},
           "kernel": kern, "steps_64": steps, "speed_accuracy": sa, "speed_accuracy_ref": sa_ref,
           "stability_map": smap, "bench_wall_s": time.perf_counter() - t0}
    OUT_JSON.parent.mkdir(parents=True, exist_ok=True)
    OUT_JSON.write_text(json.dumps(res, indent=2) + "\n")
    FIG.mkdir(parents=True, exist_ok=True)
    plot_speed_accuracy(sa, FIG / "continuum_speed_accuracy.png")
    plot_stability_map(smap, FIG / "continuum_stability_map.png")
    print(json.dumps({"bandwidth_GB_s": bw / 1e9, "kernel": kern, "steps_64": steps}, indent=1))
    for r in sa:
        print(r)
    for r in smap:
        print(r)
