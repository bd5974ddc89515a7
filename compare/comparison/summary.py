"""What a comparison says in short: one flat CSV row per case (for sweeps) and the verdict table."""
from __future__ import annotations

import math

from compare.comparison.matching import best_model_text


def finite_mean(xs):
    """Mean of the finite numbers among `xs` (None and NaN left out); None when there are none."""
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


def flat_row(result: dict) -> dict:
    d = result["derived"]
    row = {"case": result["case"], "gamma": result["gamma"], "frequency_hz": result["frequency_hz"],
           "aspect_ratio_bed": d["aspect_ratio_bed"], "aspect_ratio_box": d["aspect_ratio_box"],
           "width": d["width"], "bed_height": d["bed_height"]}
    for who, rr in [("dem", result["rolls"]["dem"])] + [(m, result["rolls"][m]) for m in result["models"]]:
        rolls = rr["rolls"]
        row[f"{who}_n_rolls"] = rr["count"]
        row[f"{who}_n_rolls_in_bed"] = rr.get("count_in_bed", rr["count"])
        rolls = [r for r in rolls if r.get("in_bed", True)]
        row[f"{who}_senses"] = rr["senses"]
        row[f"{who}_height_over_bed"] = finite_mean([r["height_over_bed"] for r in rolls])
        row[f"{who}_wall_distance"] = finite_mean([r["wall_distance"] for r in rolls])
        row[f"{who}_strength_max"] = max((r["strength"] for r in rolls), default=None)
        for k in ("left_wall", "middle", "right_wall"):
            row[f"{who}_flow_{k}"] = rr["flow"][k]["direction"]
    for m in result["models"]:
        mt = result["matches"][m]
        row[f"{m}_verdict"] = mt["verdict"]
        row[f"{m}_convergence"] = result["convergence"][m]["criterion"]
        row[f"{m}_mean_centre_distance"] = mt["mean_distance"]
        for sense in ("ccw", "cw"):
            dm = (mt.get("dominant") or {}).get(sense) or {}
            row[f"{m}_dominant_{sense}_distance"] = dm.get("distance")
            row[f"{m}_dominant_{sense}_d_height_over_bed"] = dm.get("d_height_over_bed")
        fe = result["field_errors"][m]
        for q in ("rho", "vx", "vz", "T_g"):
            if q not in fe["cycle_mean"]:
                continue  # T_g: only a model with a temperature equation has one
            row[f"{m}_z_rms_{q}_mean"] = fe["cycle_mean"][q]["z_rms"]
            row[f"{m}_rel_rms_{q}_mean"] = fe["cycle_mean"][q]["rel_rms"]
            ph = fe["phase"] or {}
            row[f"{m}_z_rms_{q}_phase"] = (ph.get(q) or {}).get("z_rms")
        ps = mt.get("parameters")
        if ps is not None:
            row[f"{m}_fits_apply"] = ps["needs_fit"]
        fit = result["fits"].get(m)
        if fit:
            for n, v in fit["best"].items():
                row[f"{m}_fit_{n}"] = v["value"]
                row[f"{m}_fit_{n}_err"] = v["stderr"]
            row[f"{m}_fit_converged"] = fit["converged"]
    row["best_model"] = result["best_model"]
    return row


def verdict_table(result: dict) -> str:
    lines = [f"case {result['case']} (Γ = {result['gamma']:g}, bed aspect ratio "
             f"{result['derived']['aspect_ratio_bed']:.2f})",
             f"{'':6} {'rolls in bed (all)':>18} {'senses':>8} {'z/bed':>6} {'wall d':>7} {'walls':>10} "
             f"{'middle':>7}  verdict"]
    for who in ["dem"] + result["models"]:
        rr = result["rolls"][who]
        inbed = [r for r in rr["rolls"] if r.get("in_bed", True)]
        hb = finite_mean([r["height_over_bed"] for r in inbed])
        wd = finite_mean([r["wall_distance"] for r in inbed])
        senses = "".join("+" if r["sense"] == "ccw" else "-" for r in inbed)
        fl = rr["flow"]
        verdict = result["matches"][who]["verdict"] if who in result["matches"] else "(reference)"
        if who in result["convergence"]:
            cv = result["convergence"][who]
            verdict += f" [{cv['criterion']}" + (f", {cv['periods']} periods]" if cv.get("periods") else "]")
            if cv["flag"]:
                verdict += " " + cv["flag"]
        par = (result["matches"].get(who) or {}).get("parameters") or {}
        if par.get("flag"):
            verdict += " " + par["flag"]
        if par.get("note"):
            verdict += f" ({par['note']})"
        n = f"{len(inbed)} ({rr['count']})"
        lines.append(f"{who.upper():6} {n:>18} {senses or '-':>8} "
                     f"{'-' if hb is None else f'{hb:.2f}':>6} {'-' if wd is None else f'{wd:.2f}':>7} "
                     f"{fl['left_wall']['direction'] + '/' + fl['right_wall']['direction']:>10} "
                     f"{fl['middle']['direction']:>7}  {verdict}")
    lines.append(f"model placing the rolls where DEM does: {best_model_text(result)}")
    return "\n".join(lines)
