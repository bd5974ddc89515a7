"""One flat record per case directory of a sweep: the rolls of DEM, A and B and their flags."""
from __future__ import annotations

import json
import math
from pathlib import Path

from granconv.case import case_config, load_case
from granconv.artifacts import config_hash
from granconv.errors import InputError

SOURCES = ("dem", "A", "B")


def group_key(case: dict) -> str:
    """Hash of the case without its seed (and name): the cases that differ only by seed share it."""
    cfg = json.loads(json.dumps(case_config(case)))
    cfg["run"].pop("seed", None)
    cfg.pop("name", None)
    cfg.pop("description", None)
    return config_hash(cfg)[:12]


def _mean(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


def roll_metrics(rr: dict) -> dict:
    """Count, strongest-roll position and strength, mean positions and wall flow of one roll result."""
    rolls = [r for r in rr["rolls"] if r.get("in_bed", True)]
    top = max(rolls, key=lambda r: r["strength"], default=None)
    flow = rr.get("flow", {})
    walls = [flow.get(k, {}).get("direction") for k in ("left_wall", "right_wall")]
    return {
        "n_rolls": len(rolls),
        "circulation": rr.get("psi_max_abs"),
        "circulation_err": rr.get("psi_err_median"),
        "strongest_height_over_bed": top["height_over_bed"] if top else None,
        "strongest_wall_distance_over_width": top["wall_distance_over_width"] if top else None,
        "strongest_strength": top["strength"] if top else 0.0,
        "mean_height_over_bed": _mean([r["height_over_bed"] for r in rolls]),
        "mean_wall_distance_over_width": _mean([r["wall_distance_over_width"] for r in rolls]),
        "walls_down": sum(w == "down" for w in walls),
        "walls_up": sum(w == "up" for w in walls),
        "middle": flow.get("middle", {}).get("direction"),
    }


def solution_flags(result: dict, model: str) -> dict:
    """Convergence of the model's solution and quality of its fit, as recorded by compare."""
    sol = (result.get("solutions") or {}).get(model, {})
    fit = (result.get("fits") or {}).get(model) or {}
    return {"converged": sol.get("converged"), "criterion": sol.get("criterion"),
            "fit_converged": fit.get("converged"), "fit_method": fit.get("best_method"),
            "fit": {n: v.get("value") for n, v in (fit.get("best") or {}).items()}}


def case_record(case_dir: Path) -> dict | None:
    """The record of one case directory, or None when its comparison has not run yet."""
    p = case_dir / "compare.json"
    if not p.is_file():
        return None
    try:
        result = json.loads(p.read_text())
    except ValueError:
        raise InputError(f"{p}: not readable JSON") from None
    case = load_case(case_dir / "case.toml")
    rec = {"case": case["name"], "dir": str(case_dir), "group": group_key(case),
           "seed": case["run"]["seed"], "gamma": case["drive"]["gamma"],
           "aspect_ratio_bed": case["derived"]["aspect_ratio_bed"],
           "width_mm": case["box"]["width_mm"], "n_grains": case["derived"].get("n_grains"),
           "cycles": case["run"]["cycles"]}
    for src in SOURCES:
        rr = result.get("rolls", {}).get(src)
        if rr is not None:
            rec[src] = roll_metrics(rr)
            if src != "dem":
                rec[src].update(solution_flags(result, src))
    return rec


def collect(sweep_dirs) -> list[dict]:
    """Records of every case directory (a directory holding case.toml) under the given sweep dirs."""
    out = []
    for d in map(Path, sweep_dirs):
        if not d.is_dir():
            raise InputError(f"campaign: {d} is not a directory")
        for case_toml in sorted(d.rglob("case.toml")):
            rec = case_record(case_toml.parent)
            if rec is not None:
                out.append(rec)
    return out
