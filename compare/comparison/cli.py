"""`granconv compare CASE_DIR`: DEM fields against model A and B solutions in one run directory.

Needs CASE_DIR/case.toml, fields.h5, solution_A.h5, solution_B.h5 (fit_A.json, fit_B.json
optional). Checks that every artifact belongs to the case (recorded case hashes/configs,
compare.comparison.same_case); computes field errors in DEM error bars (compare.comparison.field_errors),
finds rolls in all three with the one roll finder (compare.comparison.rolls), matches them roll by
roll and gives a verdict per model (compare.comparison.matching). Writes compare.json and
compare.csv (one row per case, for sweeps); skipped when up to date, set aside (never
overwritten) when made from other inputs.
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from granconv import code_version
from granconv.artifacts import atomic_path, config_hash, set_aside, write_json_atomic
from granconv.case import case_config, load_case, units_of
from granconv.errors import InputError
from granconv.fields import read_fields

from continuum.models import model_names

from compare.comparison.field_errors import field_errors
from compare.comparison.same_case import check_same_case
from compare.comparison.matching import best_model, match_rolls
from compare.comparison.rolls import K_SIGMA, REL_FLOOR, find_rolls

ALGO_VERSION = 5  # bump when the comparison changes, so older compare.json files count as stale

STAGE_HINT = {
    "case.toml": "granconv dem CASE.toml --out {d} (or the sweep) writes it",
    "fields.h5": "granconv cg {d}/particles.h5 --out {d}/fields.h5",
    "solution_A.h5": "granconv solve A {d}/case.toml --out {d}",
    "solution_B.h5": "granconv solve B {d}/case.toml --out {d}",
}


def add_arguments(p) -> None:
    p.add_argument("run_dir", help="case directory holding case.toml, fields.h5, solution_A.h5, solution_B.h5")
    p.add_argument("--models", default="A,B", help="models to compare (default A,B)")
    p.add_argument("--force", action="store_true", help="recompute even if compare.json is up to date")


def require(run_dir: Path, name: str) -> Path:
    p = run_dir / name
    if not p.exists():
        hint = STAGE_HINT.get(name, "").format(d=run_dir)
        raise InputError(f"run dir {run_dir}: missing {name}" + (f" (made by: {hint})" if hint else ""))
    return p


def parse_models(text: str) -> tuple[str, ...]:
    ms = tuple(m.strip() for m in text.split(",") if m.strip())
    known = model_names()
    if not ms or any(m not in known for m in ms) or len(set(ms)) != len(ms):
        raise InputError(f"--models = {text!r} is invalid; allowed: distinct names among {', '.join(known)}, "
                         "comma-separated")
    return ms


def load_fit(run_dir: Path, model: str, case: dict, fields_hash: str) -> dict | None:
    p = run_dir / f"fit_{model}.json"
    if not p.exists():
        return None
    try:
        fit = json.loads(p.read_text())
    except (OSError, ValueError):
        raise InputError(f"{p}: not readable JSON") from None
    if not isinstance(fit, dict) or fit.get("stage") != "fit":
        raise InputError(f"{p}: not a granconv fit result (no stage = 'fit')")
    if fit.get("case_name") != case["name"]:
        raise InputError(f"{p}: fit of case {fit.get('case_name')!r}, not {case['name']!r}; "
                         "allowed: fits of this run directory's case")
    fit["stale"] = fit.get("fields_input_hash") != fields_hash
    return fit


def solution_convergence(sol) -> dict:
    """The convergence record of a solution file; `judged` is False when it met neither criterion."""
    a = sol.attrs
    crit = a.get("convergence")
    if crit is None:
        return {"criterion": "unknown", "judged": True, "periods": _num(a.get("cycles")),
                "flag": "convergence not recorded (solution written before the criteria existed)"}
    num = {k: _num(a.get(k)) for k in ("convergence_residual", "convergence_tol", "periodic_residual",
                                       "stationary_residual", "periodic_tol", "stationary_tol")}
    periods = int(a.get("periods", a.get("cycles", 0)))
    rec = {"criterion": str(crit), "judged": crit != "none", "periods": periods,
           "error_bars": str(a.get("error_bars", "")), **num}
    if crit == "none":
        rec["flag"] = (f"NOT CONVERGED after {periods} periods (neither periodic nor stationary): "
                       "rolls listed, not judged")
    else:
        rec["flag"] = ""
    return rec


def _num(v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if v == v and abs(v) != float("inf") else None


def with_joint_errors(rolls: dict, other, other_grid) -> dict:
    """A copy of a roll-finder result whose rolls carry strength_err_joint = √(σψ² + σψ,other²),
    σψ,other the other source's error at the nearest cell of its grid to the roll centre."""
    out = dict(rolls)
    out["rolls"] = []
    for r in rolls["rolls"]:
        ix = min(max(int(r["x"] / other_grid.dx), 0), other_grid.nx - 1)
        iz = min(max(int(r["z"] / other_grid.dz), 0), other_grid.nz - 1)
        so = float(other.psi_err[iz, ix])
        own = r.get("strength_err") or 0.0
        out["rolls"].append({**r, "strength_err_other": so, "strength_err_joint": float((own**2 + so**2) ** 0.5)})
    return out


