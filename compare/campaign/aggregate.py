"""Group per-seed records into per-case summaries: mean ± seed-to-seed standard error.

A quantity measured once per case (a model solved at the case's fitted parameters, or the
DEM's seeds combined) carries the roll finder's own error bar instead (`error_kind`)."""
from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from compare.campaign.collect import SOURCES

NUMERIC = ("n_rolls", "circulation", "strongest_height_over_bed", "strongest_wall_distance_over_width",
           "strongest_strength", "mean_height_over_bed", "mean_wall_distance_over_width", "walls_down", "walls_up",
           "wall_layer_over_d", "wall_layer_over_width", "centre_decay_over_d")


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def mean_and_error(values, own_errors=(), own_kind: str = "roll finder") -> dict:
    """Mean, standard error over seeds (std/sqrt(n), ddof = 1) and the count of finite values;
    a single value keeps its own error bar when it has one (of kind `own_kind`)."""
    v = np.array([x for x in values if _finite(x)], float)
    if v.size == 0:
        return {"mean": None, "err": None, "n": 0, "error_kind": None}
    if v.size > 1:
        return {"mean": float(v.mean()), "err": float(v.std(ddof=1) / math.sqrt(v.size)), "n": int(v.size),
                "error_kind": "seed-to-seed"}
    own = [e for e in own_errors if _finite(e)]
    return {"mean": float(v[0]), "err": float(own[0]) if own else None, "n": 1,
            "error_kind": own_kind if own else None}


def summarise_source(records: list[dict], src: str) -> dict:
    rows = [r[src] for r in records if src in r]
    out = {k: mean_and_error([row.get(k) for row in rows], [row.get(f"{k}_err") for row in rows],
                             "roll finder + two-grid" if any(row.get(f"{k}_grid_err") is not None for row in rows)
                             else "roll finder") for k in NUMERIC}
    mids = [row.get("middle") for row in rows]
    out["middle"] = {d: mids.count(d) for d in sorted(set(m for m in mids if m))}
    if src not in ("dem", "dem_combined"):
        out["converged"] = sum(bool(row.get("converged")) for row in rows)
        out["fit_converged"] = sum(bool(row.get("fit_converged")) for row in rows)
        names = sorted({n for row in rows for n in (row.get("fit") or {})})
        out["fit"] = {n: mean_and_error([(row.get("fit") or {}).get(n) for row in rows]) for n in names}
    out["seeds"] = len(rows)
    return out


def aggregate(records: list[dict]) -> list[dict]:
    """One summary per group (same case but the seed), sorted by Γ then bed aspect ratio."""
    groups = defaultdict(list)
    for r in records:
        groups[r["group"]].append(r)
    out = []
    for key, recs in groups.items():
        first = recs[0]
        seeds = sorted(r["seed"] for r in recs if r["seed"] is not None)
        out.append({"group": key, "cases": sorted({r["case"] for r in recs}), "seeds": seeds,
                    "gamma": first["gamma"], "aspect_ratio_bed": first["aspect_ratio_bed"],
                    "width_mm": first["width_mm"], "n_grains": first["n_grains"], "cycles": first["cycles"],
                    **{src: summarise_source(recs, src) for src in SOURCES},
                    "dem_combined": summarise_source(recs, "dem_combined"),
                    "fits": next((r["fits"] for r in recs if r.get("fits")), {})})
    return sorted(out, key=lambda s: (s["gamma"], s["aspect_ratio_bed"]))


def present_sources(groups: list[dict]) -> list[str]:
    """DEM, then each model that at least one case was compared with or fitted to."""
    return ["dem"] + [src for src in SOURCES[1:]
                      if any(g.get(src, {}).get("seeds") or (g.get("fits") or {}).get(src) for g in groups)]
