"""`granconv campaign SWEEP_DIR... --out DIR`: per-case summaries with seed error bars, figures, verdicts.

Reads the compare.json of every case directory under the sweep directories (cases still
running are left out and counted), groups the seeds of each case, and writes to DIR:
cases.csv (one row per case and seed), summary.json (groups, onset fit, verdict table, what
was missing), aspect.png / onset.png, and campaign.html. Small files only: they are committed.
"""
from __future__ import annotations

import csv
import io
import json
from collections import Counter
from pathlib import Path

from granconv.artifacts import atomic_path, write_json_atomic
from granconv.errors import InputError
from granconv.schema import flag

from compare.campaign.aggregate import aggregate
from compare.campaign.collect import SOURCES, collect
from compare.campaign.onset import fit_onset
from compare.campaign.verdicts import verdict_table

MIN_ONSET_GAMMAS = 5


def add_arguments(p) -> None:
    p.add_argument("sweep_dirs", nargs="+", metavar="SWEEP_DIR", help="sweep output directories")
    p.add_argument("--out", required=True, help="directory for the summaries, figures and campaign.html")
    p.add_argument("--boot", type=flag("--boot", int, 0, 1_000_000), default=500, help="bootstrap resamples of the onset fit")


def split_axes(groups: list[dict]) -> tuple[list[dict], list[dict]]:
    """The aspect-ratio series (most common Γ) and the Γ series (most common aspect ratio)."""
    if not groups:
        return [], []
    g_common = Counter(round(g["gamma"], 6) for g in groups).most_common(1)[0][0]
    ar_common = Counter(round(g["aspect_ratio_bed"], 3) for g in groups).most_common(1)[0][0]
    aspect = [g for g in groups if round(g["gamma"], 6) == g_common]
    onset = [g for g in groups if round(g["aspect_ratio_bed"], 3) == ar_common]
    if len({round(g["aspect_ratio_bed"], 3) for g in aspect}) < 2:
        aspect = []
    if len({round(g["gamma"], 6) for g in onset}) < 2:
        onset = []
    return aspect, onset


def onset_samples(records: list[dict], onset_groups: list[dict]) -> dict[float, list[float]]:
    keys = {g["group"] for g in onset_groups}
    out: dict[float, list[float]] = {}
    for r in records:
        if r["group"] in keys and r.get("dem", {}).get("circulation") is not None:
            out.setdefault(r["gamma"], []).append(r["dem"]["circulation"])
    return out


def cases_csv(records: list[dict]) -> str:
    rows = []
    for r in records:
        row = {k: r[k] for k in ("case", "seed", "gamma", "aspect_ratio_bed", "width_mm", "n_grains", "cycles")}
        for src in SOURCES:
            for k, v in (r.get(src) or {}).items():
                if not isinstance(v, dict):
                    row[f"{src}_{k}"] = v
        rows.append(row)
    names = list(dict.fromkeys(k for row in rows for k in row))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=names)
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in names})
    return buf.getvalue()


def run_campaign(sweep_dirs, out, n_boot: int = 500) -> dict:
    """Summarise the sweeps into `out`; returns the summary that summary.json holds."""
    from compare.campaign import figures
    from compare.campaign.page import cases_markdown, verdicts_markdown, write_page

    records = collect(sweep_dirs)
    if not records:
        raise InputError(f"campaign: no case with DEM fields or a compare.json under {', '.join(map(str, sweep_dirs))}")
    groups = aggregate(records)
    aspect, gamma_series = split_axes(groups)
    samples = onset_samples(records, gamma_series)
    onset = fit_onset(samples, n_boot=n_boot) if len(samples) >= MIN_ONSET_GAMMAS else None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    made = []
    if aspect:
        made.append(figures.quantity_panels(aspect, "aspect_ratio_bed", "bed aspect ratio (height / width)",
                                            out / "aspect.png", f"Γ = {aspect[0]['gamma']:g}: rolls against the bed aspect ratio"))
    for series, xkey, xlabel, name in ((aspect, "aspect_ratio_bed", "bed aspect ratio", "aspect_fits.png"),
                                       (gamma_series, "gamma", "Γ", "gamma_fits.png")):
        if series and (p := figures.fit_panels(series, xkey, xlabel, out / name,
                                               "fitted constants (constitutive, total stress) and how much they explain")):
            made.append(p)
    if gamma_series:
        made.append(figures.quantity_panels(gamma_series, "gamma", "Γ", out / "gamma.png",
                                            f"bed aspect ratio {gamma_series[0]['aspect_ratio_bed']:.2f}: rolls against Γ"))
        made.append(figures.onset_figure(gamma_series, onset or {}, out / "onset.png", "onset of convection"))
    summary = {"stage": "campaign", "sweeps": [str(d) for d in sweep_dirs], "n_records": len(records),
               "groups": groups, "aspect_series": [g["group"] for g in aspect],
               "gamma_series": [g["group"] for g in gamma_series], "onset": onset,
               "verdicts": verdict_table(aspect, gamma_series, onset), "figures": [p.name for p in made]}
    with atomic_path(out / "cases.csv") as tmp:
        tmp.write_text(cases_csv(records))
    write_json_atomic(out / "summary.json", summary)
    write_page(summary, out / "campaign.html")
    for name, text in (("verdicts.md", verdicts_markdown(summary)), ("cases.md", cases_markdown(summary))):
        with atomic_path(out / name) as tmp:
            tmp.write_text(text)
    return summary


def run(args) -> int:
    s = run_campaign(args.sweep_dirs, args.out, n_boot=args.boot)
    print(f"granconv campaign: {s['n_records']} case runs in {len(s['groups'])} cases → {args.out}")
    for v in s["verdicts"]:
        print(f"  {v['claim']}: " + "; ".join(f"{src} {v[src]['reading']}" for src in SOURCES if src in v))
    return 0
