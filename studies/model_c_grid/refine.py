"""Model C's roll metrics under grid refinement on one campaign bed: is its verdict a property of the model?

    python studies/model_c_grid/refine.py CASE_DIR --grids 11x17 22x33 44x66 --work runs/model_c_grid \
        --out docs/results/model_c_grid.md

The campaign solves model C on each bed's coarse-graining grid. This study solves the same bed (its
case.toml; the DEM fields and seeds are linked, never copied) on coarser and finer grids, runs
`granconv compare` on each, and tabulates the roll metrics and the field errors against the DEM with
the grid-to-grid differences, so a reader sees which of model C's numbers are converged. Resumable:
each grid is its own run directory, and the solve and compare stages skip an up-to-date output.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

from compare.campaign.grid_check import linked_run_dir

METRICS = [("C_n_rolls_in_bed", "rolls in the bed"), ("C_senses", "senses"),
           ("C_strongest_height_over_bed", "strongest roll height / bed height"),
           ("C_height_over_bed", "mean in-bed roll height / bed height"), ("C_strength_max", r"circulation max \|ψ\|"),
           ("C_flow_left_wall", "left wall"), ("C_flow_middle", "middle"), ("C_flow_right_wall", "right wall"),
           ("C_rel_rms_rho_mean", "rel. rms error of cycle-mean ρ"), ("C_rel_rms_T_g_mean", "rel. rms error of cycle-mean T_g"),
           ("C_verdict", "verdict")]


def granconv(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "granconv", *args], capture_output=True, text=True)


def solve_and_compare(case_dir: Path, run: Path, nx: int, nz: int, max_cycles: int) -> dict:
    linked_run_dir(case_dir, run)
    p = granconv("solve", "C", str(run / "case.toml"), "--out", str(run), "--nx", str(nx), "--nz", str(nz),
                 "--max-cycles", str(max_cycles), "--no-progress")
    (run / "solve_C.log").write_text(p.stdout + p.stderr)
    if p.returncode != 0:
        return {"grid": f"{nx}x{nz}", "failed": (p.stderr.strip().splitlines() or ["?"])[-1]}
    c = granconv("compare", str(run))
    if c.returncode != 0:
        return {"grid": f"{nx}x{nz}", "failed": (c.stderr.strip().splitlines() or ["?"])[-1]}
    row = next(csv.DictReader(open(run / "compare.csv")))
    row.update(strongest_heights(json.loads((run / "compare.json").read_text())))
    stats = json.loads(_attr(run / "solution_C.h5", "stats_json"))
    return {"grid": f"{nx}x{nz}", "row": row, "periods": int(_attr(run / "solution_C.h5", "periods")),
            "convergence": row.get("C_convergence"), "steps": stats.get("steps"), "wall_s": stats.get("wall_s")}


def strongest_heights(result: dict) -> dict:
    """{who}_strongest_height_over_bed: the height of the strongest in-bed roll (compare's csv gives only the
    mean over the in-bed rolls), for the DEM and every model in a compare.json."""
    out = {}
    for who, rolls in result["rolls"].items():
        inbed = [r for r in rolls["rolls"] if r.get("in_bed", True)]
        top = max(inbed, key=lambda r: r["strength"], default=None)
        out[f"{who}_strongest_height_over_bed"] = str(top["height_over_bed"]) if top else ""
    return out


def _attr(path: Path, name: str) -> str:
    import h5py
    with h5py.File(path, "r") as f:
        value = f.attrs[name]
    return value.decode() if isinstance(value, bytes) else str(value)


def _fmt(v: str) -> str:
    try:
        return f"{float(v):.3g}"
    except ValueError:
        return v


def richardson(values: list[float]) -> str:
    """Observed order p and extrapolated value from three grids refined by 2 (coarse first), when monotone."""
    f1, f2, f3 = values
    d12, d23 = f2 - f1, f3 - f2
    if d23 == 0:
        return "equal on the two finer grids"
    if d12 == 0 or d12 * d23 < 0 or abs(d23) >= abs(d12):
        return f"not monotone; the two finer grids differ by {abs(d23):.2g}"
    p = math.log2(abs(d12) / abs(d23))
    ext = f3 + d23 / (2**p - 1)
    return f"order {p:.2f}, extrapolated {ext:.3g}; error of the middle grid {abs(f2 - ext) / abs(ext):.0%}"


def table(case_dir: Path, results: list[dict]) -> str:
    ok = [r for r in results if "row" in r]
    head = "| quantity | DEM (seeds combined) | " + " | ".join(f"C {r['grid']}" for r in results) + " | refinement |"
    lines = [head, "|" + "---|" * (3 + len(results))]
    for key, label in METRICS:
        d = _fmt(ok[0]["row"].get("dem_" + key[2:], "")) if ok else ""  # the same DEM fields on every grid
        cells = [(_fmt(r["row"].get(key, "")) if "row" in r else "failed") for r in results]
        lines.append(f"| {label} | {d} | " + " | ".join(cells) + f" | {_trend(key, results)} |")
    lines.append("| convergence (periods) | | " + " | ".join(f"{r['convergence']} ({r['periods']})" if "row" in r
                                                      else r["failed"] for r in results) + " | |")
    lines.append("| steps, wall s | | " + " | ".join(f"{r.get('steps')}, {r.get('wall_s') or 0:.0f}" if "row" in r else ""
                                             for r in results) + " | |")
    return f"Model C on `{case_dir.name}` under grid refinement (`studies/model_c_grid/refine.py`).\n\n" + "\n".join(lines) + "\n"


def _trend(key: str, results: list[dict]) -> str:
    if len(results) != 3 or not all("row" in r for r in results):
        return ""
    try:
        return richardson([float(r["row"][key]) for r in results])
    except (KeyError, ValueError):
        return ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case_dir", type=Path, help="a campaign case directory (case.toml, fields.h5, seed_K/)")
    ap.add_argument("--grids", nargs="+", default=["11x17", "22x33", "44x66"], help="NXxNZ, coarsest first")
    ap.add_argument("--work", type=Path, required=True, help="directory for one run directory per grid")
    ap.add_argument("--out", type=Path, required=True, help="markdown table to write")
    ap.add_argument("--max-cycles", type=int, default=40)
    a = ap.parse_args(argv)
    results = []
    for g in a.grids:
        nx, nz = (int(v) for v in g.lower().split("x"))
        results.append(solve_and_compare(a.case_dir, a.work / f"{a.case_dir.name}_{nx}x{nz}", nx, nz, a.max_cycles))
        print(results[-1]["grid"], results[-1].get("convergence") or results[-1].get("failed"), flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(table(a.case_dir, results))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
