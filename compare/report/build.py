"""The report's content: figures (compare.report.plots) and plain data for the Jinja2 template
templates/report.html, which holds all of the HTML. Jinja2 rather than string.Template: the page
is tables and sections repeated per case, model and method, which need loops and conditionals in
the template (string.Template would push the markup back into Python), and autoescaping, so that
case names, descriptions and fit messages cannot inject markup. It costs no new install: the
pinned `distributed` already requires it."""
from __future__ import annotations

import base64
import datetime as _dt
import json
import re
from pathlib import Path

import jinja2
import numpy as np

from granconv import code_version
from granconv.fields import stream_function

from continuum.fitted import MIN_VARIANCE_EXPLAINED, read_fit, variance_explained
from continuum.models import declarations, fitted_parameters

from compare.comparison.matching import best_model_text
from compare.report import plots
from compare.report.inputs import Case, bench_rows, read_stability

TEMPLATES = Path(__file__).resolve().parent / "templates"
QUANTITIES = ("rho", "vx", "vz", "T_g")  # T_g: models with a temperature equation only


def fmt(v, nd=3) -> str:
    """A number for a table cell: '–' for missing or non-finite values."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(v)
    if isinstance(v, (float, np.floating)):
        return "–" if not np.isfinite(v) else f"{v:.{nd}g}"
    return str(v)


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode()


def _nroll(rr) -> str:
    n_in = rr.get("count_in_bed", rr["count"])
    return f"{n_in}" + (f" (+{rr['count'] - n_in} above)" if rr["count"] > n_in else "")


def _json_attr(attrs, key, default):
    try:
        return json.loads(attrs[key]) if key in attrs else default
    except (TypeError, ValueError):
        return default


def _stationary_text(v) -> str:
    """The stationary residual, or why there is none (too few periods for the batch-means window)."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return "not tested"
    return fmt(v, 2) if np.isfinite(v) else "untestable: too few periods"


def _value_err(v, e) -> str:
    return f"{fmt(v, 3)} ± {fmt(e, 2)}" if e is not None else fmt(v, 3)


def solution_info(sol, model: str) -> dict:
    """Where a solution's parameters came from, at which values, on which grid, and whether it converged."""
    a = sol.attrs
    params = _json_attr(a, "params_json", {})
    fit_vals = _json_attr(a, "fit_values", {})
    source = str(a.get("parameter_source", "case (not recorded)"))
    shown = []
    decl = declarations().get(model)  # a model whose file is not on this machine: no parameter list
    for name in fit_vals or (decl.PARAMETERS if decl is not None else ()):  # the fitted ones, else all
        if name in params:
            err = (fit_vals.get(name) or {}).get("stderr") if source == "fit" else None
            shown.append(f"{name} = {_value_err(params[name], err)}")
    flags, details = [], []
    if decl is not None and not fitted_parameters(decl):
        source += " (no fitted constants: the grains' own parameters; fits do not apply)"
    problems = _json_attr(a, "fit_problems", [])
    if source.startswith("case (fit"):
        flags.append("fit unusable")
        details.append("fit unusable, solved at the case values: " + "; ".join(problems))
    conv = str(a["convergence"]) if "convergence" in a else None
    if conv is None:
        conv_text = f"fixed length ({a.get('cycles', '?')} periods, last {a.get('average_cycles', '?')} averaged); " \
                    "no convergence criterion recorded"
        flags.append("convergence not tested")
        details.append("convergence not tested")
    elif conv in ("periodic", "stationary"):
        conv_text = f"{conv} after {a.get('periods', '?')} periods (residual {fmt(a.get('convergence_residual'), 2)}" \
                    f"{', tolerance ' + fmt(a.get('convergence_tol'), 2) if 'convergence_tol' in a else ''})"
    else:
        conv_text = f"neither periodic nor stationary within {a.get('periods', '?')} periods " \
                    f"(periodic residual {fmt(a.get('periodic_residual'), 2)}, " \
                    f"stationary {_stationary_text(a.get('stationary_residual'))})"
        flags.append("not converged")
        details.append("not converged: its rolls are not evidence")
    return {"model": model, "label": plots.SOURCE_LABEL.get(model, model), "source": source,
            "params": ", ".join(shown) or "–", "grid": f"{params.get('nx', '?')} × {params.get('nz', '?')}",
            "grid_source": str(a.get("grid_source", "case")), "convergence": conv_text, "flags": flags,
            "details": details}


