"""Coarse-graining speed, side by side in one run (make bench); writes docs/bench/cg.json.

Geometry of dem_cases/examples/paper_reference.toml (a 49.7 d square box, 2018 grains, its 64 x 64
continuum grid), Lucy w = 2 d (cut-off 4 d). Ratios printed together, with the load:
  * deposit: the default route (new, "auto": the fixed window for Lucy, whole-vector rows with a
    separable Gaussian; grains taken in order of their first grid row), per frame and 20 frames at a
    time on 1 and 2 threads (frames split over the threads), vs the kernel module before this change
    (old, loaded from git: the fixed window, grains in file order), each route of the new module
    (window, rows, clipped stencil) and the plain direct sum; density + mass flux (3 fields)
    and all six fields; and where a 3-field grain's time goes (weights, accumulation, their floors);
  * Moments.add: one fused numba pass (new) vs the numpy expression (old), bit-identical;
  * frame reads: gzip-1+shuffle (old store) vs lzf+shuffle vs no filter (new store), frames holding
    LIGGGHTS' 6 significant digits (what ingest stores), CPU per frame and size;
  * the whole `run_cg` stage, old (gzip store, numpy moments) vs new, particle-frames per second;
  * start-up: a `granconv cg` process on an 8-frame store, wall and CPU, beside the floor of any such
    process (Python with numpy + h5py; one cached numba function called).
  * mixed precision: Lucy's weights in float32 (tests/helpers/cg_mixed.py) against the same loop in double,
    1 and 2 threads, with the fields' difference and the mass;
CPU times (thread_time for the interleaved routes, process_time, getrusage) are reported beside wall
times: the machine is shared.
"""
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time

import h5py
import numba as nb
import numpy as np
import pytest

from coarse_grain.kernels import PARITY_X, PARITY_Z, Depositor, _add_weights, _row_weights, _window_weights
from coarse_grain.stats import Moments
from dem_cases.ingest import FRAME_COMPRESSION
from granconv.case import load_case, validate
from granconv.fields import Grid

from tests.helpers import cg_mixed
from tests.helpers.cg import direct_sum, write_particles
from tests.helpers.cli import EXAMPLES, ROOT
from tests.helpers.git_module import module_at

NAMES = ("m", "jx", "jz", "kxx", "kxz", "kzz")
TARGET = 1e7
FILTERS = {"gzip": dict(compression="gzip", compression_opts=1, shuffle=True),
           "lzf": dict(compression="lzf", shuffle=True), "none": {}}


def _best_rate(fn, n_items, repeats=5):
    """Items per CPU second, best of `repeats` (CPU time: other jobs share the cores)."""
    best = 0.0
    for _ in range(repeats):
        t = time.process_time()
        fn()
        best = max(best, n_items / max(time.process_time() - t, 1e-9))
    return best


def _g6(x):
    """Round to 6 significant digits, as LIGGGHTS' %g dump format does."""
    x = np.asarray(x, float)
    e = np.floor(np.log10(np.maximum(np.abs(x), 1e-300)))
    s = 10.0 ** (5 - e)
    return np.round(x * s) / s


def _paper_geometry():
    case = load_case(EXAMPLES / "paper_reference.toml")
    dv = case["derived"]
    u_mm = dv["unit_length_m"] * 1e3
    return case, dv["continuum_width"], dv["continuum_height"], case["grains"]["diameter_mm"] / u_mm, \
        int(dv["n_grains"]), u_mm


