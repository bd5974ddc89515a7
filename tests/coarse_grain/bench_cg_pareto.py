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


MESH = ((2, 1), (2, 2), (2, 4), (2, 8), (4, 1), (4, 2), (4, 4))  # (nodes per axis a grain is assigned to, m = dx/h)
MESH_TOL = 1e-3  # relative, of ρ and of v in the bed: 25-35 x below the best errors above (particle noise)
SIX = ("m", "jx", "jz", "kxx", "kxz", "kzz")


def _mesh_errors(exact, mesh, bed):
    """Max-norm errors relative to the exact field's maximum: ρ over the box, v = j/ρ over `bed` cells."""
    e_rho = np.abs(mesh[0] - exact[0]).max() / np.abs(exact[0]).max()
    v_ex = exact[1:, bed] / exact[0, bed]
    v_me = mesh[1:, bed] / mesh[0, bed]
    return float(e_rho), float(np.abs(v_me - v_ex).max() / np.abs(v_ex).max())


def _mesh_accuracy(dep, meshes, xs, zs, amounts):
    """Per frame (the worst of 20 frames) and for the mean of all frames (one bin), each mesh vs exact."""
    from tests.helpers.cg_mesh import MeshDepositor  # noqa: F401 (numba: compiled when the bench runs)

    out = {}
    exact_mean = sum(dep.deposit(xs[f], zs[f], amounts[f]) for f in range(FRAMES)) / FRAMES
    bed_mean = exact_mean[0] > 0.3 * exact_mean[0].max()
    for key, md in meshes.items():
        h = md.new_hist()
        frame_err = [0.0, 0.0]
        for f in range(FRAMES):
            md.add(h, xs[f], zs[f], amounts[f])
            if f < 20:
                ex = dep.deposit(xs[f], zs[f], amounts[f])
                one = md.new_hist()
                md.add(one, xs[f], zs[f], amounts[f])
                e = _mesh_errors(ex, md.fields(one), ex[0] > 0.3 * ex[0].max())
                frame_err = [max(a, b) for a, b in zip(frame_err, e)]
        mean = md.fields(h) / FRAMES
        e_rho, e_v = _mesh_errors(exact_mean, mean, bed_mean)
        out[key] = {"frame_err_rho": frame_err[0], "frame_err_v": frame_err[1], "mean_err_rho": e_rho,
                    "mean_err_v": e_v, "mass_rel_error": float(abs(mean[0].sum() / exact_mean[0].sum() - 1))}
    return out