def case_facts(c: Case) -> str:
    """One line a reader can check against the case file: geometry, grains, drive, DEM statistics."""
    k, d = c.case, c.case["derived"]
    run = k["run"]
    seeds = c.fields.attrs.get("seeds")
    seed_text = f"seeds {', '.join(map(str, json.loads(seeds)))}" if seeds else f"seed {run['seed']}"
    return (f"Box {k['box']['width_mm']:g} mm wide, lid at {k['box']['height_mm']:g} mm; {d['n_grains']} grains of "
            f"{k['grains']['diameter_mm']:g} mm, settled bed {d['bed_height_mm']:.1f} mm (h_bed/W = "
            f"{d['aspect_ratio_bed']:.2f}); Γ = {k['drive']['gamma']:g} at {k['drive']['frequency_hz']:g} Hz; "
            f"DEM {run['cycles']} cycles after {run['transient_cycles']} transient, {seed_text}.")


def report_models(cases: list[Case]) -> list[str]:
    """Every model compared in any of the cases, in name order (the overview's columns)."""
    return sorted({m for c in cases for m in c.models})


def overview_rows(cases: list[Case], keys: dict, infos: dict) -> list[dict]:
    rows = []
    names = report_models(cases)
    for i, c in enumerate(cases):
        r = c.cmp
        models = []
        for m in names:
            if m in r["matches"]:
                models.append({"rolls": _nroll(r["rolls"][m]), "verdict": r["matches"][m]["verdict"],
                               "info": infos[i][m]})
            else:
                models.append(None)
        rows.append({"name": c.name, "key": keys[i], "gamma": fmt(r["gamma"]), "aspect": fmt(r["derived"]["aspect_ratio_bed"]),
                     "dem_rolls": _nroll(r["rolls"]["dem"]), "models": models, "model_names": names,
                     "best": best_model_text(r)})
    return rows


def _field_error_rows(c: Case) -> list[list[str]]:
    rows = []
    for m in c.models:
        fe = c.cmp["field_errors"][m]
        cm, ph = fe["cycle_mean"], fe["phase"] or {}
        rows.append([f"model {m}"] + [fmt((cm.get(q) or {}).get("z_rms")) for q in QUANTITIES] +
                    [fmt((ph.get(q) or {}).get("z_rms")) for q in QUANTITIES] +
                    [fmt((cm.get(q) or {}).get("rel_rms")) for q in QUANTITIES])
    return rows


def _dominant_rows(c: Case) -> list[list[str]]:
    rows = []
    for m in c.models:
        for sense in ("ccw", "cw"):
            dm = (c.cmp["matches"][m].get("dominant") or {}).get(sense)
            if dm:
                rows.append([f"model {m}", sense, fmt(dm["distance"]), fmt(dm["d_height_over_bed"]),
                             fmt(dm["d_wall_distance"]), fmt(dm["strength_ratio"])])
    return rows


def _pos(v, e) -> str:
    """A roll-centre coordinate with its 1σ error; no error shown when the source has none."""
    return f"{v:.2f} ± {e:.2f}" if e else f"{v:.2f} (no error bars)"


def _roll_rows(c: Case, sources) -> list[list[str]]:
    rows = []
    for n in sources:
        for r in c.cmp["rolls"][n]["rolls"]:
            rows.append([plots.SOURCE_LABEL.get(n, n), r["sense"] + ("" if r.get("in_bed", True) else " (above bed)"),
                         _pos(r["x"], r.get("x_err")), _pos(r["z"], r.get("z_err")),
                         f"{r['height_over_bed']:.2f}", f"{r['wall_distance']:.2f}", fmt(r["strength"]),
                         fmt(r["significance"], 3)])
    return rows


