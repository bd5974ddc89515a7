"""`granconv report RUN_DIR... [--out DIR]`: one self-contained HTML report (+ the PNGs).

Each RUN_DIR is a case directory (holding case.toml) or a sweep directory whose
sub-directories are case directories. Every case needs case.toml, fields.h5 and
compare.json (and the solutions compare.json names); fit_*.json and stability_A.h5 are
optional. The report: per case DEM | model A | model B side by side (density, mean-flow
streamlines, roll centres; ψ below; same colour scales), roll-centre height and wall
distance vs aspect ratio for all three, fitted parameters with uncertainties (non-converged
fits flagged), field errors and verdicts, σ_eff(q) from stability_A.h5, and the benchmark
figures docs/figures/*.png and tables docs/bench/*.json when present. Figures are embedded
as base64, so DIR/index.html stands alone; the same PNGs are written beside it.
"""
from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import string
from pathlib import Path

import h5py
import numpy as np

from granconv import code_version
from granconv.artifacts import atomic_path
from granconv.case import load_case
from granconv.errors import InputError
from granconv.fields import read_fields, stream_function

from compare.report import plots
from compare.comparison.cli import require

ROOT = Path(__file__).resolve().parents[2]
TEMPLATE = Path(__file__).resolve().parent / "templates" / "report.html"


def add_arguments(p) -> None:
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="case directories or sweep directories")
    p.add_argument("--out", default=None, help="output directory (default: RUN_DIR/report for one RUN_DIR, "
                                               "else report/ beside the first)")
    p.add_argument("--docs", default=str(ROOT / "docs"), help="where docs/figures and docs/bench are looked for")


def case_dirs(run_dirs) -> list[Path]:
    out = []
    for rd in map(Path, run_dirs):
        if not rd.is_dir():
            raise InputError(f"run dir {rd}: not a directory")
        if (rd / "case.toml").exists():
            out.append(rd)
            continue
        subs = sorted(p for p in rd.iterdir() if p.is_dir() and (p / "case.toml").exists())
        if not subs:
            raise InputError(f"run dir {rd}: no case.toml in it or in its sub-directories; "
                             "allowed: a case directory or a sweep directory of case directories")
        out.extend(subs)
    return out


class Case:
    """Everything the report needs from one case directory, checked up front."""

    def __init__(self, d: Path):
        self.dir = d
        self.case = load_case(require(d, "case.toml"))
        self.fields = read_fields(require(d, "fields.h5"), "fields")
        cj = d / "compare.json"
        if not cj.exists():
            raise InputError(f"run dir {d}: missing compare.json (made by: granconv compare {d})")
        try:
            self.cmp = json.loads(cj.read_text())
        except ValueError:
            raise InputError(f"{cj}: not valid JSON") from None
        if self.cmp.get("stage") != "compare" or self.cmp.get("case") != self.case["name"]:
            raise InputError(f"{cj}: not the compare result of case {self.case['name']!r}")
        if self.cmp.get("inputs", {}).get("fields") != str(self.fields.attrs.get("input_hash", "")):
            raise InputError(f"{cj}: made from other fields than {d / 'fields.h5'}; "
                             f"allowed: rerun granconv compare {d}")
        self.models = list(self.cmp["models"])
        self.sols = {}
        for m in self.models:
            s = read_fields(require(d, f"solution_{m}.h5"), f"solution {m}")
            if self.cmp["inputs"].get(f"solution_{m}") != str(s.attrs.get("input_hash", "")):
                raise InputError(f"{cj}: made from another solution_{m}.h5; allowed: rerun granconv compare {d}")
            self.sols[m] = s
        self.fits = {}
        for m in ("A", "B"):
            p = d / f"fit_{m}.json"
            if p.exists():
                try:
                    self.fits[m] = json.loads(p.read_text())
                except ValueError:
                    raise InputError(f"{p}: not valid JSON") from None
        self.stability = d / "stability_A.h5" if (d / "stability_A.h5").exists() else None

    @property
    def name(self) -> str:
        return self.case["name"]


