"""One flat record per DEM run of a sweep (the rolls of its fields) and one per comparison.

Two layouts are read. Per-seed cases (`run.seed` on an axis): every case directory holds its
own compare.json, one record per seed, DEM and models alike. Seeded cases (`seeds = [...]` in
the sweep file): the DEM rolls come from each `seed_K/fields.h5` (found here with the same roll
finder compare uses), so the DEM error bars are seed-to-seed; the models come from the case's
compare.json against the seeds' combined fields, one record per case (seed = None), with the
roll finder's own error bars. DEM records are written as soon as a seed's fields exist: the
campaign is DEM first, the models follow when their stages have run.

Grid error: where a case directory holds `grid_check_<model>/compare.json` (the same bed solved and
compared on the grid coarsened by 2; studies/campaign/model_c.py --grid-check), the model's roll
metrics carry the two-grid error |f_h − f_2h| (Roache's grid convergence index with safety factor 3 and
formal order 2: 3|f_h − f_2h|/(2² − 1)) as `<metric>_grid_err`, added in quadrature to `<metric>_err`.
Without it a solution's error bar is the roll finder's alone (the periodic residual).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from granconv.case import case_config, load_case, units_of
from granconv.artifacts import config_hash
from granconv.errors import InputError
from granconv.fields import read_fields

from compare.comparison.rolls import find_rolls
from compare.comparison.summary import finite_mean
from compare.campaign.grid_check import GRID_CHECK_PREFIX
from compare.campaign.profiles import flow_profile

SOURCES = ("dem", "A", "B", "C")  # C: when the sweep solves it
GRID_CHECKED = ("circulation", "strongest_height_over_bed", "strongest_wall_distance_over_width",
                "strongest_strength", "mean_height_over_bed", "mean_wall_distance_over_width")


def group_key(case: dict) -> str:
    """Hash of the case without its seed (and name): the cases that differ only by seed share it."""
    cfg = json.loads(json.dumps(case_config(case)))
    cfg["run"].pop("seed", None)
    cfg.pop("name", None)
    cfg.pop("description", None)
    return config_hash(cfg)[:12]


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
        "strongest_height_over_bed_err": top.get("height_over_bed_err") if top else None,
        "strongest_wall_distance_over_width": top["wall_distance_over_width"] if top else None,
        "strongest_strength": top["strength"] if top else 0.0,
        "strongest_strength_err": top.get("strength_err") if top else None,
        "mean_height_over_bed": finite_mean([r["height_over_bed"] for r in rolls]),
        "mean_wall_distance_over_width": finite_mean([r["wall_distance_over_width"] for r in rolls]),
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


def _case_fields(case: dict, case_dir: Path) -> dict:
    return {"case": case["name"], "dir": str(case_dir), "group": group_key(case),
            "seed": case["run"]["seed"], "gamma": case["drive"]["gamma"],
            "aspect_ratio_bed": case["derived"]["aspect_ratio_bed"],
            "width_mm": case["box"]["width_mm"], "n_grains": case["derived"].get("n_grains"),
            "cycles": case["run"]["cycles"]}


def _compare_json(case_dir: Path) -> dict | None:
    p = case_dir / "compare.json"
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except ValueError:
        raise InputError(f"{p}: not readable JSON") from None


def dem_metrics_of(fields_path: Path, case: dict) -> dict:
    """Roll metrics and flow profile of one seed's fields.h5, with the bed height compare uses."""
    fs = read_fields(fields_path, "fields")
    u = units_of(case)
    bed = min(u.length(case["derived"]["bed_height_mm"] * 1e-3), fs.grid.height)
    d = u.length(case["grains"]["diameter_mm"] * 1e-3)
    return {**roll_metrics(find_rolls(fs, bed_height=bed).to_dict()),
            **flow_profile(fs, bed, float(case["cg"]["density_floor"]), d)}


def seeded_records(case_dir: Path, case: dict, result: dict | None) -> list[dict]:
    """Seeded layout: one DEM record per seed_K/fields.h5, one model record from compare.json."""
    out = []
    for seed_toml in sorted(case_dir.glob("seed_*/case.toml")):
        fields = seed_toml.parent / "fields.h5"
        if fields.is_file():
            seed_case = load_case(seed_toml)
            out.append({**_case_fields(seed_case, case_dir), "group": group_key(case),
                        "dem": dem_metrics_of(fields, seed_case)})
    fits = {m: f for m in SOURCES[1:] if (f := fit_summary(case_dir, m)) is not None}
    if result is not None or fits:
        rec = {**_case_fields(case, case_dir), "seed": None, "combined": True, "fits": fits}
        result = result or {}
        rec.update(_model_metrics(result, case_dir))
        rr = result.get("rolls", {}).get("dem")
        if rr is not None:
            rec["dem_combined"] = roll_metrics(rr)
        elif (case_dir / "fields.h5").is_file():  # the seeds combined, not compared yet
            rec["dem_combined"] = dem_metrics_of(case_dir / "fields.h5", case)
        out.append(rec)
    return out