def case_section(c: Case, key: str, infos: dict, figs: dict) -> dict:
    """Figure and tables of one case; the figure's PNG goes into `figs`."""
    floor = float(c.case["cg"]["density_floor"])
    sources = {"dem": c.fields, **c.sols}
    rolls = {}
    for n, fs in sources.items():
        rr = dict(c.cmp["rolls"][n])
        rr["_psi"] = stream_function(fs.get("cycle_mean", "jx"), fs.get("cycle_mean", "jz"), fs.grid)[0]
        rolls[n] = rr
    sub = {n: f"{_nroll(rolls[n])} rolls in the bed" +
              (f"\n{c.cmp['matches'][n]['verdict']}" if n in c.cmp["matches"] else "") for n in sources}
    fig = plots.fig_case_fields(f"{c.name}: Γ = {c.case['drive']['gamma']:g}, bed aspect ratio "
                                f"{c.cmp['derived']['aspect_ratio_bed']:.2f}", sources, rolls, floor,
                                c.cmp["derived"]["bed_height"], sub)
    figs[f"fields_{key}"] = plots.png_bytes(fig)
    flows = [[plots.SOURCE_LABEL.get(n, n)] + [c.cmp["rolls"][n]["flow"][k]["direction"]
                                               for k in ("left_wall", "middle", "right_wall")] for n in sources]
    return {"name": c.name, "key": key, "description": c.case.get("description", ""), "facts": case_facts(c),
            "dir": str(c.dir), "fig": data_uri(figs[f"fields_{key}"]), "solutions": [infos[m] for m in c.models],
            "field_errors": _field_error_rows(c), "flows": flows, "dominant": _dominant_rows(c),
            "rolls": _roll_rows(c, sources)}


def fit_quality(case_dir: Path, model: str) -> dict:
    """The fit's usability as the solve judges it (continuum.fitted.read_fit)."""
    fp = read_fit(case_dir / f"fit_{model}.json", model)
    return {"usable": fp.usable, "problems": fp.problems, "method": fp.method}


def fits_section(cases: list[Case], figs: dict) -> dict | None:
    fit_list = [(c.name, m, f) for c in cases for m, f in sorted(c.fits.items())]
    if not fit_list:
        return None
    rows = []
    for c in cases:
        for m, f in sorted(c.fits.items()):
            q = fit_quality(c.dir, m)
            for meth, res in f.get("methods", {}).items():
                vals = ", ".join(f"{n} = {fmt(p['value'], 4)} ± "
                                 f"{fmt(max(p.get('stderr') or 0, p.get('stderr_bootstrap') or 0), 2)}"
                                 for n, p in res["params"].items())
                ve = variance_explained(res)
                rows.append({"case": c.name, "model": m, "method": meth, "converged": bool(res["converged"]),
                             "best": meth == q["method"], "values": vals or "–", "misfit": fmt(res.get("misfit")),
                             "explained": "–" if ve is None else f"{ve:.0%}",
                             "explained_low": ve is not None and ve < MIN_VARIANCE_EXPLAINED,
                             "wall": fmt(res.get("wall_time_s")),
                             "message": res.get("message") if not res["converged"] else "ok",
                             "usable": q["usable"] if meth == q["method"] else None})
    out = {"rows": rows, "fig": None, "min_explained": f"{MIN_VARIANCE_EXPLAINED:.0%}"}
    fig = plots.fig_fit_params(fit_list)
    if fig is not None:
        figs["fit_params"] = plots.png_bytes(fig)
        out["fig"] = data_uri(figs["fit_params"])
    return out


