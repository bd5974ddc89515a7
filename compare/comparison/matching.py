"""Roll-by-roll matching of a model's rolls to the DEM's, and the verdict per model.

Only rolls inside the bed (centre at or below the bed height) are matched. Matching: the assignment (scipy linear_sum_assignment) minimising total centre distance,
pairs of opposite sense forbidden. A pair agrees when the centres are closer than
tol = max(2·√(σx,d² + σz,d² + σx,m² + σz,m²), one cell diagonal).
Both error bars: before matching, each roll's strength is compared with the two sources' σψ at
its centre, σ = √(σψ,own² + σψ,other²) (`strength_err_joint`, set by the compare stage); a roll
below K_SIGMA of that is one the other source could not have seen, and is left out of the count
(listed in `hidden_dem` / `hidden_model`).
Verdict, per model:
  "agrees"          same number of rolls, every pair of the same sense within tol, and the
                    same flow direction (up/down/none) at both walls and in the middle;
  "rolls misplaced" same number and senses, but a centre outside tol or a wall flow that differs;
  "different rolls" a different number of rolls or of senses;
  "not converged"   the solution met neither convergence criterion (docs/formats.md): its rolls
                    are listed but never judged;
  "not fitted"      the solution is at the case values although the model has parameters to fit
                    (no fit, or an unusable one): a model is judged only at parameters fitted to
                    the DEM, so its rolls are listed but never judged.
Also reported, `dominant`: the strongest roll of each sense in DEM vs model (centre distance,
height/bed and wall-distance differences, strength ratio), which stays meaningful when a
noise-free model shows extra weak rolls that the DEM's error bars would hide.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from granconv.fields import Grid

VERDICT_RANK = {"agrees": 0, "rolls misplaced": 1, "different rolls": 2, "not converged": 3, "not fitted": 4}
UNJUDGED = ("not converged", "not fitted")  # verdicts whose rolls are listed, never judged
K_JOINT = 3.0   # a roll must stand this many joint standard errors above zero to be counted


def _visible(r: dict) -> bool:
    err = r.get("strength_err_joint")
    return err is None or not err > 0 or r["strength"] >= K_JOINT * err


def match_rolls(dem: dict, mod: dict, grid: Grid, *, converged: bool = True, fitted: bool = True) -> dict:
    """Match the rolls of two roll-finder results (RollResult.to_dict()) that lie inside the bed.

    Rolls above the bed height (a continuum box filled to the lid has material where the
    DEM has none) are left out of the match and of the verdict; they stay listed in `rolls`.
    A solution that is not `converged` gets the verdict "not converged" whatever its rolls, one
    that is not `fitted` (case values of a model with parameters to fit) "not fitted".
    """
    in_d = [k for k, r in enumerate(dem["rolls"]) if r.get("in_bed", True)]
    in_m = [k for k, r in enumerate(mod["rolls"]) if r.get("in_bed", True)]
    id_d = [k for k in in_d if _visible(dem["rolls"][k])]
    id_m = [k for k in in_m if _visible(mod["rolls"][k])]
    rd, rm = [dem["rolls"][k] for k in id_d], [mod["rolls"][k] for k in id_m]
    cell = float(np.hypot(grid.dx, grid.dz))
    pairs, unmatched_d, unmatched_m = [], list(range(len(rd))), list(range(len(rm)))
    if rd and rm:
        big = 1e9
        C = np.full((len(rd), len(rm)), big)
        for i, a in enumerate(rd):
            for j, b in enumerate(rm):
                if a["sense"] == b["sense"]:
                    C[i, j] = np.hypot(a["x"] - b["x"], a["z"] - b["z"])
        ii, jj = linear_sum_assignment(C)
        for i, j in zip(ii, jj):
            if C[i, j] >= big:
                continue
            a, b = rd[i], rm[j]
            err = np.sqrt(sum((r.get(k) or 0.0) ** 2 for r in (a, b) for k in ("x_err", "z_err")))
            tol = max(2 * err, cell)
            d = float(C[i, j])
            pairs.append({"dem": id_d[i], "model": id_m[j], "sense": a["sense"], "distance": d, "tolerance": float(tol),
                          "within": bool(d <= tol), "dx": b["x"] - a["x"], "dz": b["z"] - a["z"],
                          "d_height_over_bed": b["height_over_bed"] - a["height_over_bed"],
                          "d_wall_distance": b["wall_distance"] - a["wall_distance"]})
            unmatched_d.remove(i)
            unmatched_m.remove(j)
    # the strongest roll of each sense, DEM vs model: a comparison that survives extra weak rolls
    dominant = {}
    for sense in ("ccw", "cw"):
        cd = [k for k in id_d if dem["rolls"][k]["sense"] == sense]
        cm = [k for k in id_m if mod["rolls"][k]["sense"] == sense]
        if cd and cm:
            a = max((dem["rolls"][k] for k in cd), key=lambda r: r["strength"])
            b = max((mod["rolls"][k] for k in cm), key=lambda r: r["strength"])
            dominant[sense] = {"distance": float(np.hypot(a["x"] - b["x"], a["z"] - b["z"])),
                               "d_height_over_bed": b["height_over_bed"] - a["height_over_bed"],
                               "d_wall_distance": b["wall_distance"] - a["wall_distance"],
                               "strength_ratio": b["strength"] / a["strength"] if a["strength"] else None}
        else:
            dominant[sense] = None
    flows = {k: (dem["flow"][k]["direction"], mod["flow"][k]["direction"]) for k in dem["flow"]}
    flow_same = all(a == b for a, b in flows.values())
    same_count = len(rd) == len(rm)
    senses_same = sorted(r["sense"] for r in rd) == sorted(r["sense"] for r in rm)
    if not fitted:
        verdict = "not fitted"
    elif not converged:
        verdict = "not converged"
    elif same_count and senses_same and not unmatched_d and all(p["within"] for p in pairs) and flow_same:
        verdict = "agrees"
    elif same_count and senses_same and not unmatched_d:
        verdict = "rolls misplaced"
    else:
        verdict = "different rolls"
    return {
        "pairs": pairs, "unmatched_dem": [id_d[i] for i in unmatched_d],
        "unmatched_model": [id_m[j] for j in unmatched_m],
        "n_dem": len(rd), "n_model": len(rm), "flow": {k: {"dem": a, "model": b} for k, (a, b) in flows.items()},
        "hidden_dem": [k for k in in_d if k not in id_d], "hidden_model": [k for k in in_m if k not in id_m],
        "flow_same": flow_same, "dominant": dominant, "mean_distance": float(np.mean([p["distance"] for p in pairs])) if pairs else None,
        "verdict": verdict,
    }


def best_model(matches: dict) -> str | None:
    """The model whose verdict ranks best (ties: smaller mean centre distance); None if none agree at all."""
    if not matches:
        return None
    def key(item):
        m = item[1]
        return (VERDICT_RANK[m["verdict"]], m["mean_distance"] if m["mean_distance"] is not None else np.inf)
    name, m = min(matches.items(), key=key)
    return name if m["verdict"] in ("agrees", "rolls misplaced") else None


def best_model_text(result: dict) -> str:
    """What a reader is told: the best model, "neither" when models were judged and none agrees,
    "none judged" when no model's solution could be judged (not converged, not fitted)."""
    if result.get("best_model"):
        return str(result["best_model"])
    verdicts = [m["verdict"] for m in (result.get("matches") or {}).values()]
    judged = [v for v in verdicts if v not in UNJUDGED]
    return "neither" if judged or not verdicts else "none judged"
