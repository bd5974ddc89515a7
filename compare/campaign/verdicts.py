"""The paper's claims and the campaign's questions, each answered for DEM, model A and model B.

Every answer is a number with its seed-to-seed error bar and a reading of it; a claim holds for
a source only when the effect exceeds twice its error bar (a "not resolved" answer is given
otherwise, never a guess).
"""
from __future__ import annotations

import math

from compare.campaign.collect import SOURCES


def _val(g, src, key):
    m = g[src][key]
    return m["mean"], (m["err"] if m["err"] is not None else math.nan)


def _difference(a, b):
    (va, ea), (vb, eb) = a, b
    if va is None or vb is None:
        return None, None
    return vb - va, math.hypot(ea, eb) if math.isfinite(ea) and math.isfinite(eb) else math.nan


def _reading(d, e, positive: str, negative: str) -> str:
    if d is None:
        return "no rolls to measure"
    if not math.isfinite(e):
        return "no error bar (one seed)"
    if abs(d) <= 2 * e:
        return "not resolved (|effect| ≤ 2σ)"
    return positive if d > 0 else negative


def surface_claim(groups: list[dict]) -> dict:
    """Rolls move to the surface when the bed is twice as tall: height/bed at AR ≈ 2 minus AR ≈ 1."""
    square = min(groups, key=lambda g: abs(g["aspect_ratio_bed"] - 1.0))
    tall = min(groups, key=lambda g: abs(g["aspect_ratio_bed"] - 2.0))
    row = {"claim": "rolls move to the surface when the bed is twice as tall (model B, paper)",
           "measure": f"Δ(height of strongest roll / bed height), AR {square['aspect_ratio_bed']:.2f} → "
                      f"{tall['aspect_ratio_bed']:.2f}"}
    for src in SOURCES:
        d, e = _difference(_val(square, src, "strongest_height_over_bed"), _val(tall, src, "strongest_height_over_bed"))
        row[src] = {"value": d, "err": e, "reading": _reading(d, e, "moves up", "moves down")}
    return row


def wide_box_claim(groups: list[dict]) -> dict:
    """In wide beds bulk rolls die and wall rolls survive: wall distance / width in the widest bed."""
    wide = min(groups, key=lambda g: g["aspect_ratio_bed"])
    row = {"claim": "in wide beds bulk rolls die, wall rolls survive (model B, paper)",
           "measure": f"strongest roll's wall distance / width at AR {wide['aspect_ratio_bed']:.2f} (wall roll: < 0.15)"}
    for src in SOURCES:
        v, e = _val(wide, src, "strongest_wall_distance_over_width")
        n, _ = _val(wide, src, "n_rolls")
        if v is None:
            reading = "no rolls"
        elif math.isfinite(e) and v + 2 * e < 0.15:
            reading = "wall rolls only"
        elif math.isfinite(e) and v - 2 * e > 0.15:
            reading = "bulk rolls present"
        else:
            reading = "not resolved"
        row[src] = {"value": v, "err": e, "n_rolls": n, "reading": reading}
    return row


def sense_claim(groups: list[dict]) -> dict:
    """Grains sink along the side walls (experiments: Knight et al. 1993, Ehrichs et al. 1995)."""
    row = {"claim": "grains sink along both side walls (experiments)",
           "measure": "side walls with significant downflow, of 2, averaged over every case and seed"}
    for src in SOURCES:
        vals = [g[src]["walls_down"]["mean"] for g in groups if g[src]["walls_down"]["mean"] is not None]
        ups = [g[src]["walls_up"]["mean"] for g in groups if g[src]["walls_up"]["mean"] is not None]
        v = sum(vals) / len(vals) if vals else None
        u = sum(ups) / len(ups) if ups else None
        reading = "no data" if v is None else ("down at the walls" if v > 1.5 else
                                               "up at the walls" if (u or 0) > 1.5 else "mixed")
        row[src] = {"value": v, "walls_up": u, "reading": reading}
    return row