def _interleaved(fns, n_items, repeats=7):
    """Best items per CPU second and per wall second of each fn, repeats interleaved (fair under load).

    CPU time is the calling thread's (`thread_time`): after a 2-thread call numba's OpenMP workers spin
    for a while, and `process_time` charged that spinning to the next 1-thread route (~20 % measured)."""
    cpu = {k: np.inf for k in fns}
    wall = {k: np.inf for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t, tw = time.thread_time(), time.perf_counter()
            fn()
            cpu[k] = min(cpu[k], time.thread_time() - t)
            wall[k] = min(wall[k], time.perf_counter() - tw)
    return {k: n_items / cpu[k] for k in fns}, {k: n_items / wall[k] for k in fns}


BEFORE = "6b12ee8"  # main before this change: the window reshaped once per grain inside `_row_weights`
ROUTES = (  # (variant, route, frames at once, threads); "old" is the kernel module at BEFORE
    ("old", "old", False, 1), ("clipped", "clipped", False, 1), ("window", "window", False, 1), ("rows", "rows", False, 1),
    ("auto_new", "auto", False, 1), ("auto_frames_1_thread", "auto", True, 1), ("auto_frames_2_threads", "auto", True, 2))


def previous_depositor():
    """`Depositor` as it was at BEFORE, loaded from git, so the old kernel runs beside the new one."""
    return module_at(BEFORE, "coarse_grain/kernels.py", "kernels_before").Depositor


def _route_fns(grid, w, x, z, a):
    """One callable per (field set, route): F frames each, the route selected only inside the call."""
    fns = {}
    F = x.shape[0]
    Old = previous_depositor()
    for label, kind, width, names in (("lucy_rho_massflux_3_fields", "lucy", w, NAMES[:3]),
                                      ("lucy_6_fields", "lucy", w, NAMES),
                                      ("gaussian_6_fields", "gaussian", w / 2, NAMES)):
        aa = np.ascontiguousarray(a[..., :len(names)])
        for variant, route, frames, threads in ROUTES:
            dep = (Old if route == "old" else Depositor)(grid, kind, width, names, threads=threads)

            def run(dep=dep, aa=aa, route=route, frames=frames):
                Depositor.route = "auto" if route == "old" else route
                try:
                    if frames:
                        return dep.deposit_frames(x, z, aa)
                    return np.stack([dep.deposit(x[k], z[k], aa[k]) for k in range(F)])
                finally:
                    Depositor.route = "auto"
            run()  # compile / load the cache
            fns[f"{label}/{variant}"] = run
    return fns


def _paired(fns, reps=9):
    """The two ratios that matter, as medians of ABBA pairs [quartile, median, quartile] (robust to a machine
    whose speed drifts between minutes): new over old, one frame a call (thread CPU), and the frames route on
    2 threads over 1 (wall)."""
    out = {}
    for label in sorted({k.split("/")[0] for k in fns}):
        f = {v: fns[f"{label}/{v}"] for v in ("old", "auto_new", "auto_frames_1_thread", "auto_frames_2_threads")}
        q1, _ = _ab_paired(f["old"], f["auto_new"], time.thread_time, reps)
        q2, _ = _ab_paired(f["auto_frames_1_thread"], f["auto_frames_2_threads"], time.perf_counter, reps)
        out[label] = {"auto_new_over_old_thread_cpu": list(q1), "2_threads_over_1_thread_wall": list(q2),
                      "load_average_1": os.getloadavg()[0]}
    return out


def _deposit_rates(W, H, d, n):
    """Every route on the same 20 frames, repeats interleaved; CPU and wall rates, ratios, differences."""
    w = 2.0 * d
    grid = Grid(W, H, 64, 64)
    F = 20
    rng = np.random.default_rng(0)
    x, z, a = rng.uniform(0, W, (F, n)), rng.uniform(0, H, (F, n)), rng.normal(size=(F, n, 6))
    fns = _route_fns(grid, w, x, z, a)
    diff = {}
    for key, fn in fns.items():  # each route against the old kernel, all frames
        label, variant = key.split("/")
        ref = fns[f"{label}/old"]()
        diff.setdefault(label, {})[variant] = float(np.max(np.abs(fn() - ref)) / np.max(np.abs(ref)))
    cpu, wall = _interleaved(fns, n * F)
    out = {"cpu": {}, "wall": {}, "max_rel_difference_vs_old": diff, "paired": _paired(fns)}
    for key in fns:
        label, variant = key.split("/")
        out["cpu"].setdefault(label, {})[variant] = cpu[key]
        out["wall"].setdefault(label, {})[variant] = wall[key]
    for label, r in out["cpu"].items():
        for v in ("window", "rows", "auto_new", "auto_frames_1_thread"):
            r[f"{v}_over_old"] = r[v] / r["old"]
        wl = out["wall"][label]
        wl["2_threads_over_1_thread"] = wl["auto_frames_2_threads"] / wl["auto_frames_1_thread"]
        wl["auto_frames_2_threads_over_old"] = wl["auto_frames_2_threads"] / wl["old"]
    m = 60  # the plain direct sum is slow: a subset, same geometry and kernel
    px, pz = [PARITY_X[q] for q in NAMES], [PARITY_Z[q] for q in NAMES]
    out["direct_sum_lucy_6_fields_cpu"] = _best_rate(lambda: direct_sum(grid, "lucy", w, x[0, :m], z[0, :m],
                                                                        a[0, :m], px, pz), m, repeats=3)
    out["rows_over_direct_sum_lucy_6_fields_cpu"] = out["cpu"]["lucy_6_fields"]["auto_new"] / out["direct_sum_lucy_6_fields_cpu"]
    ref = direct_sum(grid, "lucy", w, x[0, :m], z[0, :m], a[0, :m], px, pz)
    out["max_rel_difference_vs_direct_sum"] = {}
    Old = previous_depositor()
    for variant, route, frames, threads in ROUTES:
        Depositor.route = "auto" if route == "old" else route
        try:
            dep = (Old if route == "old" else Depositor)(grid, "lucy", w, NAMES, threads=threads)
            fast = dep.deposit_frames(x[:1, :m], z[:1, :m], a[:1, :m])[0] if frames else dep.deposit(x[0, :m], z[0, :m], a[0, :m])
        finally:
            Depositor.route = "auto"
        out["max_rel_difference_vs_direct_sum"][variant] = float(np.max(np.abs(fast - ref)) / np.max(np.abs(ref)))
    return out


def _ab_paired(fa, fb, clock, reps):
    """Median and quartiles of time(fa) / time(fb) over ABBA-ordered pairs, and each one's best time."""
    ratios, best = [], [np.inf, np.inf]
    for _ in range(reps):
        ts = [0.0, 0.0]
        for j in (0, 1, 1, 0):
            t = clock()
            (fa, fb)[j]()
            dt = clock() - t
            ts[j] += dt
            best[j] = min(best[j], dt)
        ratios.append(ts[0] / ts[1])
    return np.percentile(ratios, [25, 50, 75]), best


def _mixed_precision(W, H, d, n, reps=15):
    """Lucy's weights in float32 (cg_mixed) against the same loop in double: 1 thread (thread CPU) and the
    frames split over 2 threads (wall), ABBA-paired, 3 and 6 fields; the fields' difference over 20 frames
    relative to each field's largest value, and each frame's mass against the grain count."""
    grid = Grid(W, H, 64, 64)
    F = 20
    rng = np.random.default_rng(0)
    x, z, a = rng.uniform(0, W, (F, n)), rng.uniform(0, H, (F, n)), rng.normal(size=(F, n, 6))
    a[..., 0] = 1.0  # unit masses: the deposited mass must be n per frame
    out = {}
    for nf in (3, 6):
        aa, names, r = np.ascontiguousarray(a[..., :nf]), NAMES[:nf], {}
        route = Depositor(grid, "lucy", 2.0 * d, names, threads=1).deposit_frames(x, z, aa)
        for threads, clock in ((1, time.thread_time), (2, time.perf_counter)):
            dep = Depositor(grid, "lucy", 2.0 * d, names, threads=threads)
            fd, fm = (lambda: cg_mixed.deposit_frames(dep, x, z, aa, False)), (lambda: cg_mixed.deposit_frames(dep, x, z, aa, True))
            dbl, mix = fd(), fm()
            q, best = _ab_paired(fd, fm, clock, reps)
            r[f"{threads}_thread"] = {"double_particle_frames_per_s": n * F / best[0], "mixed_particle_frames_per_s": n * F / best[1],
                                      "mixed_over_double_paired_median": q[1], "quartiles": [q[0], q[2]],
                                      "clock": "thread CPU" if threads == 1 else "wall", "load_average_1": os.getloadavg()[0]}
        rel = np.abs(mix - dbl) / np.max(np.abs(dbl), axis=(0, 2, 3))[None, :, None, None]
        r["max_rel_difference_by_field"] = dict(zip(names, np.max(rel, axis=(0, 2, 3)).tolist()))
        r["median_rel_difference_by_field"] = dict(zip(names, np.median(rel, axis=(0, 2, 3)).tolist()))
        r["control_double_vs_stage_route"] = float(np.max(np.abs(dbl - route)) / np.max(np.abs(route)))
        dA = grid.dx * grid.dz
        r["mass_rel_error_max"] = {"mixed": float(np.max(np.abs(mix[:, 0].sum(axis=(1, 2)) * dA / n - 1))),
                                   "double": float(np.max(np.abs(dbl[:, 0].sum(axis=(1, 2)) * dA / n - 1)))}
        out[f"lucy_{nf}_fields"] = r
    return out


@nb.njit(cache=False, nogil=True, fastmath=True)
def _weights_only(px, pz, x0, z0, dx, dz, c, w, kind, rows, ox, oz, win, g):
    """A route's weight evaluation alone (no accumulation) for every particle inside the padded grid."""
    s = 0.0
    SZ, SW = win.shape
    flat = win.reshape(SZ * SW)
    for i in range(px.shape[0]):
        k0 = int(math.ceil((px[i] - c - x0) / dx - 0.5))
        l0 = int(math.ceil((pz[i] - c - z0) / dz - 0.5))
        if rows:
            s += _row_weights(px[i], pz[i], k0, l0, x0, z0, dx, dz, c, w, kind, True, win, flat, ox, oz, g)
        else:
            s += _window_weights(x0 + k0 * dx - px[i], z0 + l0 * dz - pz[i], c, w, kind, flat, ox, oz)
    return s


@nb.njit(cache=False, nogil=True, fastmath=True)
def _mixed_weights_only(px, pz, x0, z0, dx, dz, c, ox32, oz32, win):
    """`_weights_only` of the window with Lucy's weights in float32 (cg_mixed.mixed_weights)."""
    s = 0.0
    flat = win.reshape(win.size)
    for i in range(px.shape[0]):
        k0 = int(math.ceil((px[i] - c - x0) / dx - 0.5))
        l0 = int(math.ceil((pz[i] - c - z0) / dz - 0.5))
        s += cg_mixed.mixed_weights(x0 + k0 * dx - px[i], z0 + l0 * dz - pz[i], c, flat, ox32, oz32)
    return s


@nb.njit(cache=False, nogil=True, fastmath=True)
def _scatter_only(px, pz, a, out, x0, z0, dx, dz, c, win):
    """A route's accumulation alone (fixed weights), with the kernels' bounds check (it lets the rows vectorise)."""
    NZ, NX = out.shape[1], out.shape[2]
    SZ, SW = win.shape
    for i in range(px.shape[0]):
        k0 = int(math.ceil((px[i] - c - x0) / dx - 0.5))
        l0 = int(math.ceil((pz[i] - c - z0) / dz - 0.5))
        if k0 < 0 or l0 < 0 or k0 + SW > NX or l0 + SZ > NZ:
            continue
        _add_weights(out, a, i, win, 1.0, dx * dz, l0, k0, SZ, SW)


@nb.njit(cache=False, nogil=True, fastmath=True)
def _sqrt_floor(r2, reps):
    """Σ sqrt over an L1-resident array, `reps` times: the square-root throughput alone."""
    s = 0.0
    for r in range(reps):
        e = r * 1e-30
        for j in range(r2.shape[0]):
            s += math.sqrt(r2[j] + e)
    return s


@nb.njit(cache=False, nogil=True, fastmath=True)
def _store_floor(out, win, reps):
    """The accumulation of one window onto the same L1-resident rows, `reps` times."""
    for r in range(reps):
        af = 1.0 + r * 1e-9
        for f in range(out.shape[0]):
            for l in range(win.shape[0]):
                row = out[f, l]
                wr = win[l]
                for k in range(win.shape[1]):
                    row[k] += af * wr[k]


def _cost_per_particle(W, H, d, n):
    """Where a 3-field Lucy deposit's time goes per particle, for the fixed window (the default for Lucy)
    and the rows: weights alone, accumulation alone (grains in file order and sorted by row), the whole
    kernel, and the floors (square roots, L1-resident row updates). ns per particle, CPU."""
    grid = Grid(W, H, 64, 64)
    dep = Depositor(grid, "lucy", 2.0 * d, NAMES[:3], threads=1)
    F = 20
    rng = np.random.default_rng(0)
    x, z, a = rng.uniform(0, W, (F, n)), rng.uniform(0, H, (F, n)), rng.normal(size=(F, n, 3))
    order = np.argsort(np.floor(z / grid.dz) * 2 * W + x, axis=1)
    xs, zs = np.take_along_axis(x, order, 1), np.take_along_axis(z, order, 1)
    args = (dep.x0, dep.z0, grid.dx, grid.dz, dep.c)
    fns, cells, wins = {}, {}, {}
    for route, rows, ox, oz, win in (("window", False, dep.ox, dep.oz, dep.win[0].copy()),
                                     ("rows", True, dep.rox, dep.roz, dep.rwin[0].copy())):
        cells[route], wins[route] = list(win.shape), win
        pad = dep.new_padded()
        fns[f"{route}/weights_only"] = lambda ox=ox, oz=oz, win=win, rows=rows: [
            _weights_only(x[k], z[k], *args, dep.w, 0, rows, ox, oz, win, dep.rg[0]) for k in range(F)]
        fns[f"{route}/accumulation_only"] = lambda win=win, pad=pad: [
            _scatter_only(x[k], z[k], a[k], pad, *args, win / win.size) for k in range(F)]
        fns[f"{route}/accumulation_only_sorted_by_row"] = lambda win=win, pad=pad: [
            _scatter_only(xs[k], zs[k], a[k], pad, *args, win / win.size) for k in range(F)]
        fns[f"{route}/whole_kernel"] = lambda route=route: _routed(route, dep.deposit_frames, x, z, a)
    ox32, oz32, win = dep.ox.astype(np.float32), dep.oz.astype(np.float32), dep.win[0].copy()
    fns["window_mixed/weights_only"] = lambda: [_mixed_weights_only(x[k], z[k], *args, ox32, oz32, win) for k in range(F)]
    fns["window_mixed/whole_kernel"] = lambda: cg_mixed.deposit_frames(dep, x, z, a, True)
    for fn in fns.values():
        fn()
    cpu, _ = _interleaved(fns, n * F)
    ns = {}
    for key, v in cpu.items():
        route, part = key.split("/")
        ns.setdefault(route, {})[part] = 1e9 / v
    return {"ns_per_particle": ns, "window_cells_z_x": cells, "cells_in_disc": math.pi * (dep.c / grid.dx) ** 2,
            "padded_grid_kib_3_fields": dep.new_padded().nbytes / 1024, **_floors(wins)}


def _routed(route, fn, *args):
    Depositor.route = route
    try:
        return fn(*args)
    finally:
        Depositor.route = "auto"


def _floors(wins):
    """ns per square root and per row-cell update with everything in L1, and the bound they give a window:
    cells × (one root + 3 updates)."""
    rng = np.random.default_rng(1)
    reps = 2000
    out = {}
    for route, win in wins.items():
        r2 = rng.uniform(0, 1.0, win.size)
        small = np.zeros((3,) + win.shape)
        _sqrt_floor(r2, 2), _store_floor(small, win, 2)
        cpu, _ = _interleaved({"sqrt": lambda: _sqrt_floor(r2, reps), "store": lambda: _store_floor(small, win, reps)},
                              reps)
        sq, st = 1e9 / cpu["sqrt"] / r2.size, 1e9 / cpu["store"] / small.size
        out[route] = {"floor_ns_per_sqrt_L1": sq, "floor_ns_per_cell_update_L1": st,
                      "bound_ns_per_particle": win.size * (sq + 3 * st),
                      "bound_particle_frames_per_s": 1e9 / (win.size * (sq + 3 * st))}
    return {"floors": out}


def _moments_rates():
    rng = np.random.default_rng(2)
    qs = rng.normal(size=(20, 14, 64, 64))
    res = {}
    sums = {}
    for fused in (True, False):
        Moments.fused = fused
        try:
            m = Moments(qs.shape[1:])
            res["fused" if fused else "numpy"] = _best_rate(lambda: [m.add(q) for q in qs], len(qs))
            sums[fused] = (m.s1.copy(), m.s2.copy(), m.cr.copy())
        finally:
            Moments.fused = True
    identical = all(np.array_equal(a, b) for a, b in zip(sums[True], sums[False]))
    return {"adds_per_cpu_s_fused": res["fused"], "adds_per_cpu_s_numpy": res["numpy"],
            "ratio_fused_over_numpy": res["fused"] / res["numpy"], "fused_identical_to_numpy": identical}


def _frame_reads(tmp_path, n, F=240):
    """CPU per frame (position + velocity) and stored size for each filter, LIGGGHTS-like content."""
    rng = np.random.default_rng(3)
    L = 2.01e-4  # metres per paper length unit at the paper's frequency (order of magnitude is what matters)
    base = rng.uniform(0, 0.1, (n, 3))
    out = {}
    paths = {}
    for name, kw in FILTERS.items():
        paths[name] = tmp_path / f"reads_{name}.h5"
        with h5py.File(paths[name], "w") as f:
            for ds in ("pos", "vel"):
                f.create_dataset(ds, shape=(F, n, 3), dtype="f8", chunks=(1, n, 3), **kw)
    for k in range(F):
        pos = _g6(base + 1e-3 * rng.normal(size=(n, 3))) / L
        vel = _g6(0.1 * rng.normal(size=(n, 3))) / 0.05
        for name in FILTERS:
            with h5py.File(paths[name], "a") as f:
                f["pos"][k] = pos
                f["vel"][k] = vel
    for rep in range(3):
        for name in FILTERS:
            with h5py.File(paths[name], "r") as f:
                p, v = f["pos"], f["vel"]
                t = time.process_time()
                for k in range(F):
                    np.asarray(p[k], np.float64), np.asarray(v[k], np.float64)
                us = (time.process_time() - t) / F * 1e6
                size = (p.id.get_storage_size() + v.id.get_storage_size()) / (p.nbytes + v.nbytes)
            prev = out.get(name, {}).get("cpu_us_per_frame", np.inf)
            out[name] = {"cpu_us_per_frame": min(prev, us), "stored_over_raw": size}
    for name in FILTERS:
        out[name]["gzip_over_this"] = out["gzip"]["cpu_us_per_frame"] / out[name]["cpu_us_per_frame"]
    return out


def _stage_store(tmp_path, case, W, H, d, n, u_mm, cycles, P, filt):
    rng = np.random.default_rng(1)
    Fp = cycles * P
    pos = np.stack([rng.uniform(0, W, (Fp, n)), rng.uniform(0, case["box"]["gap_mm"] / u_mm, (Fp, n)),
                    rng.uniform(0, H, (Fp, n))], axis=2)
    vel = rng.normal(size=(Fp, n, 3))
    pos, vel = _g6(pos), _g6(vel)
    raw = {k: v for k, v in case.items() if k != "derived"}
    raw["run"] = dict(raw["run"], cycles=cycles, transient_cycles=1, phases_per_cycle=P)
    raw["cg"] = dict(raw["cg"], nx=64, nz=64)
    path = tmp_path / f"p_{cycles}_{filt}.h5"
    write_particles(path, validate(raw), pos, vel, np.full(n, 0.5 * d))
    if filt != "none":
        with h5py.File(path, "a") as f:
            for name in ("position", "velocity"):
                g = f[f"particles/all/{name}"]
                data = g["value"][()]
                del g["value"]
                g.create_dataset("value", data=data, chunks=(1, n, 3), **FILTERS[filt])
    return path


def _stage(tmp_path, case, W, H, d, n, u_mm):
    """run_cg on stores of 6 and 22 cycles x 16 phases: the difference is the per-frame cost (reading,
    deposits, drift, averages), the rest the fixed cost (imports, cache loads, writing fields.h5)."""
    from coarse_grain.pipeline import run_cg

    P = 16
    new_filter = "none" if not FRAME_COMPRESSION else FRAME_COMPRESSION.get("compression", "none")
    stores = {(label, c): _stage_store(tmp_path, case, W, H, d, n, u_mm, c, P, filt)
              for label, filt in (("old", "gzip"), ("new", new_filter)) for c in (6, 22)}
    run_cg(stores[("new", 6)], tmp_path / "warm.h5", progress=False, log=lambda m: None)
    cpu = {}
    for rep in range(2):
        for key, path in stores.items():
            Moments.fused = key[0] == "new"
            try:
                t = time.process_time()
                run_cg(path, tmp_path / f"f_{key[0]}_{key[1]}.h5", progress=False, log=lambda m: None, force=True)
                cpu[key] = min(cpu.get(key, np.inf), time.process_time() - t)
            finally:
                Moments.fused = True
    rate = {lab: n * 16 * P / (cpu[(lab, 22)] - cpu[(lab, 6)]) for lab in ("old", "new")}
    fixed = {lab: cpu[(lab, 6)] - n * 5 * P / rate[lab] for lab in ("old", "new")}
    with h5py.File(tmp_path / "f_old_22.h5") as a, h5py.File(tmp_path / "f_new_22.h5") as b:
        same = all(np.array_equal(a[f"cycle_mean/{v}"][()], b[f"cycle_mean/{v}"][()], equal_nan=True)
                   for v in ("rho", "vx", "vz", "T_g"))
    return {"per_frame_particle_frames_per_cpu_s_old": rate["old"],
            "per_frame_particle_frames_per_cpu_s_new": rate["new"], "ratio_new_over_old": rate["new"] / rate["old"], "fixed_cpu_s_old": fixed["old"],
            "fixed_cpu_s_new": fixed["new"], "fields_identical_old_new": same}


FLOOR = """import numba, numpy as np
@numba.njit(cache=True)
def f(a):
    return a.sum()
f(np.ones(3))
"""


def _child_cpu(cmd, env, repeats=3):
    """Best wall and CPU seconds (user + system) of a child process over `repeats` runs (after one warm run)."""
    subprocess.run(cmd, env=env, check=True, capture_output=True)  # warm the numba cache and the page cache
    walls, cpus = [], []
    for _ in range(repeats):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, capture_output=True)
        walls.append(time.perf_counter() - t)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
    return min(walls), min(cpus)


