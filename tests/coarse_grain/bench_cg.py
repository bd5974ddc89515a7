"""Coarse-graining speed, side by side in one run (make bench): numba deposit vs the plain direct sum.

Geometry of dem_cases/examples/paper_reference.toml (a 49.7 d square box, its 64 x 64
continuum grid), Lucy w = 2 d (cut-off 4 d), the six deposited fields of the pipeline
(volume, mass flux, momentum flux). Writes docs/bench/cg.json and prints the numbers.
Collected by pytest as a bench_*.py file (pyproject.toml, python_files).
"""
import json
import os
import platform
import time

import numpy as np
import pytest

from coarse_grain.kernels import PARITY_X, PARITY_Z, Depositor
from granconv.case import load_case
from granconv.fields import Grid

from tests.helpers.cli import EXAMPLES, ROOT
from tests.helpers.cg import direct_sum

NAMES = ("m", "jx", "jz", "kxx", "kxz", "kzz")
TARGET = 1e7


def _best(fn, n_items, repeats=5):
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = max(best, n_items / (time.perf_counter() - t))
    return best


def _frames(W, H, n, F, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, W, (F, n))
    z = rng.uniform(0, H, (F, n))
    a = rng.normal(size=(F, n, 6))
    return x, z, a


@pytest.mark.bench
def test_bench_cg_deposit_vs_direct_sum(tmp_path):
    case = load_case(EXAMPLES / "paper_reference.toml")
    dv = case["derived"]
    W, H = dv["continuum_width"], dv["continuum_height"]
    u_len_mm = dv["unit_length_m"] * 1e3
    d = case["grains"]["diameter_mm"] / u_len_mm
    grid = Grid(W, H, 64, 64)
    w = 2.0 * d
    n = int(dv["n_grains"])
    F = 20
    x, z, a = _frames(W, H, n, F)
    results = {}
    for kind in ("lucy", "gaussian"):
        dep = Depositor(grid, kind, w if kind == "lucy" else w / 2, NAMES)
        dep.deposit(x[0], z[0], a[0])  # compile

        def run_all():
            for k in range(F):
                dep.deposit(x[k], z[k], a[k])

        results[kind] = _best(run_all, n * F)
    # rho only (one field) for reference
    dep1 = Depositor(grid, "lucy", w, ("m",))
    a1 = np.ascontiguousarray(a[..., :1])
    results["lucy_rho_only"] = _best(lambda: [dep1.deposit(x[k], z[k], a1[k]) for k in range(F)], n * F)
    # the plain direct sum on a subset (it is slow), same geometry and kernel
    m = 60
    px, pz = PARITY_X, PARITY_Z
    direct = _best(lambda: direct_sum(grid, "lucy", w, x[0, :m], z[0, :m], a[0, :m],
                                      [px[q] for q in NAMES], [pz[q] for q in NAMES]), m, repeats=3)
    # consistency of the two on that subset
    fast = Depositor(grid, "lucy", w, NAMES).deposit(x[0, :m], z[0, :m], a[0, :m])
    ref = direct_sum(grid, "lucy", w, x[0, :m], z[0, :m], a[0, :m], [px[q] for q in NAMES], [pz[q] for q in NAMES])
    assert np.max(np.abs(fast - ref)) < 1e-12 * np.max(np.abs(ref))
    # the whole stage on a synthetic particles.h5 of the same geometry (reading, deposit, averaging, writing)
    from coarse_grain.pipeline import run_cg
    from tests.helpers.cg import write_particles

    cycles, P = 16, 16  # long enough that the fixed cost of writing the output is amortised
    Fp = cycles * P
    rng = np.random.default_rng(1)
    pos = np.stack([rng.uniform(0, W, (Fp, n)), rng.uniform(0, case["box"]["gap_mm"] / u_len_mm, (Fp, n)),
                    rng.uniform(0, H, (Fp, n))], axis=2)
    vel = rng.normal(size=(Fp, n, 3))
    raw = {k: v for k, v in case.items() if k != "derived"}
    raw["run"] = dict(raw["run"], cycles=cycles, transient_cycles=1, phases_per_cycle=P)
    raw["cg"] = dict(raw["cg"], nx=64, nz=64)
    from granconv.case import validate
    pcase = validate(raw)
    r = np.full(n, 0.5 * d)
    write_particles(tmp_path / "p.h5", pcase, pos, vel, r)
    run_cg(tmp_path / "p.h5", tmp_path / "warm.h5", progress=False, log=lambda m: None)
    t = time.perf_counter()
    run_cg(tmp_path / "p.h5", tmp_path / "f.h5", progress=False, log=lambda m: None, force=True)
    stage = n * (cycles - 1) * P / (time.perf_counter() - t)
    out = {
        "geometry": f"paper_reference box {W:.2f} x {H:.2f} (= {W / d:.1f} d), grid 64 x 64, {n} grains, {F} frames",
        "kernel": "lucy w = 2 d (cut-off 4 d); gaussian w = 1 d (cut-off 3 d)",
        "fields_deposited": list(NAMES),
        "particle_frames_per_s": {
            "numba_lucy_6_fields": results["lucy"],
            "numba_gaussian_6_fields": results["gaussian"],
            "numba_lucy_rho_only": results["lucy_rho_only"],
            "direct_sum_lucy_6_fields": direct,
            "whole_cg_stage_lucy": stage,
        },
        "ratio_numba_over_direct_sum": results["lucy"] / direct,
        "target_particle_frames_per_s": TARGET,
        "target_met": bool(results["lucy"] >= TARGET),
        "load_average_1min": os.getloadavg()[0],
        "cpu": platform.processor() or platform.machine(),
        "note": "one core; best of repeats; the machine is shared, so absolute numbers vary with load, the ratio less",
    }
    path = ROOT / "docs" / "bench" / "cg.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print("\ncoarse-graining bench:", json.dumps(out, indent=2))
    assert out["ratio_numba_over_direct_sum"] >= 30
