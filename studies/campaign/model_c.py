"""Model C on the campaign's beds: solve at the grains' own values on each bed's cg grid, then compare.

    python studies/campaign/model_c.py runs/campaign/aspect runs/campaign/onset [--jobs 2] [--max-cycles 60]
    granconv campaign runs/campaign/aspect runs/campaign/onset --out docs/results/campaign

Model C has no fitted constants, so it needs no fit and reads nothing but the case; it is solved on the
bed's own coarse-graining grid (cg.nx × cg.nz: the DEM's cells, no regridding, 3× cheaper than the
continuum grid), converging to a periodic or stationary state or stopping at `--max-cycles`. Resumable:
the stages skip an up-to-date solution or comparison. A bed whose solve fails (the solver says where,
when and which limit) is listed and left without a model-C comparison; the campaign reports it so.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from granconv.case import load_case


def granconv(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "granconv", *args], capture_output=True, text=True)


def append_log(path: Path, p: subprocess.CompletedProcess) -> None:
    with open(path, "a") as log:
        log.write(p.stdout + p.stderr)


def solve_and_compare(case_dir: Path, max_cycles: int) -> str:
    """One bed: solve C on its cg grid, then compare every model solved there. One summary line."""
    case = load_case(case_dir / "case.toml")
    nx, nz = case["derived"]["cg_nx"], case["derived"]["cg_nz"]
    t0 = time.time()
    p = granconv("solve", "C", str(case_dir / "case.toml"), "--out", str(case_dir), "--nx", str(nx),
                 "--nz", str(nz), "--max-cycles", str(max_cycles), "--no-progress")
    (case_dir / "logs").mkdir(exist_ok=True)
    append_log(case_dir / "logs" / "solve_C.log", p)
    if p.returncode != 0:
        return f"{case_dir.name}: solve C failed ({time.time() - t0:.0f} s): {p.stderr.strip().splitlines()[-1:]}"
    c = granconv("compare", str(case_dir))
    append_log(case_dir / "logs" / "compare.log", c)
    last = (p.stdout + p.stderr).strip().splitlines()[-1:]
    return f"{case_dir.name}: solved C on {nx}×{nz} in {time.time() - t0:.0f} s ({last}); compare exit {c.returncode}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="sweep output directories (case directories below)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--max-cycles", type=int, default=60)
    a = ap.parse_args(argv)
    beds = [d for r in a.runs for d in sorted(r.iterdir()) if (d / "case.toml").is_file() and (d / "fields.h5").is_file()]
    with ThreadPoolExecutor(a.jobs) as pool:
        for line in pool.map(lambda d: solve_and_compare(d, a.max_cycles), beds):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