def _img(png: bytes, alt: str) -> str:
    return f'<img class="fig" alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def _fmt(v, nd=3):
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(v)
    if isinstance(v, float):
        return "–" if not np.isfinite(v) else f"{v:.{nd}g}"
    return html.escape(str(v))


def _table(header, rows, cls=None) -> str:
    th = "".join(f"<th>{h}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<div class="tablewrap"><table{f" class={cls!r}" if cls else ""}><tr>{th}</tr>{body}</table></div>'


def _nroll(rr):
    n_in = rr.get("count_in_bed", rr["count"])
    return f"{n_in}" + (f" (+{rr['count'] - n_in} above)" if rr["count"] > n_in else "")


def _verdict_html(v):
    cls = {"agrees": "agrees", "rolls misplaced": "misplaced", "different rolls": "different"}.get(v, "")
    return f'<span class="{cls}">{html.escape(v)}</span>'


def read_stability(path: Path):
    """σ_eff(q) curves, Γc, q_m and the parameters (T, R, height, width) from stability_A.h5.

    Layout of docs/model_a_stability.md: q (nq), sigma_eff (nΓ, nq) with gamma (nΓ), gamma_c, q_m;
    per-Γ groups are accepted too.
    """
    curves, gc, qm, attrs = [], None, None, {}
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: f.attrs[k] for k in ("T", "R", "height", "width") if k in f.attrs}
            def scalar(name):
                if name in f:
                    return float(np.asarray(f[name][()]).ravel()[0])
                if name in f.attrs:
                    return float(np.asarray(f.attrs[name]).ravel()[0])
                return None
            gc, qm = scalar("gamma_c"), scalar("q_m")
            if "sigma_eff" in f and isinstance(f["sigma_eff"], h5py.Dataset):
                s = np.asarray(f["sigma_eff"][()], float)
                q = np.asarray(f["q"][()], float)
                gam = np.atleast_1d(np.asarray(f["gamma"][()], float)) if "gamma" in f else \
                    np.atleast_1d(np.asarray(f["sigma_eff"].attrs.get("gamma", np.nan), float))
                s2 = np.atleast_2d(s)
                if s2.shape[-1] != q.size and s2.shape[0] == q.size:
                    s2 = s2.T
                for g, row in zip(gam, s2):
                    curves.append({"gamma": float(g), "q": q, "sigma": row})
            else:
                grp = f["sigma_eff"] if "sigma_eff" in f else f
                for k in grp:
                    obj = grp[k]
                    if isinstance(obj, h5py.Group) and "sigma_eff" in obj and "q" in obj:
                        g = obj.attrs.get("gamma", obj["gamma"][()] if "gamma" in obj else np.nan)
                        curves.append({"gamma": float(np.asarray(g).ravel()[0]), "q": obj["q"][()],
                                       "sigma": obj["sigma_eff"][()]})
                    elif isinstance(obj, h5py.Dataset) and "q" in f and k not in ("q", "gamma_c", "q_m"):
                        g = obj.attrs.get("gamma")
                        if g is not None:
                            curves.append({"gamma": float(g), "q": f["q"][()], "sigma": obj[()]})
    except (OSError, KeyError, ValueError):
        raise InputError(f"{path}: not a readable stability file (expected q, sigma_eff per Γ, gamma_c, q_m)") from None
    curves.sort(key=lambda c: c["gamma"])
    return curves, gc, qm, attrs


def bench_tables(docs: Path) -> str:
    out = []
    for p in sorted((docs / "bench").glob("*.json")) if (docs / "bench").is_dir() else []:
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError):
            out.append(f"<p class='note'>{html.escape(p.name)}: unreadable JSON, skipped</p>")
            continue
        rows = _flatten(data)
        out.append(f"<h3>{html.escape(p.stem)}</h3>" + _table(["key", "value"], [[html.escape(k), _fmt(v, 4)]
                                                                                  for k, v in rows[:60]]))
    return "".join(out)


