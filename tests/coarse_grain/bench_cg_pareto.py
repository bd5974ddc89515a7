"""Coarse-graining cost against accuracy (make bench): kernel × width × grid on frames of a known flow.

Frames: 2018 grains (the paper_reference bed: a 49.7 d square box) drawn independently per frame
from a known solid fraction ν(z) (a bed of height 0.6 H with a tanh surface of width 2 d) and
moving with a known roll v = ∇×(ψ ŷ), ψ = U sin(πx/W) sin(πz/H) (U = 1), plus isotropic thermal
noise of 0.5 U per component. The exact ρ and v are known on every grid, so each setting's error
is its distance from the truth (kernel bias + particle noise + grid), not from another setting.
Cost: CPU time of the density + mass-flux deposit (3 fields) per frame, best of interleaved
repeats, one core. Writes docs/bench/cg_pareto.json and docs/figures/cg_speed_accuracy.png;
the knee is the cheapest setting whose error is within 1 % (absolute, of the exact field's
norm) of the most accurate setting, for ρ and v each.
"""
import json
import os
import time

import numpy as np
import pytest

from coarse_grain.kernels import Depositor
from granconv.fields import Grid

from tests.helpers.cli import ROOT

W = H = 10.0
D = W / 49.7
N = 2018
FRAMES = 200
KERNELS = {"lucy": (1.0, 1.5, 2.0, 3.0), "gaussian": (0.5, 0.75, 1.0, 1.5)}  # width w in d
GRIDS = (32, 64, 128)
THERMAL = 0.5
TOL = 0.01


def _nu(z):
    """Solid-fraction profile of the synthetic bed (its shape only: normalised below)."""
    return 0.5 * (1.0 - np.tanh((z - 0.6 * H) / (2.0 * D)))


def _velocity(x, z):
    k, m = np.pi / W, np.pi / H
    return np.sin(k * x) * m * np.cos(m * z), -k * np.cos(k * x) * np.sin(m * z)


def _frames(rng):
    """(F, N) positions and velocities: z by rejection from ν(z), x uniform, roll + thermal noise."""
    xs, zs = np.empty((FRAMES, N)), np.empty((FRAMES, N))
    for f in range(FRAMES):
        z = np.empty(0)
        while z.size < N:
            c = rng.uniform(0, H, 4 * N)
            z = np.concatenate([z, c[rng.uniform(0, 1, c.size) < _nu(c)]])
        xs[f], zs[f] = rng.uniform(0, W, N), z[:N]
    vx, vz = _velocity(xs, zs)
    return xs, zs, vx + THERMAL * rng.normal(size=vx.shape), vz + THERMAL * rng.normal(size=vz.shape)


def _exact(grid, vol):
    """Exact ρ (solid fraction) and v on the grid's cell centres."""
    zz = np.linspace(0, H, 20001)
    norm = N * vol / (W * np.trapezoid(_nu(zz), zz))
    x, z = np.meshgrid(grid.x, grid.z)
    return norm * _nu(z), np.stack(_velocity(x, z))


def _errors(grid, fields, vol):
    """Relative L2 errors of ρ (whole box) and v (where ν > 0.3 of its maximum), in the box's measure."""
    rho_ex, v_ex = _exact(grid, vol)
    rho = fields[0]
    e_rho = np.sqrt(np.mean((rho - rho_ex) ** 2) / np.mean(rho_ex ** 2))
    bed = rho_ex > 0.3 * rho_ex.max()
    v = fields[1:] / np.where(rho > 0, rho, np.nan)
    e_v = np.sqrt(np.nansum(((v - v_ex) ** 2)[:, bed]) / np.sum((v_ex ** 2)[:, bed]))
    return float(e_rho), float(e_v)


def _settings():
    return [(k, w, n) for k, ws in KERNELS.items() for w in ws for n in GRIDS]


def _run(xs, zs, vx, vz, vol):
    """Mean fields and best CPU seconds per frame of every setting (repeats interleaved)."""
    deps, mean = {}, {}
    amounts = np.stack([np.full_like(vx, vol), vol * vx, vol * vz], axis=2)
    for s in _settings():
        kind, w, n = s
        deps[s] = Depositor(Grid(W, H, n, n), kind, w * D, ("m", "jx", "jz"), threads=1)
        mean[s] = sum(deps[s].deposit(xs[f], zs[f], amounts[f]) for f in range(FRAMES)) / FRAMES
    cpu = {s: np.inf for s in deps}
    for _ in range(3):
        for s, dep in deps.items():
            t = time.process_time()
            for f in range(0, FRAMES, 4):
                dep.deposit(xs[f], zs[f], amounts[f])
            cpu[s] = min(cpu[s], (time.process_time() - t) / len(range(0, FRAMES, 4)))
    return mean, cpu