def _startup(tmp_path, case, W, H, d, n, u_mm):
    """A `granconv cg` process on a store of 2 used cycles x 4 frames (nearly all of it start-up), beside the
    floor any such process pays: Python with numpy + h5py, and one cached numba function called (numba's
    import and its registries, which import scipy.linalg)."""
    store = _stage_store(tmp_path, case, W, H, d, n, u_mm, 3, 4, "none")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "granconv", "cg", str(store), "--out", str(tmp_path / "s.h5"), "--force",
           "--no-progress"]
    (tmp_path / "floor_numba.py").write_text(FLOOR)
    out = {"frames": 8, "goal_s": 1.0}
    for key, c in (("granconv_cg", cmd), ("python_numpy_h5py", [sys.executable, "-c", "import numpy, h5py"]),
                   ("python_numba_cached_call", [sys.executable, str(tmp_path / "floor_numba.py")])):
        out[f"{key}_wall_s_min"], out[f"{key}_cpu_s_min"] = _child_cpu(c, env)
    out["wall_s_min"], out["cpu_s_min"] = out["granconv_cg_wall_s_min"], out["granconv_cg_cpu_s_min"]
    return out


@pytest.mark.bench
def test_bench_cg(tmp_path):
    case, W, H, d, n, u_mm = _paper_geometry()
    load0 = os.getloadavg()
    dep = _deposit_rates(W, H, d, n)
    r3 = dep["wall"]["lucy_rho_massflux_3_fields"]
    out = {
        "geometry": f"paper_reference box {W:.2f} x {H:.2f} (= {W / d:.1f} d), grid 64 x 64, {n} grains",
        "kernel": "lucy w = 2 d (cut-off 4 d, ~83 cells per grain); gaussian w = 1 d (cut-off 3 d)",
        "deposit_particle_frames_per_s": dep,
        "cost_per_particle_lucy_3_fields": _cost_per_particle(W, H, d, n),
        "mixed_precision_lucy": _mixed_precision(W, H, d, n),
        "target_particle_frames_per_s_rho_massflux": TARGET,
        "target_met_one_core_cpu": bool(dep["cpu"]["lucy_rho_massflux_3_fields"]["auto_frames_1_thread"] >= TARGET),
        "target_met_two_threads_wall": bool(r3["auto_frames_2_threads"] >= TARGET),
        "load_average_1_5_15_after_deposits": os.getloadavg(),
        "moments_add": _moments_rates(),
        "frame_reads": _frame_reads(tmp_path, n),
        "whole_cg_stage": _stage(tmp_path, case, W, H, d, n, u_mm),
        "startup_granconv_cg_8_frames": _startup(tmp_path, case, W, H, d, n, u_mm),
        "load_average_1_5_15_start": load0, "load_average_1_5_15_end": os.getloadavg(),
        "cpu": platform.processor() or platform.machine(),
        "note": "best of interleaved repeats; CPU time for one core, wall time for 2 threads; the machine is shared",
    }
    path = ROOT / "docs" / "bench" / "cg.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2, default=float) + "\n")
    print("\ncoarse-graining bench (load %.1f -> %.1f):" % (load0[0], os.getloadavg()[0]))
    print(json.dumps(out, indent=2, default=float))
    assert max(dep["max_rel_difference_vs_direct_sum"].values()) < 1e-12
    assert max(v for r in dep["max_rel_difference_vs_old"].values() for v in r.values()) < 1e-13
    for r in out["mixed_precision_lucy"].values():  # float32 shape, exact double normalisation
        assert r["control_double_vs_stage_route"] < 1e-13 and max(r["mass_rel_error_max"].values()) < 1e-13
        assert 1e-9 < max(r["max_rel_difference_by_field"].values()) < 1e-5
    assert out["moments_add"]["fused_identical_to_numpy"] and out["whole_cg_stage"]["fields_identical_old_new"]