def _flatten(d, prefix=""):
    rows = []
    if isinstance(d, dict):
        for k, v in d.items():
            rows.extend(_flatten(v, f"{prefix}{k}." if not isinstance(v, (int, float, str, bool)) and v is not None
                                 else f"{prefix}{k}"))
    elif isinstance(d, list):
        if all(isinstance(x, (int, float)) for x in d) and len(d) <= 12:
            rows.append((prefix.rstrip("."), ", ".join(_fmt(float(x), 3) for x in d)))
        else:
            for i, v in enumerate(d[:20]):
                rows.extend(_flatten(v, f"{prefix}{i}."))
    else:
        rows.append((prefix.rstrip("."), d))
    return rows


def build_report(dirs: list[Path], out: Path, docs: Path) -> Path:
    cases = [Case(d) for d in dirs]   # every input checked before anything is written
    figs: dict[str, bytes] = {}
    sections, nav = [], []

    # --- overview ------------------------------------------------------------------
    rows = []
    for c in cases:
        r = c.cmp
        cells = [html.escape(c.name), _fmt(r["gamma"]), _fmt(r["derived"]["aspect_ratio_bed"]),
                 _nroll(r["rolls"]["dem"])]
        for m in ("A", "B"):
            if m in r["matches"]:
                cells += [_nroll(r["rolls"][m]), _verdict_html(r["matches"][m]["verdict"])]
            else:
                cells += ["–", "–"]
        cells.append(html.escape(r["best_model"] or "neither"))
        rows.append(cells)
    sections.append(("overview", "Verdicts", "<p class='note'>Which model places the convection rolls where the DEM "
                     "does. <i>agrees</i>: same number and sense of rolls, every centre within twice the combined "
                     "position error (at least one cell), same up/down flow at the walls and in the middle; "
                     "<i>rolls misplaced</i>: same rolls, elsewhere; <i>different rolls</i>: number or sense "
                     "differ. Rolls count only if they stand above the coarse-graining error bars; only rolls inside the "
                     "bed (centre below the settled bed height) are compared, those above are listed as '+n above'.</p>" +
                     _table(["case", "Γ", "h_bed/W", "DEM rolls", "A rolls", "A verdict", "B rolls", "B verdict",
                             "best"], rows)))

    # --- per case fields -----------------------------------------------------------
    body = []
    for c in cases:
        floor = float(c.case["cg"]["density_floor"])
        sources = {"dem": c.fields, **c.sols}
        rolls = {}
        for n, fs in sources.items():
            rr = dict(c.cmp["rolls"][n])
            rr["_psi"] = stream_function(fs.get("cycle_mean", "jx"), fs.get("cycle_mean", "jz"), fs.grid)[0]
            rolls[n] = rr
        sub = {n: f"{_nroll(rolls[n])} roll(s) in the bed" + (f" — {c.cmp['matches'][n]['verdict']}" if n in c.cmp["matches"]
                                                     else "") for n in sources}
        fig = plots.fig_case_fields(f"{c.name}: Γ = {c.case['drive']['gamma']:g}, bed aspect ratio "
                                    f"{c.cmp['derived']['aspect_ratio_bed']:.2f}", sources, rolls, floor,
                                    c.cmp["derived"]["bed_height"], sub)
        key = f"fields_{c.name}"
        figs[key] = plots.png_bytes(fig)
        dom_rows = []
        for m in c.models:
            for sense in ("ccw", "cw"):
                dm = (c.cmp["matches"][m].get("dominant") or {}).get(sense)
                if dm:
                    dom_rows.append([f"model {m}", sense, _fmt(dm["distance"]), _fmt(dm["d_height_over_bed"]),
                                     _fmt(dm["d_wall_distance"]), _fmt(dm["strength_ratio"])])
        fe_rows = []
        for m in c.models:
            fe = c.cmp["field_errors"][m]
            cm, ph = fe["cycle_mean"], fe["phase"] or {}
            fe_rows.append([f"model {m}"] + [_fmt(cm[q]["z_rms"]) for q in ("rho", "vx", "vz")] +
                           [_fmt((ph.get(q) or {}).get("z_rms")) for q in ("rho", "vx", "vz")] +
                           [_fmt(cm[q]["rel_rms"]) for q in ("rho", "vx", "vz")])
        roll_rows = []
        for n in sources:
            for r in c.cmp["rolls"][n]["rolls"]:
                roll_rows.append([plots.SOURCE_LABEL.get(n, n), r["sense"] + ("" if r.get("in_bed", True) else " (above bed)"), f"{r['x']:.2f} ± {r['x_err'] or 0:.2f}",
                                  f"{r['z']:.2f} ± {r['z_err'] or 0:.2f}", f"{r['height_over_bed']:.2f}",
                                  f"{r['wall_distance']:.2f}", _fmt(r["strength"]), _fmt(r["significance"], 3)])
        flows = [[plots.SOURCE_LABEL.get(n, n)] + [c.cmp["rolls"][n]["flow"][k]["direction"]
                                                   for k in ("left_wall", "middle", "right_wall")] for n in sources]
        body.append(
            f"<h3 id='case-{html.escape(c.name)}'>{html.escape(c.name)}</h3>"
            f"<p class='note'>{html.escape(c.case.get('description', ''))} — run dir <code>{html.escape(str(c.dir))}</code>."
            " Top: cycle-mean density (shared scale) with streamlines of the mean velocity ⟨j⟩/⟨ρ⟩ and the roll "
            "centres (1σ bars); dotted line: settled bed height. Bottom: stream function ψ of the mean mass flux "
            "(shared symmetric scale).</p>" + _img(figs[key], f"fields {c.name}") +
            "<b>Field errors</b> <span class='note'>(z: rms of (model − DEM)/σ_DEM over the bed, cycle mean and "
            "per phase; rel: ‖model − DEM‖/‖DEM‖)</span>"
            + _table(["", "ρ z", "vx z", "vz z", "ρ z (phase)", "vx z (phase)", "vz z (phase)", "ρ rel", "vx rel",
                      "vz rel"], fe_rows) +
            "<b>Mean vertical flow in the bed</b>" +
            _table(["", "left wall", "middle", "right wall"], flows) +
            "<b>Strongest roll of each sense, model − DEM</b>" +
            _table(["", "sense", "centre distance", "Δ z/h_bed", "Δ wall distance", "strength ratio"],
                   dom_rows or [["no roll of a common sense"] + [""] * 5]) +
            "<b>Rolls</b>" +
            _table(["source", "sense", "x", "z", "z / h_bed", "wall dist.", "|ψ|", "|ψ|/σψ"],
                   roll_rows or [["no significant rolls"] + [""] * 7]))
    sections.append(("cases", "Cases: DEM | model A | model B", "".join(body)))

    # --- rolls vs aspect ratio -----------------------------------------------------------
    figs["rolls_vs_aspect"] = plots.png_bytes(plots.fig_rolls_vs_aspect([c.cmp for c in cases]))
    sections.append(("aspect", "Rolls versus aspect ratio", _img(figs["rolls_vs_aspect"], "rolls vs aspect ratio")))

    # --- fits ----------------------------------------------------------------------------
    fit_list = [(c.name, m, f) for c in cases for m, f in sorted(c.fits.items())]
    if fit_list:
        rows = []
        for name, m, f in fit_list:
            for meth, res in f.get("methods", {}).items():
                flag = "" if res["converged"] else f" <span class='flag'>not converged</span>"
                vals = ", ".join(f"{n} = {_fmt(p['value'], 4)} ± {_fmt(max(p.get('stderr') or 0, p.get('stderr_bootstrap') or 0), 2)}"
                                 for n, p in res["params"].items())
                msg = res["message"] if not res["converged"] else "ok"
                rows.append([html.escape(name), m, meth + flag, vals, _fmt(res["misfit"]), _fmt(res["wall_time_s"]),
                             f"<span class='msg'>{html.escape(msg)}</span>"])
        fig = plots.fig_fit_params(fit_list)
        html_fit = ("<p class='note'>± is the larger of the covariance and the bootstrap (phase bins) standard "
                    "error. A fit that did not converge keeps its best estimate and is flagged.</p>" +
                    _table(["case", "model", "method", "parameters (1σ)", "misfit", "wall time [s]", "status"], rows))
        if fig is not None:
            figs["fit_params"] = plots.png_bytes(fig)
            html_fit += _img(figs["fit_params"], "fitted parameters")
        sections.append(("fits", "Fitted coefficients", html_fit))

    # --- stability -------------------------------------------------------------------------
    stab = []
    for c in cases:
        if c.stability is None:
            continue
        curves, gc, qm, at = read_stability(c.stability)
        if not curves:
            stab.append(f"<p class='note'>{html.escape(str(c.stability))}: no σ_eff curves found.</p>")
            continue
        key = f"sigma_eff_{c.name}"
        desc = ", ".join(f"{k} = {float(v):g}" for k, v in at.items())
        figs[key] = plots.png_bytes(plots.fig_sigma_eff(curves, gc, qm, f"model A, {c.name}" +
                                                        (f" ({desc})" if desc else "")))
        stab.append(_img(figs[key], f"sigma_eff {c.name}"))
    if stab:
        sections.append(("stability", "Linear stability of the bouncing state (model A)",
                         "<p class='note'>Effective growth rate σ_eff(q) of the bouncing state per Γ, from "
                         "<code>stability_A.h5</code>.</p>" + "".join(stab)))

    # --- benchmarks ------------------------------------------------------------------------------
    extra = []
    figdir = docs / "figures"
    for p in sorted(figdir.glob("*.png")) if figdir.is_dir() else []:
        extra.append(f"<h3>{html.escape(p.stem.replace('_', ' '))}</h3>" + _img(p.read_bytes(), p.stem))
    bt = bench_tables(docs)
    if extra or bt:
        sections.append(("bench", "Speed, accuracy and stability maps (docs/figures, docs/bench)",
                         "".join(extra) + bt))

    nav_html = "".join(f"<a href='#{k}'>{html.escape(t)}</a>" for k, t, _ in sections)
    body_html = "".join(f"<section id='{k}'><h2>{html.escape(t)}</h2>{b}</section>" for k, t, b in sections)
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    page = string.Template(TEMPLATE.read_text()).substitute(
        title="Granular convection: DEM versus continuum models A and B",
        subtitle=f"{len(cases)} case(s): " + ", ".join(html.escape(c.name) for c in cases) + f" · generated {now}",
        nav=nav_html, body=body_html, footer=f"granconv {html.escape(code_version())} · paper units: length g/ω², "
                                             "time 1/ω, velocity g/ω; density = solid volume fraction")
    out.mkdir(parents=True, exist_ok=True)
    for k, png in figs.items():
        with atomic_path(out / f"{k}.png") as tmp:
            tmp.write_bytes(png)
    index = out / "index.html"
    with atomic_path(index) as tmp:
        tmp.write_text(page)
    for p in [index] + [out / f"{k}.png" for k in figs]:
        p.chmod(0o644)  # a report is for reading (mkstemp made it private)
    return index


def run(args) -> int:
    dirs = case_dirs(args.run_dirs)
    out = Path(args.out) if args.out else (Path(args.run_dirs[0]) / "report" if len(args.run_dirs) == 1
                                           else Path(args.run_dirs[0]).parent / "report")
    index = build_report(dirs, out, Path(args.docs))
    print(f"granconv report: {index.resolve()}")
    return 0
