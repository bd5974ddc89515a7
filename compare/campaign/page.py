"""campaign.html from compare/campaign/templates/campaign.html (string.Template, no HTML in code paths)."""
from __future__ import annotations

import html
import math
from pathlib import Path
from string import Template

from compare.campaign.aggregate import present_sources

TEMPLATE = Path(__file__).resolve().parent / "templates" / "campaign.html"
LABEL = {"dem": "DEM", "A": "model A", "B": "model B", "C": "model C"}


def fmt(v, e=None) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    s = f"{v:.3g}"
    if e is not None and isinstance(e, (int, float)) and math.isfinite(e):
        s += f" ± {e:.2g}"
    return s


def table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def verdict_rows(verdicts: list[dict], sources: list[str]) -> list[list[str]]:
    rows = []
    for v in verdicts:
        cells = [html.escape(v["claim"]), html.escape(v["measure"])]
        for src in sources:
            a = v.get(src)
            cells.append("–" if a is None else f"{fmt(a.get('value'), a.get('err'))}<br>{html.escape(a['reading'])}")
        rows.append(cells)
    return rows


def group_rows(groups: list[dict], sources: list[str]) -> list[list[str]]:
    rows = []
    for g in groups:
        for src in sources:
            s = g[src]
            fit = ", ".join(f"{n} = {fmt(m['mean'], m['err'])}" for n, m in (s.get("fit") or {}).items())
            conv = "" if src == "dem" else f"{s.get('converged', 0)}/{s['seeds']} converged; fit {s.get('fit_converged', 0)}/{s['seeds']}"
            rows.append([f"{g['gamma']:g}", f"{g['aspect_ratio_bed']:.2f}", str(len(g["seeds"])), LABEL[src],
                         fmt(s["n_rolls"]["mean"], s["n_rolls"]["err"]),
                         fmt(s["strongest_height_over_bed"]["mean"], s["strongest_height_over_bed"]["err"]),
                         fmt(s["strongest_wall_distance_over_width"]["mean"], s["strongest_wall_distance_over_width"]["err"]),
                         fmt(s["circulation"]["mean"], s["circulation"]["err"]),
                         fmt(s["walls_down"]["mean"]), html.escape(fit), conv])
    return rows


def page_html(summary: dict) -> str:
    """campaign.html's text: every value from the summary escaped, the markup from the template."""
    sources = present_sources(summary["groups"])
    figures = "".join(f'<img src="{html.escape(n)}" alt="{html.escape(n)}">' for n in summary["figures"])
    page = Template(TEMPLATE.read_text()).substitute(
        n_records=summary["n_records"], n_groups=len(summary["groups"]),
        sweeps=html.escape(", ".join(summary["sweeps"])),
        verdicts=table(["claim", "measure"] + [LABEL[s] for s in sources], verdict_rows(summary["verdicts"], sources)),
        figures=figures or "<p>no series with two or more values yet</p>",
        groups=table(["Γ", "bed AR", "seeds", "source", "rolls", "height/bed", "wall dist./width", "max|ψ|",
                      "walls down", "fitted", "flags"], group_rows(summary["groups"], sources)))
    return page


def _md_cell(a: dict | None) -> str:
    if a is None:
        return "–"
    num = fmt(a.get("value"), a.get("err"))
    return a["reading"] if num == "–" else f"{num}: {a['reading']}"


def verdicts_markdown(summary: dict) -> str:
    """The verdict table as Markdown (verdicts.md), for the README and docs/results."""
    sources = present_sources(summary["groups"])
    lines = ["| claim | measure | " + " | ".join(LABEL[s] for s in sources) + " |",
             "|---|---|" + "---|" * len(sources)]
    for v in summary["verdicts"]:
        cells = [v["claim"], v["measure"]] + [_md_cell(v.get(s)) for s in sources]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def _fit_cell(fit: dict | None) -> str:
    if not fit:
        return "–"
    vals = ", ".join(f"{n} = {fmt(p.get('value'), p.get('err'))}" for n, p in fit["params"].items())
    fve = ", ".join(f"{k} {v:.0%}" for k, v in fit["fve"].items() if isinstance(v, (int, float)))
    return f"{vals} (explains: {fve}){'' if fit['converged'] else ' — unusable'}"


def cases_markdown(summary: dict) -> str:
    """One row per case (seeds grouped): the DEM's roll and flow measures and each model's fit."""
    cols = ["Γ", "bed AR", "grains", "seeds", "rolls (per seed)", "rolls (combined)", "height / bed",
            "wall dist. / width", "max ψ", "walls down", "wall layer / d", "wall layer / width", "λ / d", "fit A", "fit B"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for g in summary["groups"]:
        d, c = g["dem"], g.get("dem_combined") or {}
        cell = lambda m: fmt(m["mean"], m["err"]) if m else "–"  # noqa: E731
        row = [f"{g['gamma']:g}", f"{g['aspect_ratio_bed']:.2f}", str(g["n_grains"]), str(len(g["seeds"])),
               cell(d["n_rolls"]), cell(c.get("n_rolls")), cell(d["strongest_height_over_bed"]),
               cell(d["strongest_wall_distance_over_width"]), cell(d["circulation"]), cell(d["walls_down"]),
               cell(d.get("wall_layer_over_d")), cell(d.get("wall_layer_over_width")), cell(d.get("centre_decay_over_d")),
               _fit_cell(g.get("fits", {}).get("A")), _fit_cell(g.get("fits", {}).get("B"))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"
