"""Model C on the campaign's beds: solve at the grains' own values on each bed's cg grid, then compare.

    python studies/campaign/model_c.py runs/campaign/aspect runs/campaign/onset [--jobs 2] [--max-cycles 60]
        [--beds gamma1- gamma2-]    (only the beds whose directory name contains one of these)
        [--integrator imex]         (the implicit-transport stepper: the step is the advective one alone)
    granconv campaign runs/campaign/aspect runs/campaign/onset --out docs/results/campaign

Model C has no fitted constants, so it needs no fit and reads nothing but the case; it is solved on the
bed's own coarse-graining grid (cg.nx × cg.nz: the DEM's cells, no regridding, 3× cheaper than the
continuum grid; finer in z where the initial bed's hydrostatic scale height needs it, the nz the solver
names in its refusal, as for the low-Γ beds), converging to a periodic or stationary state or stopping at `--max-cycles`.
`--grid-check` also solves and compares each bed on the grid coarsened by 2 (ceil(nx/2) × ceil(nz/2)) in
`<bed>/grid_check_C/` (the case copied, the fields and seeds linked): the campaign then adds the two-grid
error |f_h − f_2h| (Roache's grid convergence index, safety factor 3, formal order 2) to model C's error
bars (compare/campaign/collect.py). Resumable:
the stages skip an up-to-date solution or comparison. A bed whose solve fails (the solver says where,
when and which limit) is listed and left without a model-C comparison; the campaign reports it so.
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from granconv.case import load_case

from compare.campaign.grid_check import grid_check_dir


def granconv(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "granconv", *args], capture_output=True, text=True)


def append_log(path: Path, p: subprocess.CompletedProcess) -> None:
    with open(path, "a") as log:
        log.write(p.stdout + p.stderr)


def solve_c(case_dir: Path, nx: int, nz: int, max_cycles: int, integrator: str | None = None
            ) -> tuple[subprocess.CompletedProcess, int]:
    """Solve C on nx × nz; if the solver refuses nz as too coarse for the scale height, on the nz it names
    (at most 4 tries). Returns the last run and its nz; every run appended to logs/solve_C.log."""
    (case_dir / "logs").mkdir(exist_ok=True)
    for _ in range(4):
        p = granconv("solve", "C", str(case_dir / "case.toml"), "--out", str(case_dir), "--nx", str(nx),
                     "--nz", str(nz), "--max-cycles", str(max_cycles), "--no-progress",
                     *(["--integrator", integrator] if integrator else []))
        append_log(case_dir / "logs" / "solve_C.log", p)
        need = re.search(r"too coarse for the hydrostatic scale height .*allowed: nz >= (\d+)", p.stderr)
        if p.returncode == 0 or need is None or int(need.group(1)) <= nz:
            return p, nz
        nz = int(need.group(1))
    return p, nz


def grid_check(case_dir: Path, nx: int, nz: int, max_cycles: int, integrator: str | None = None) -> str:
    """Solve and compare C on the grid coarsened by 2 (nz no finer than the solver's scale-height floor)."""
    run = grid_check_dir(case_dir, "C")
    nx2 = -(-nx // 2)
    p, nz2 = solve_c(run, nx2, -(-nz // 2), max_cycles, integrator)
    if p.returncode != 0:
        return f"grid check failed: {p.stderr.strip().splitlines()[-1:]}"
    c = granconv("compare", str(run))
    append_log(run / "logs" / "compare.log", c)
    return f"grid check on {nx2}×{nz2}: compare exit {c.returncode}"


def solve_and_compare(case_dir: Path, max_cycles: int, check: bool = False, integrator: str | None = None) -> str:
    """One bed: solve C on its cg grid, then compare every model solved there. One summary line."""
    case = load_case(case_dir / "case.toml")
    nx, nz = case["derived"]["cg_nx"], case["derived"]["cg_nz"]
    t0 = time.time()
    p, nz = solve_c(case_dir, nx, nz, max_cycles, integrator)
    if p.returncode != 0:
        return f"{case_dir.name}: solve C failed ({time.time() - t0:.0f} s): {p.stderr.strip().splitlines()[-1:]}"
    c = granconv("compare", str(case_dir))
    append_log(case_dir / "logs" / "compare.log", c)
    last = (p.stdout + p.stderr).strip().splitlines()[-1:]
    extra = f"; {grid_check(case_dir, nx, nz, max_cycles, integrator)}" if check else ""
    return (f"{case_dir.name}: solved C on {nx}×{nz} in {time.time() - t0:.0f} s ({last}); compare exit {c.returncode}"
            + extra)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="sweep output directories (case directories below)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--max-cycles", type=int, default=60)
    ap.add_argument("--beds", nargs="*", default=[], help="only beds whose directory name contains one of these")
    ap.add_argument("--grid-check", action="store_true", help="also solve and compare on the grid coarsened by 2")
    ap.add_argument("--integrator", help="the time stepper, named (it enters the solve's inputs, so a solution "
                    "with another stepper is not taken as up to date); default: the case's")
    a = ap.parse_args(argv)
    beds = [d for r in a.runs for d in sorted(r.iterdir()) if (d / "case.toml").is_file() and (d / "fields.h5").is_file()
            and (not a.beds or any(b in d.name for b in a.beds))]
    with ThreadPoolExecutor(a.jobs) as pool:
        for line in pool.map(lambda d: solve_and_compare(d, a.max_cycles, a.grid_check, a.integrator), beds):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
