"""Periodic-orbit accelerator against plain stepping (`make bench`): periods and CPU side by side.

Each case is solved to the periodic criterion twice, with `accelerator = "none"` and
`"anderson"`, from the same start; reported: periods, CPU seconds (process time, so the
machine's load matters less than for wall time), their ratios, and how far the two periodic
orbits are apart. Writes docs/bench/converge.json. Nothing here asserts a timing.
GRANCONV_BENCH_LONG=1 adds the square bed at the fitted T = 0.62, R = 0.22 (≈ 120 periods plain).
"""
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from granconv.case import load_case

from continuum.api import solve_case

from tests.helpers.cli import EXAMPLES

ROOT = Path(__file__).resolve().parents[2]
OUT_JSON = ROOT / "docs/bench/converge.json"
pytestmark = pytest.mark.bench

CASES = [
    ("paper box 24x24, T = R = 10", "paper_reference.toml", {}, 24, 24, 1e-10),
    ("paper box 48x48, T = R = 10", "paper_reference.toml", {}, 48, 48, 1e-10),
]
LONG = [
    ("square bed 26x92, fitted T = 0.62, R = 0.22", "default.toml",
     {"box.width_mm": 30.0, "fill.layers": 30, "box.height_mm": 45.0, "continuum.T": 0.62, "continuum.R": 0.22},
     26, 92, 1e-6),
]


def _solve(case, nx, nz, tol, accelerator):
    t0, w0 = time.process_time(), time.perf_counter()
    sol = solve_case(case, "A", nx=nx, nz=nz, converge="periodic", cycles=3, max_cycles=600, periodic_tol=tol,
                     accelerator=accelerator)
    return sol, time.process_time() - t0, time.perf_counter() - w0


def test_accelerator_against_plain_stepping():
    rows = []
    cases = CASES + (LONG if os.environ.get("GRANCONV_BENCH_LONG") else [])
    for label, file, ov, nx, nz, tol in cases:
        case = load_case(EXAMPLES / file)
        if ov:
            from granconv.case import with_overrides
            case = with_overrides(case, ov)
        solve_case(case, "A", nx=nx, nz=nz, cycles=1, average_cycles=1)  # compile the kernels for this grid
        plain, cpu_p, wall_p = _solve(case, nx, nz, tol, "none")
        fast, cpu_a, wall_a = _solve(case, nx, nz, tol, "anderson")
        drho = float(np.max(np.abs(plain.cycle_mean["rho"] - fast.cycle_mean["rho"])) /
                     np.max(plain.cycle_mean["rho"]))
        rows.append({"case": label, "tol": tol, "load_1min": os.getloadavg()[0],
                     "plain": {"criterion": plain.convergence["convergence"], "periods": plain.convergence["periods"],
                               "cpu_s": cpu_p, "wall_s": wall_p},
                     "anderson": {"criterion": fast.convergence["convergence"], "periods": fast.convergence["periods"],
                                  "cpu_s": cpu_a, "wall_s": wall_a},
                     "period_ratio": plain.convergence["periods"] / fast.convergence["periods"],
                     "cpu_ratio": cpu_p / cpu_a, "orbit_difference_rho": drho})
        print(f"{label}: plain {rows[-1]['plain']['periods']} periods {cpu_p:.1f} s CPU, anderson "
              f"{rows[-1]['anderson']['periods']} periods {cpu_a:.1f} s CPU: ratios periods "
              f"{rows[-1]['period_ratio']:.2f}, CPU {rows[-1]['cpu_ratio']:.2f}; orbits differ by {drho:.2g}")
    OUT_JSON.parent.mkdir(parents=True, exist_ok=True)
    OUT_JSON.write_text(json.dumps({"rows": rows}, indent=1) + "\n")
    assert all(r["plain"]["criterion"] == "periodic" for r in rows)