def stability_section(cases: list[Case], keys: dict, figs: dict) -> list[dict]:
    out = []
    for i, c in enumerate(cases):
        if c.stability is None:
            continue
        curves, gc, qm, at = read_stability(c.stability)
        if not curves:
            out.append({"note": f"{c.stability}: no σ_eff curves found.", "fig": None})
            continue
        key = f"sigma_eff_{keys[i]}"
        desc = ", ".join(f"{k} = {float(v):g}" for k, v in at.items())
        figs[key] = plots.png_bytes(plots.fig_sigma_eff(curves, gc, qm, f"model A, {c.name}" +
                                                        (f" ({desc})" if desc else "")))
        out.append({"note": None, "fig": data_uri(figs[key]), "alt": f"sigma_eff {c.name}"})
    return out


def bench_section(docs: Path) -> dict:
    figdir = docs / "figures"
    figures = [{"title": p.stem.replace("_", " "), "uri": data_uri(p.read_bytes())}
               for p in (sorted(figdir.glob("*.png")) if figdir.is_dir() else [])]
    tables = [{**t, "rows": [(k, fmt(v, 4)) for k, v in t["rows"]]} for t in bench_rows(docs)]
    return {"figures": figures, "tables": tables}


def summary_text(overview: list[dict]) -> str:
    """The verdicts as plain text (OUT/summary.txt; `make run` prints it): one line per case and model."""
    lines = []
    for r in overview:
        lines.append(f"{r['name']}: Γ = {r['gamma']}, h_bed/W = {r['aspect']}, DEM rolls {r['dem_rolls']}, "
                     f"best model: {r['best']}")
        for m, cell in zip(r["model_names"], r["models"]):
            if cell is None:
                continue
            i = cell["info"]
            flags = f"  [{'; '.join(i['details'])}]" if i["details"] else ""
            lines.append(f"  model {m}: {cell['verdict']} ({cell['rolls']} rolls) at {i['params']} ({i['source']}), "
                         f"{i['grid']} cells, {i['convergence']}{flags}")
    return "\n".join(lines) + "\n"


def render(context: dict) -> str:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True,
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    return env.get_template("report.html").render(**context)


def case_keys(cases: list[Case]) -> dict[int, str]:
    """A file- and id-safe key per case, unique even when two cases share a name (name, name-2, ...)."""
    keys, seen = {}, {}
    for i, c in enumerate(cases):
        base = re.sub(r"[^A-Za-z0-9_.-]", "_", c.name) or "case"
        seen[base] = seen.get(base, 0) + 1
        keys[i] = base if seen[base] == 1 else f"{base}-{seen[base]}"
    return keys


def report_content(cases: list[Case], docs: Path) -> tuple[str, str, dict[str, bytes]]:
    """(index.html, summary.txt, figures by name) for checked cases; nothing is written here."""
    figs: dict[str, bytes] = {}
    keys = case_keys(cases)
    infos = {i: {m: solution_info(c.sols[m], m) for m in c.models} for i, c in enumerate(cases)}
    sections = [case_section(c, keys[i], infos[i], figs) for i, c in enumerate(cases)]
    figs["rolls_vs_aspect"] = plots.png_bytes(plots.fig_rolls_vs_aspect([c.cmp for c in cases]))
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    overview = overview_rows(cases, keys, infos)
    page = render({
        "title": "Granular convection: DEM versus continuum models " + " and ".join(report_models(cases)),
        "model_names": report_models(cases),
        "subtitle": f"{len(cases)} case(s): " + ", ".join(c.name for c in cases) + f" · generated {now}",
        "overview": overview, "cases": sections,
        "aspect_fig": data_uri(figs["rolls_vs_aspect"]), "fits": fits_section(cases, figs),
        "stability": stability_section(cases, keys, figs), "bench": bench_section(docs),
        "footer": f"granconv {code_version()} · paper units: length g/ω², time 1/ω, velocity g/ω; "
                  "density = solid volume fraction",
    })
    return page, summary_text(overview), figs