def _mesh_speed(dep, dep6, meshes, xs, zs, amounts, a6, repeats=5):
    """Best CPU s (repeats interleaved, same frames): per frame the exact deposit of 3 and 6 fields and the
    mesh assignment, per histogram the mesh convolution + fold; and the triad bandwidth (bytes per wall s)."""
    from tests.helpers.cg_mesh import triad

    sub = range(0, FRAMES, 4)
    fns = {"exact_3": lambda: [dep.deposit(xs[f], zs[f], amounts[f]) for f in sub],
           "exact_6": lambda: [dep6.deposit(xs[f], zs[f], a6[f]) for f in sub]}
    hists = {k: md.new_hist() for k, md in meshes.items()}
    for k, md in meshes.items():
        fns[f"assign_{k}"] = lambda md=md, h=hists[k]: [md.add(h, xs[f], zs[f], amounts[f]) for f in sub]
        fns[f"convolve_{k}"] = lambda md=md, h=hists[k]: md.fields(h)
    for fn in fns.values():
        fn()  # compile / load the caches
    best = {k: np.inf for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t = time.process_time()
            fn()
            best[k] = min(best[k], (time.process_time() - t) / (1 if k.startswith("convolve") else len(sub)))
    n = 10_000_000
    b, c, a = np.ones(n), np.ones(n), np.empty(n)
    triad(a, b, c, 0.5)
    t = min(_timed(lambda: triad(a, b, c, 0.5)) for _ in range(5))
    return best, 24.0 * n / t


def _timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _mesh_rates(cpu, keys, n_grains):
    """Particle-frames per CPU s: exact; mesh with every frame convolved (per-frame fields, what the stage needs
    for σᵏ and the per-bin standard errors); and the frames one histogram must sum to beat the exact route / 1e7."""
    out = {"exact_3_fields": n_grains / cpu["exact_3"], "exact_6_fields": n_grains / cpu["exact_6"]}
    per_grain = 1.0 / 1e7
    for k in keys:
        ta, tc = cpu[f"assign_{k}"], cpu[f"convolve_{k}"]
        out[f"mesh_{k}"] = {
            "assign_only": n_grains / ta, "every_frame_convolved": n_grains / (ta + tc),
            "convolve_ms_per_histogram": tc * 1e3,
            "frames_per_histogram_to_beat_exact": tc / (cpu["exact_3"] - ta) if cpu["exact_3"] > ta else None,
            "frames_per_histogram_for_1e7": tc / (n_grains * per_grain - ta) if n_grains * per_grain > ta else None}
    return out


@pytest.mark.bench
def test_bench_cg_mesh():
    """Fine-mesh route vs the exact deposit on the same frames of the known roll (Lucy w = 2 d, 64²)."""
    from tests.helpers.cg_mesh import MeshDepositor

    load0 = os.getloadavg()
    vol = np.pi * D ** 2 / 4 * 0.9
    xs, zs, vx, vz = _frames(np.random.default_rng(7))
    amounts = np.stack([np.full_like(vx, vol), vol * vx, vol * vz], axis=2)
    a6 = np.concatenate([amounts, np.stack([vol * vx * vx, vol * vx * vz, vol * vz * vz], axis=2)], axis=2)
    grid = Grid(W, H, 64, 64)
    dep = Depositor(grid, "lucy", 2 * D, SIX[:3], threads=1)
    dep6 = Depositor(grid, "lucy", 2 * D, SIX, threads=1)
    meshes = {f"order{o}_m{m}": MeshDepositor(dep, m, o) for o, m in MESH}
    acc = _mesh_accuracy(dep, meshes, xs, zs, amounts)
    cpu, bandwidth = _mesh_speed(dep, dep6, meshes, xs, zs, amounts, a6)
    rates = _mesh_rates(cpu, meshes, N)
    ok = [k for k in meshes if max(acc[k]["frame_err_rho"], acc[k]["frame_err_v"]) <= MESH_TOL]
    chosen = min(ok, key=lambda k: cpu[f"assign_{k}"] + cpu[f"convolve_{k}"]) if ok else None
    out = {"grains": N, "frames": FRAMES, "grid": "64 x 64 (+ ghost cells)", "kernel": "lucy w = 2 d (cut-off 4 d)",
           "tolerance_relative_max_norm": MESH_TOL, "accuracy": acc, "rates_particle_frames_per_cpu_s": rates,
           "cheapest_within_tolerance_per_frame": chosen, "triad_bytes_per_s": bandwidth,
           "roofline_particle_frames_per_s_40_bytes_per_grain": bandwidth / 40.0,
           "load_average_1_5_15_start": load0, "load_average_1_5_15_end": os.getloadavg()}
    (ROOT / "docs" / "bench" / "cg_mesh.json").write_text(json.dumps(out, indent=2, default=float) + "\n")
    print(f"\ncg mesh route vs exact (load {load0[0]:.1f} -> {os.getloadavg()[0]:.1f}; triad {bandwidth / 1e9:.1f} GB/s):")
    print(f"  exact: 3 fields {rates['exact_3_fields']:.3g}, 6 fields {rates['exact_6_fields']:.3g} particle-frames/CPU-s")
    for k in meshes:
        r, a = rates[f"mesh_{k}"], acc[k]
        print(f"  {k:10s} err frame rho {a['frame_err_rho']:.1e} v {a['frame_err_v']:.1e}, mean rho "
              f"{a['mean_err_rho']:.1e} v {a['mean_err_v']:.1e} | assign {r['assign_only']:.3g}/s "
              f"(x{r['assign_only'] / rates['exact_3_fields']:.2f} exact), convolve {r['convolve_ms_per_histogram']:.1f} ms,"
              f" every frame {r['every_frame_convolved']:.3g}/s (x{r['every_frame_convolved'] / rates['exact_3_fields']:.3f}),"
              f" frames/histogram to beat exact {r['frames_per_histogram_to_beat_exact']}, for 1e7 "
              f"{r['frames_per_histogram_for_1e7']}")
    print("  cheapest within tolerance per frame:", chosen)
    assert max(a["mass_rel_error"] for a in acc.values()) < 1e-12  # every node and grain puts its amount on the grid
    for m in (2, 4):  # bilinear assignment: the error falls as h² (at least 3x per halving of h)
        assert acc[f"order2_m{m}"]["frame_err_rho"] < acc[f"order2_m{m // 2}"]["frame_err_rho"] / 3
    assert max(acc["order4_m4"]["frame_err_rho"], acc["order4_m4"]["frame_err_v"]) < MESH_TOL