@pytest.mark.bench
def test_bench_binary_dump_reader(tmp_path):
    """LIGGGHTS binary dump (numpy.fromfile/memmap) vs MDAnalysis' text reader on the same run (item 6)."""
    from dem_cases.dumpread import read_dump, read_dump_binary, read_dump_mdanalysis

    from tests.helpers.binary_dump import DECK, run_deck

    deck = (DECK.replace("0 0.02 0 0.02 0 0.02", "0 0.05 0 0.05 0 0.05")
            .replace("0.002 0.018 0.002 0.018 0.003 0.018", "0.002 0.048 0.002 0.048 0.003 0.048")
            .replace("lattice sc 0.0041", "lattice sc 0.0029").replace("run 200", "run 1000")
            .replace("%.17g", "%.10g"))  # the template's text precision
    run_deck(tmp_path, deck)
    b = read_dump_binary(tmp_path / "dump.bin")
    F, N = b.data.shape[:2]
    rates = {name: _best_rate(fn, F * N, repeats=3) for name, fn in (
        ("binary_numpy", lambda: read_dump_binary(tmp_path / "dump.bin")),
        ("text_numpy", lambda: read_dump(tmp_path / "dump.txt")),
        ("text_mdanalysis", lambda: read_dump_mdanalysis(tmp_path / "dump.txt")))}
    out = {"frames": F, "atoms": N, "particle_frames_per_cpu_s": rates,
           "ratio_binary_over_mdanalysis": rates["binary_numpy"] / rates["text_mdanalysis"],
           "ratio_binary_over_text_numpy": rates["binary_numpy"] / rates["text_numpy"],
           "load_average_1_5_15": os.getloadavg()}
    path = ROOT / "docs" / "bench" / "dump_binary.json"
    path.write_text(json.dumps(out, indent=2, default=float) + "\n")
    print("\nbinary dump reader:", json.dumps(out, indent=2, default=float))
    assert np.allclose(read_dump(tmp_path / "dump.txt").data, b.data, rtol=1e-9, atol=0)