def _knee(rows, key):
    """Cheapest row whose error is within TOL of the smallest error."""
    best = min(r[key] for r in rows)
    ok = [r for r in rows if r[key] <= best + TOL]
    return min(ok, key=lambda r: r["cpu_s_per_frame"]), best


def _plot(rows, knees, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11.5, 4.6))
    marks = {32: "o", 64: "s", 128: "^"}
    colors = {("lucy", w): c for w, c in zip(KERNELS["lucy"], ("#c6dbef", "#6baed6", "#2171b5", "#08306b"))}
    colors |= {("gaussian", w): c for w, c in zip(KERNELS["gaussian"], ("#fdd0a2", "#fd8d3c", "#d94801", "#7f2704"))}
    for a, key, name in zip(ax, ("err_rho", "err_v"), ("ρ", "v (in the bed)")):
        for r in rows:
            a.loglog(r["cpu_s_per_frame"] * 1e3, r[key], marks[r["grid"]], color=colors[(r["kernel"], r["width_d"])],
                     ms=7, mec="k", mew=0.4)
        k = knees[key]
        a.loglog(k["cpu_s_per_frame"] * 1e3, k[key], "o", ms=16, mfc="none", mec="red", mew=1.6)
        a.annotate(f"knee: {k['kernel']} w = {k['width_d']:g} d, {k['grid']}²", (k["cpu_s_per_frame"] * 1e3, k[key]),
                   xytext=(8, 10), textcoords="offset points", color="red", fontsize=8)
        a.set_xlabel("CPU ms per frame (density + mass flux deposit, 2018 grains, one core)")
        a.set_ylabel(f"relative L2 error of {name} vs the exact field")
        a.grid(True, which="both", alpha=0.3)
    for (kind, w), c in colors.items():
        ax[0].plot([], [], "s", color=c, mec="k", mew=0.4, label=f"{kind} w = {w:g} d")
    for n, m in marks.items():
        ax[0].plot([], [], m, color="0.6", mec="k", mew=0.4, label=f"grid {n}²")
    fig.legend(*ax[0].get_legend_handles_labels(), fontsize=7.5, ncol=6, loc="lower center", frameon=False)
    fig.suptitle(f"Coarse-graining cost vs accuracy: {FRAMES} frames of a known roll in a 49.7 d box "
                 f"(knee: cheapest within {TOL:.0%} of the best)", fontsize=10)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    fig.savefig(path, dpi=130)
    plt.close(fig)


@pytest.mark.bench
def test_bench_cg_pareto():
    load0 = os.getloadavg()
    vol = np.pi * D ** 2 / 4 * 0.9  # area per grain: only a scale, the same in truth and deposit
    xs, zs, vx, vz = _frames(np.random.default_rng(7))
    mean, cpu = _run(xs, zs, vx, vz, vol)
    rows = []
    for s, f in mean.items():
        e_rho, e_v = _errors(Grid(W, H, s[2], s[2]), f, vol)
        rows.append({"kernel": s[0], "width_d": s[1], "grid": s[2], "cpu_s_per_frame": cpu[s],
                     "err_rho": e_rho, "err_v": e_v, "mass_rel_error": float(abs(f[0].sum() * (W / s[2]) * (H / s[2])
                                                                              / (N * vol) - 1))})
    knees, best = {}, {}
    for key in ("err_rho", "err_v"):
        knees[key], best[key] = _knee(rows, key)
    out = {"frames": FRAMES, "grains": N, "thermal_over_roll_speed": THERMAL, "tolerance": TOL,
           "rows": rows, "best_error": best, "knee": knees,
           "load_average_1_5_15_start": load0, "load_average_1_5_15_end": os.getloadavg()}
    (ROOT / "docs" / "bench" / "cg_pareto.json").write_text(json.dumps(out, indent=2, default=float) + "\n")
    _plot(rows, knees, ROOT / "docs" / "figures" / "cg_speed_accuracy.png")
    print(f"\ncg cost vs accuracy (load {load0[0]:.1f} -> {os.getloadavg()[0]:.1f}):")
    for r in sorted(rows, key=lambda r: r["cpu_s_per_frame"]):
        print(f"  {r['kernel']:8s} w={r['width_d']:4g} d {r['grid']:4d}²  {r['cpu_s_per_frame'] * 1e3:7.3f} ms/frame"
              f"  err rho {r['err_rho']:.4f}  v {r['err_v']:.4f}")
    print("knees:", json.dumps(knees, default=float))
    assert max(r["mass_rel_error"] for r in rows) < 1e-10  # the deposit conserves mass on every grid