def fit_summary(case_dir: Path, model: str) -> dict | None:
    """What fit_<model>.json says: best method, values ± errors, whether usable, variance explained."""
    p = case_dir / f"fit_{model}.json"
    if not p.is_file():
        return None
    try:
        rec = json.loads(p.read_text())
    except ValueError:
        raise InputError(f"{p}: not readable JSON") from None
    method = (rec.get("methods") or {}).get(rec.get("best_method"), {})
    relations = (method.get("extra") or {}).get("relations") or {}
    params = {n: {"value": e.get("value"), "err": max([x for x in (e.get("stderr"), e.get("stderr_bootstrap"))
                                                      if isinstance(x, (int, float))], default=None)}
              for n, e in (rec.get("best") or {}).items() if isinstance(e, dict)}
    return {"method": rec.get("best_method"), "converged": bool(rec.get("converged")), "params": params,
            "fve": {k: v.get("fve") for k, v in relations.items() if isinstance(v, dict)},
            "message": str(rec.get("message") or method.get("message") or "")}


def _model_metrics(result: dict, case_dir: Path | None = None) -> dict:
    rec = {}
    for src in SOURCES[1:]:
        rr = result.get("rolls", {}).get(src)
        if rr is not None:
            rec[src] = {**roll_metrics(rr), **solution_flags(result, src)}
            coarse = _compare_json(case_dir / f"{GRID_CHECK_PREFIX}{src}") if case_dir is not None else None
            if coarse is not None and coarse.get("rolls", {}).get(src) is not None:
                rec[src].update(with_grid_error(rec[src], roll_metrics(coarse["rolls"][src]), coarse, src))
    return rec


def with_grid_error(fine: dict, coarse: dict, coarse_result: dict, src: str) -> dict:
    """`<metric>_grid_err` = |fine − coarse| for the GRID_CHECKED metrics, added in quadrature to
    `<metric>_err`; a metric the coarse grid lacks (no roll there) gets no grid error (None)."""
    out = {"grid_check": {"coarse_n_rolls": coarse["n_rolls"], "coarse_middle": coarse["middle"],
                          "coarse_converged": (coarse_result.get("convergence") or {}).get(src, {}).get("converged")}}
    for k in GRID_CHECKED:
        f, c = fine.get(k), coarse.get(k)
        if not (isinstance(f, (int, float)) and isinstance(c, (int, float))):
            out[f"{k}_grid_err"] = None
            continue
        g = abs(f - c)
        own = fine.get(f"{k}_err")
        out[f"{k}_grid_err"] = g
        out[f"{k}_err"] = math.hypot(own, g) if isinstance(own, (int, float)) and math.isfinite(own) else g
    return out


def case_records(case_dir: Path) -> list[dict]:
    """The records of one case directory (see the module doc); [] when nothing has run yet."""
    case = load_case(case_dir / "case.toml")
    result = _compare_json(case_dir)
    if any(case_dir.glob("seed_*/case.toml")):
        return seeded_records(case_dir, case, result)
    if result is None:
        return []
    rec = _case_fields(case, case_dir)
    rr = result.get("rolls", {}).get("dem")
    if rr is not None:
        rec["dem"] = roll_metrics(rr)
    rec.update(_model_metrics(result, case_dir))
    return [rec]


def collect(sweep_dirs) -> list[dict]:
    """Records of every case directory (a directory holding case.toml) under the given sweep dirs."""
    out = []
    for d in map(Path, sweep_dirs):
        if not d.is_dir():
            raise InputError(f"campaign: {d} is not a directory")
        for case_toml in sorted(d.rglob("case.toml")):
            parent = case_toml.parent
            if (parent.name.startswith("seed_") or parent.name.startswith(GRID_CHECK_PREFIX)) \
                    and (parent.parent / "case.toml").is_file():
                continue  # a seed or the coarse-grid check of a case: read with its case
            out.extend(case_records(case_toml.parent))
    return out
