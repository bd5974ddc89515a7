"""Group per-seed records into per-case summaries: mean ± seed-to-seed standard error."""
from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from compare.campaign.collect import SOURCES

NUMERIC = ("n_rolls", "circulation", "strongest_height_over_bed", "strongest_wall_distance_over_width",
           "strongest_strength", "mean_height_over_bed", "mean_wall_distance_over_width", "walls_down", "walls_up")


def mean_and_error(values) -> dict:
    """Mean, standard error over seeds (std/sqrt(n), ddof = 1) and the count of finite values."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return {"mean": None, "err": None, "n": 0}
    err = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else None
    return {"mean": float(v.mean()), "err": err, "n": int(v.size)}


def summarise_source(records: list[dict], src: str) -> dict:
    rows = [r[src] for r in records if src in r]
    out = {k: mean_and_error([row.get(k) for row in rows]) for k in NUMERIC}
    mids = [row.get("middle") for row in rows]
    out["middle"] = {d: mids.count(d) for d in sorted(set(m for m in mids if m))}
    if src != "dem":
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
        out.append({"group": key, "cases": sorted(r["case"] for r in recs), "seeds": sorted(r["seed"] for r in recs),
                    "gamma": first["gamma"], "aspect_ratio_bed": first["aspect_ratio_bed"],
                    "width_mm": first["width_mm"], "n_grains": first["n_grains"], "cycles": first["cycles"],
                    **{src: summarise_source(recs, src) for src in SOURCES}})
    return sorted(out, key=lambda s: (s["gamma"], s["aspect_ratio_bed"]))
