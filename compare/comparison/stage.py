"""The compare stage: DEM fields against model solutions in one run directory → compare.json, compare.csv.

    from compare.comparison.stage import compare_run
    compare_run("runs/tiny")                     # every model with a solution_<M>.h5 there
    compare_run("runs/tiny", models=("A", "B"))   # returns the compare.json record

Needs CASE_DIR/case.toml, fields.h5 and solution_<M>.h5 per model (fit_<M>.json optional; a model
that declares no fitted constant is solved at the case's own parameters and fits do not apply). Every
artifact must be what its name says (the stage and model it records) and belong to the case
(compare.comparison.same_case); field errors in DEM error bars (compare.comparison.field_errors),
rolls in all sources with the one roll finder (compare.comparison.rolls), matched roll by roll
with a verdict per model (compare.comparison.matching). The lifecycle (`granconv.stage`)
hashes, skips, sets aside and writes atomically.
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from granconv.case import load_case, units_of
from granconv.errors import InputError
from granconv.fields import read_fields
from granconv.stage import Inputs, Stage, Writer

from continuum.models import declarations, fitted_parameters, model_names

from compare.comparison.field_errors import field_errors
from compare.comparison.matching import best_model, match_rolls
from compare.comparison.rolls import K_SIGMA, REL_FLOOR, find_rolls
from compare.comparison.run_dir import require, run_dir
from compare.comparison.same_case import check_same_case
from compare.comparison.summary import flat_row, verdict_table

ALGO_VERSION = 8  # bump when the comparison changes, so older compare.json files count as stale
FIELD_STAGES = ("cg", "seeds")


def parse_models(text: str) -> tuple[str, ...]:
    ms = tuple(m.strip() for m in text.split(",") if m.strip())
    known = model_names()
    if not ms or any(m not in known for m in ms) or len(set(ms)) != len(ms):
        raise InputError(f"--models = {text!r} is invalid; allowed: distinct names among {', '.join(known)}, "
                         "comma-separated")
    return ms


def solved_models(rd: Path) -> tuple[str, ...]:
    """The registered models with a solution_<M>.h5 in the run directory, in registry order."""
    found = tuple(m for m in model_names() if (rd / f"solution_{m}.h5").exists())
    if not found:
        raise InputError(f"run dir {rd}: no solution_<M>.h5 for any model ({', '.join(model_names())}) "
                         f"(made by: granconv solve A {rd}/case.toml --out {rd})")
    return found


def load_fit(p: Path, model: str, case: dict, fields_hash: str) -> dict:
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


def _num(v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if v == v and abs(v) != float("inf") else None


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
    flag = (f"NOT CONVERGED after {periods} periods (neither periodic nor stationary): rolls listed, not judged"
            if crit == "none" else "")
    return {"criterion": str(crit), "judged": crit != "none", "periods": periods,
            "error_bars": str(a.get("error_bars", "")), **num, "flag": flag}


def parameter_record(model: str, sol) -> dict:
    """Where a solution's parameters came from; `judged` is False at case values of a model that
    has parameters to fit (declared `fitted`): a model is judged only at values fitted to the DEM.
    A model without such parameters (its constants are the grains' own) is judged at the case's."""
    source = sol.attrs.get("parameter_source")
    decl = declarations().get(model)
    needs_fit = decl is not None and bool(fitted_parameters(decl))
    note = "" if needs_fit or decl is None else \
        "no fitted constants: solved at the case's own (grain) parameters; fits do not apply"
    if source is None:  # written before the source was recorded (or by hand): nothing to go by
        return {"source": "not recorded", "needs_fit": needs_fit, "judged": True, "flag": "", "note": note}
    source = str(source)
    judged = source == "fit" or not needs_fit
    flag = "" if judged else (f"solved at the case values ({source}), not at parameters fitted to the DEM: "
                              "rolls listed, not judged")
    return {"source": source, "needs_fit": needs_fit, "judged": judged, "flag": flag, "note": note}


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


class CompareStage(Stage):
    """Fields against each model's solution in one run directory; compare.json is the record."""

    name = "compare"
    version = ALGO_VERSION

    def __init__(self, run_dir_path, models=None, *, log=None, quiet: bool = False):
        """models: names, or None for every model solved in the run directory (`solved_models`)."""
        super().__init__(log=(lambda m: None) if quiet and log is None else log)
        self.rd, self.quiet = Path(run_dir_path), quiet
        self.models = None if models is None else tuple(models)

    def outputs(self) -> list[Path]:
        return [self.rd / "compare.json", self.rd / "compare.csv"]

    def declare(self) -> Inputs:
        rd = run_dir(self.rd)
        self.case = load_case(require(rd, "case.toml"))
        if self.models is None:
            self.models = solved_models(rd)
        upstream = {"fields": require(rd, "fields.h5")}
        expect = {"fields": (FIELD_STAGES, None)}
        for m in self.models:
            upstream[f"solution_{m}"] = require(rd, f"solution_{m}.h5")
            if (rd / f"fit_{m}.json").exists():
                upstream[f"fit_{m}"] = rd / f"fit_{m}.json"
        return Inputs(case=self.case, upstream=upstream, expect=expect,
                      settings={"models": list(self.models), "k_sigma": K_SIGMA, "rel_floor": REL_FLOOR})

    def _prepare(self) -> None:
        up, case = self.inputs().upstream, self.case
        self.fields = read_fields(up["fields"], "fields")
        self.notes = {"fields": check_same_case(case, self.fields.attrs, self.fields.path, "fields")}
        self.sols = {}
        for m in self.models:
            self.sols[m] = read_fields(up[f"solution_{m}"], f"solution {m}")
            self.notes[f"solution_{m}"] = check_same_case(case, self.sols[m].attrs, self.sols[m].path,
                                                          f"solution {m}")
        fields_hash = str(self.fields.attrs.get("input_hash", ""))
        self.fits = {m: load_fit(up[f"fit_{m}"], m, case, fields_hash) for m in self.models if f"fit_{m}" in up}

    def _compute(self) -> dict:
        case, fields = self.case, self.fields
        bed = min(units_of(case).length(case["derived"]["bed_height_mm"] * 1e-3), fields.grid.height)
        found = {"dem": find_rolls(fields, bed_height=bed)}
        for m, s in self.sols.items():
            found[m] = find_rolls(s, bed_height=bed)
        rolls = {k: v.to_dict() for k, v in found.items()}
        convergence = {m: solution_convergence(s) for m, s in self.sols.items()}
        matches = {}
        for m in self.models:
            rolls[m] = with_joint_errors(rolls[m], found["dem"], fields.grid)
            dem_joint = with_joint_errors(rolls["dem"], found[m], self.sols[m].grid)
            params = parameter_record(m, self.sols[m])
            matches[m] = match_rolls(dem_joint, rolls[m], fields.grid, converged=convergence[m]["judged"],
                                     fitted=params["judged"])
            matches[m]["parameters"] = params
            matches[m]["dem_strength_err_joint"] = [r["strength_err_joint"] for r in dem_joint["rolls"]]
        floor = float(case["cg"]["density_floor"])
        return self._result(bed, rolls, convergence, matches,
                            {m: field_errors(fields, s, floor) for m, s in self.sols.items()})

    def _result(self, bed, rolls, convergence, matches, errors) -> dict:
        case, g = self.case, self.fields.grid
        return {
            "case": case["name"], "gamma": case["drive"]["gamma"], "frequency_hz": case["drive"]["frequency_hz"],
            "models": list(self.models),
            "derived": {"aspect_ratio_bed": case["derived"]["aspect_ratio_bed"],
                        "aspect_ratio_box": case["derived"]["aspect_ratio_box"],
                        "width": g.width, "height": g.height, "bed_height": bed, "nx": g.nx, "nz": g.nz},
            "inputs": {"fields": str(self.fields.attrs.get("input_hash", "")),
                       **{f"solution_{m}": str(s.attrs.get("input_hash", "")) for m, s in self.sols.items()}},
            "setting_differences": self.notes, "convergence": convergence, "rolls": rolls, "matches": matches,
            "field_errors": errors,
            "fits": {m: {"best": f["best"], "best_method": f["best_method"], "converged": f["converged"],
                         "all_converged": f.get("all_converged", f["converged"]), "stale": f["stale"],
                         "message": f.get("message", ""), "methods": f.get("methods", {})}
                     for m, f in self.fits.items()},
            "best_model": best_model(matches),
        }

    def _write(self, result: dict, out: Writer) -> None:
        row = flat_row(result)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(row))
        w.writeheader()
        w.writerow({k: ("" if v is None else v) for k, v in row.items()})
        out.text(self.outputs()[1], buf.getvalue())
        out.json(self.outputs()[0], result)

    def _conclude(self, result: dict) -> None:
        if not self.quiet:
            print(verdict_table(result))
            print(f"granconv compare: wrote {self.outputs()[0]} and {self.outputs()[1]}")


def compare_run(run_dir_path, models=None, force: bool = False, quiet: bool = False) -> dict:
    """Compare the run directory's fields with each model's solution; returns the compare.json record."""
    run = CompareStage(run_dir_path, models, quiet=quiet).run(force=force, progress=False)
    return json.loads(run.outputs[0].read_text())