def _flat_row(result: dict) -> dict:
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
        row[f"{who}_height_over_bed"] = _mean([r["height_over_bed"] for r in rolls])
        row[f"{who}_wall_distance"] = _mean([r["wall_distance"] for r in rolls])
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
        for q in ("rho", "vx", "vz"):
            row[f"{m}_z_rms_{q}_mean"] = fe["cycle_mean"][q]["z_rms"]
            row[f"{m}_rel_rms_{q}_mean"] = fe["cycle_mean"][q]["rel_rms"]
            ph = fe["phase"] or {}
            row[f"{m}_z_rms_{q}_phase"] = (ph.get(q) or {}).get("z_rms")
        fit = result["fits"].get(m)
        if fit:
            for n, v in fit["best"].items():
                row[f"{m}_fit_{n}"] = v["value"]
                row[f"{m}_fit_{n}_err"] = v["stderr"]
            row[f"{m}_fit_converged"] = fit["converged"]
    row["best_model"] = result["best_model"]
    return row


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def compare_run(run_dir, models=("A", "B"), force: bool = False, quiet: bool = False) -> dict:
    rd = Path(run_dir)
    if not rd.is_dir():
        raise InputError(f"run dir {rd}: not a directory")
    case = load_case(require(rd, "case.toml"))
    fields = read_fields(require(rd, "fields.h5"), "fields")
    notes = {"fields": check_same_case(case, fields.attrs, fields.path, "fields")}
    sols = {}
    for m in models:
        sols[m] = read_fields(require(rd, f"solution_{m}.h5"), f"solution {m}")
        notes[f"solution_{m}"] = check_same_case(case, sols[m].attrs, sols[m].path, f"solution {m}")
    fields_hash = str(fields.attrs.get("input_hash", ""))
    fits = {m: load_fit(rd, m, case, fields_hash) for m in models}
    fits = {m: f for m, f in fits.items() if f is not None}
    h = config_hash("compare", ALGO_VERSION, code_version().split("+")[0], list(models), K_SIGMA, REL_FLOOR, fields_hash,
                    {m: str(s.attrs.get("input_hash", "")) for m, s in sols.items()},
                    {m: f.get("input_hash") for m, f in fits.items()})
    out_json, out_csv = rd / "compare.json", rd / "compare.csv"
    if out_json.exists() and not force:
        try:
            if json.loads(out_json.read_text()).get("input_hash") == h and out_csv.exists():
                if not quiet:
                    print(f"granconv compare: {out_json} is up to date (skipped)")
                return json.loads(out_json.read_text())
        except ValueError:
            pass
    u = units_of(case)
    bed = u.length(case["derived"]["bed_height_mm"] * 1e-3)
    bed = min(bed, fields.grid.height)
    floor = float(case["cg"]["density_floor"])
    found = {"dem": find_rolls(fields, bed_height=bed)}
    for m, s in sols.items():
        found[m] = find_rolls(s, bed_height=bed)
    rolls = {k: v.to_dict() for k, v in found.items()}
    convergence = {m: solution_convergence(s) for m, s in sols.items()}
    matches = {}
    for m in models:
        rolls[m] = with_joint_errors(rolls[m], found["dem"], fields.grid)
        dem_joint = with_joint_errors(rolls["dem"], found[m], sols[m].grid)
        matches[m] = match_rolls(dem_joint, rolls[m], fields.grid, converged=convergence[m]["judged"])
        matches[m]["dem_strength_err_joint"] = [r["strength_err_joint"] for r in dem_joint["rolls"]]
    errors = {m: field_errors(fields, s, floor) for m, s in sols.items()}
    result = {
        "stage": "compare", "input_hash": h, "code_version": code_version(), "case": case["name"],
        "case_hash": config_hash(case_config(case)), "gamma": case["drive"]["gamma"],
        "frequency_hz": case["drive"]["frequency_hz"], "models": list(models),
        "derived": {"aspect_ratio_bed": case["derived"]["aspect_ratio_bed"],
                    "aspect_ratio_box": case["derived"]["aspect_ratio_box"],
                    "width": fields.grid.width, "height": fields.grid.height, "bed_height": bed,
                    "nx": fields.grid.nx, "nz": fields.grid.nz},
        "inputs": {"fields": fields_hash, **{f"solution_{m}": str(s.attrs.get("input_hash", "")) for m, s in sols.items()}},
        "setting_differences": notes, "convergence": convergence, "rolls": rolls, "matches": matches,
        "field_errors": errors,
        "fits": {m: {"best": f["best"], "best_method": f["best_method"], "converged": f["converged"],
                     "all_converged": f.get("all_converged", f["converged"]), "stale": f["stale"],
                     "message": f.get("message", ""), "methods": f.get("methods", {})} for m, f in fits.items()},
        "best_model": best_model(matches),
    }
    row = _flat_row(result)
    for p in (out_json, out_csv):
        if p.exists():
            set_aside(p)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(row))
    w.writeheader()
    w.writerow({k: ("" if v is None else v) for k, v in row.items()})
    with atomic_path(out_csv) as tmp:
        tmp.write_text(buf.getvalue())
    write_json_atomic(out_json, result)
    if not quiet:
        print(verdict_table(result))
        print(f"granconv compare: wrote {out_json} and {out_csv}")
    return result