def experiment_claim(groups: list[dict]) -> dict:
    """The experiments' picture (Knight et al. 1993, Ehrichs et al. 1995): down in a thin layer at the
    walls, up in the middle, the upflow decaying roughly exponentially with depth."""
    row = {"claim": "down in a thin layer at the walls, up in the middle, decaying with depth (experiments)",
           "measure": "wall downflow layer / d and central decay length λ / d, mean over cases (± seed error)"}
    layers = [g["dem"]["wall_layer_over_d"] for g in groups if g["dem"].get("wall_layer_over_d", {}).get("mean") is not None]
    decays = [g["dem"]["centre_decay_over_d"] for g in groups if g["dem"].get("centre_decay_over_d", {}).get("mean") is not None]
    mid_up = sum(g["dem"]["middle"].get("up", 0) for g in groups)
    mid_all = sum(sum(g["dem"]["middle"].values()) for g in groups)

    def pooled(ms):
        if not ms:
            return None, None
        errs = [m["err"] for m in ms if m["err"] is not None]
        return (sum(m["mean"] for m in ms) / len(ms),
                math.sqrt(sum(e * e for e in errs)) / len(errs) if errs else None)
    wl, wl_e = pooled(layers)
    lam, lam_e = pooled(decays)
    parts = [f"wall layer {wl:.1f} ± {wl_e or math.nan:.1f} d in {len(layers)} of {len(groups)} cases" if wl else
             "no wall downflow layer", f"central upflow decays, λ = {lam:.1f} ± {lam_e or math.nan:.1f} d in "
             f"{len(decays)} cases" if lam else "no resolved depth decay",
             f"middle up in {mid_up} of {mid_all} runs"]
    row["dem"] = {"value": wl, "err": wl_e, "decay": lam, "decay_err": lam_e, "reading": "; ".join(parts)}
    return row


def onset_claim(onset: dict | None, models: dict | None = None) -> dict:
    """Model A's supercritical onset at Γc = 1.12 (paper, T = R = 10) against the DEM's measured onset,
    and each solved model's onset by the same law and fit (`onset_models`)."""
    row = {"claim": "convection sets in at Γc = 1.12 (model A, paper parameters)",
           "measure": "onset Γc from S = S0 + A(Γ − Γc)^β; bootstrap over seeds (DEM), over the solutions' "
                      "error bars (models)"}
    row["dem"] = _onset_reading(onset, "no onset sweep")
    for src, fit in (models or {}).items():
        row[src] = _onset_reading(fit, "no onset sweep")
    return row


def _onset_reading(onset: dict | None, missing: str) -> dict:
    if not onset or onset.get("status") != "ok":
        why = (onset or {}).get("status", missing)
        if onset and "gammas" in onset:
            why += f" ({onset['n_gamma']}: Γ = {', '.join(f'{g:g}' for g in onset['gammas'])})"
        return {"reading": why}
    if onset["sharp_onset"]:
        reading = f"sharp onset at Γc = {onset['gamma_c']:.2f} ± {onset.get('gamma_c_err', math.nan):.2f}"
    elif onset.get("delta_aic", 0.0) > 2.0 and not onset.get("bracketed", True):
        g = onset["gammas"]
        reading = (f"threshold not bracketed: Γc = {onset['gamma_c']:.2f} has {onset['plateau_points']} of the "
                   f"Γ = {g[0]:g}–{g[-1]:g} below it, so it moves with the lowest Γ; rolls at every Γ solved, "
                   f"an onset (if any) at Γ ≤ {g[1]:g}")
    else:
        reading = "no evidence of a sharp onset (smooth law as good, ΔAIC ≤ 2)"
    return {"value": onset.get("gamma_c"), "err": onset.get("gamma_c_err"), "beta": onset.get("beta"),
            "beta_err": onset.get("beta_err"), "reading": reading}


PRIMARY = {"A": ("T", "R"), "B": ("c0_sq", "mu", "tau"), "C": ()}