def verdict_table(result: dict) -> str:
    lines = [f"case {result['case']} (Γ = {result['gamma']:g}, bed aspect ratio "
             f"{result['derived']['aspect_ratio_bed']:.2f})",
             f"{'':6} {'rolls in bed (all)':>18} {'senses':>8} {'z/bed':>6} {'wall d':>7} {'walls':>10} "
             f"{'middle':>7}  verdict"]
    for who in ["dem"] + result["models"]:
        rr = result["rolls"][who]
        inbed = [r for r in rr["rolls"] if r.get("in_bed", True)]
        hb = _mean([r["height_over_bed"] for r in inbed])
        wd = _mean([r["wall_distance"] for r in inbed])
        senses = "".join("+" if r["sense"] == "ccw" else "-" for r in inbed)
        fl = rr["flow"]
        verdict = result["matches"][who]["verdict"] if who in result["matches"] else "(reference)"
        if who in result["convergence"]:
            cv = result["convergence"][who]
            verdict += f" [{cv['criterion']}" + (f", {cv['periods']} periods]" if cv.get("periods") else "]")
            if cv["flag"]:
                verdict += " " + cv["flag"]
        n = f"{len(inbed)} ({rr['count']})"
        lines.append(f"{who.upper():6} {n:>18} {senses or '-':>8} "
                     f"{'-' if hb is None else f'{hb:.2f}':>6} {'-' if wd is None else f'{wd:.2f}':>7} "
                     f"{fl['left_wall']['direction'] + '/' + fl['right_wall']['direction']:>10} "
                     f"{fl['middle']['direction']:>7}  {verdict}")
    lines.append(f"model placing the rolls where DEM does: {result['best_model'] or 'neither'}")
    return "\n".join(lines)


def run(args) -> int:
    compare_run(args.run_dir, parse_models(args.models), force=args.force)
    return 0