def not_judged(groups: list[dict], src: str) -> str | None:
    """Why a model has no rolls to compare in these cases: its fits (unusable, or not run), or None."""
    if src == "dem" or any(g[src]["n_rolls"]["n"] for g in groups):
        return None
    fits = [g.get("fits", {}).get(src) for g in groups]
    fits = [f for f in fits if f]
    if not fits:
        return "not solved in this campaign"
    unusable = [f for f in fits if not f["converged"]]
    if not unusable:
        return "fitted, not yet solved"
    fves = [v for f in unusable for k, v in f["fve"].items() if k == "pressure" and isinstance(v, (int, float))]
    span = f" (pressure law explains {min(fves):.0%}–{max(fves):.0%} of the variance)" if fves else ""
    return f"not judged: no usable fit in {len(unusable)} of {len(fits)} cases{span}"


def with_not_judged(row: dict, groups: list[dict]) -> dict:
    for src in SOURCES[1:]:
        why = not_judged(groups, src)
        if why:
            row[src] = {**row.get(src, {}), "value": None, "err": None, "reading": why}
    return row


def _spread(values: list[tuple[float, float]]) -> tuple[float, float]:
    """(max/min of the values, largest pairwise difference in units of its combined error)."""
    vals = [(v, e) for v, e in values if isinstance(v, (int, float)) and v > 0]
    if len(vals) < 2:
        return math.nan, math.nan
    ratio = max(v for v, _ in vals) / min(v for v, _ in vals)
    z = max(abs(a - b) / math.hypot(ea or 0.0, eb or 0.0) if (ea or eb) else math.inf
            for i, (a, ea) in enumerate(vals) for b, eb in vals[i + 1:])
    return ratio, z


def constants_claim(groups: list[dict]) -> dict:
    """The models' premise: one set of constants (T, R; c0², μ, τ) for every bed and drive."""
    row = {"claim": "one set of constants describes every bed (the models' premise: T, R / c0², μ, τ fixed)",
           "measure": "fitted first parameter across the cases: max/min and largest difference in σ; "
                      "variance the fitted laws explain"}
    row["dem"] = {"reading": "–"}
    for src in SOURCES[1:]:
        fits = [g.get("fits", {}).get(src) for g in groups]
        fits = [f for f in fits if f]
        if not fits or not PRIMARY.get(src):
            row[src] = {"reading": "no fits"}
            continue
        name = PRIMARY[src][0]
        vals = [(f["params"].get(name, {}).get("value"), f["params"].get(name, {}).get("err")) for f in fits]
        ratio, z = _spread(vals)
        fves = [v for f in fits for k, v in f["fve"].items() if k == "pressure" and isinstance(v, (int, float))]
        fve = f"; pressure law explains {min(fves):.0%}–{max(fves):.0%}" if fves else ""
        usable = sum(f["converged"] for f in fits)
        verdict = ("varies beyond its error bars" if z > 2 else "consistent within 2σ") if math.isfinite(z) else "one case"
        row[src] = {"value": ratio, "err": None, "z": z,
                    "reading": f"{name} {verdict} (×{ratio:.2f}, {z:.0f}σ){fve}; usable fits {usable}/{len(fits)}"}
    return row


def verdict_table(aspect_groups: list[dict], onset_groups: list[dict], onset: dict | None,
                  models: dict | None = None) -> list[dict]:
    rows = []
    everything = aspect_groups + [g for g in onset_groups if g not in aspect_groups]
    if len({round(g["aspect_ratio_bed"], 2) for g in aspect_groups}) >= 2:
        rows += [with_not_judged(surface_claim(aspect_groups), aspect_groups),
                 with_not_judged(wide_box_claim(aspect_groups), aspect_groups)]
    rows.append(with_not_judged(sense_claim(everything), everything))
    rows.append(with_not_judged(experiment_claim(everything), everything))
    rows.append(with_not_judged(onset_claim(onset, models), onset_groups or everything))
    if any(g.get("fits") for g in everything):
        rows.append(constants_claim(everything))
    return rows
