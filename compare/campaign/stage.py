"""The campaign stage: sweep directories → per-case summaries with seed error bars, figures, verdicts.

    from compare.campaign.stage import CampaignStage
    CampaignStage(["runs/aspect"], "docs/campaign").run()

Reads the compare.json of every case directory under the sweep directories (cases still
running are left out and counted), groups the seeds of each case, and writes to OUT:
summary.json (the record: groups, onset fit, verdict table, what was missing), cases.csv (one
row per case and seed), verdicts.md and cases.md (for the README), the figures and campaign.html.
Every file read (case.toml, compare.json, fit_X.json, fields.h5 of each seed, grid_check_X/compare.json) is an
upstream artifact; the lifecycle (`granconv.stage`) hashes, skips,
sets aside and writes atomically.
"""
from __future__ import annotations

import csv
import io
from collections import Counter
from pathlib import Path

from granconv.errors import InputError
from granconv.stage import Inputs, Stage, Writer

from compare.campaign.aggregate import aggregate
from compare.campaign.collect import SOURCES, collect
from compare.campaign.onset import fit_onset, fit_onset_measured
from compare.campaign.verdicts import verdict_table

CAMPAIGN_VERSION = 5  # 4: two-grid errors where a grid check exists; 5: an onset needs a bracketed threshold
MIN_ONSET_GAMMAS = 5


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


def model_onsets(onset_groups: list[dict], n_boot: int) -> dict[str, dict]:
    """Each model's onset from its circulation against Γ (one solve per bed, the roll finder's error bar),
    by the DEM's law and fit (`fit_onset_measured`); models with no value in the series are left out."""
    out = {}
    for src in SOURCES[1:]:
        vals = {g["gamma"]: (g[src]["circulation"]["mean"], g[src]["circulation"]["err"]) for g in onset_groups
                if g.get(src, {}).get("circulation", {}).get("mean") is not None}
        if vals:
            out[src] = fit_onset_measured(vals, n_boot=n_boot)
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


def figures_png(aspect: list[dict], gamma_series: list[dict], onset: dict | None,
                models: dict | None = None) -> dict[str, bytes]:
    """file name → PNG of every figure the series allow (drawn in memory; the stage writes them)."""
    from compare.campaign import figures

    plan = []
    if aspect:
        plan.append(("aspect.png", figures.quantity_panels, (aspect, "aspect_ratio_bed", "bed aspect ratio (height / width)"),
                     f"Γ = {aspect[0]['gamma']:g}: rolls against the bed aspect ratio"))
    for series, xkey, xlabel, name in ((aspect, "aspect_ratio_bed", "bed aspect ratio", "aspect_fits.png"),
                                       (gamma_series, "gamma", "Γ", "gamma_fits.png")):
        if series:
            plan.append((name, figures.fit_panels, (series, xkey, xlabel),
                         "fitted constants (constitutive, total stress) and how much they explain"))
    if gamma_series:
        plan.append(("gamma.png", figures.quantity_panels, (gamma_series, "gamma", "Γ"),
                     f"bed aspect ratio {gamma_series[0]['aspect_ratio_bed']:.2f}: rolls against Γ"))
        plan.append(("onset.png", figures.onset_figure, (gamma_series, onset or {}, models or {}), "onset of convection"))
    out = {}
    for name, draw, args, title in plan:
        buf = io.BytesIO()
        if draw(*args, buf, title) is not None:  # a figure function returns None when it has nothing to draw
            out[name] = buf.getvalue()
    return out


READS = ("case.toml", "compare.json", "fields.h5", "fit_*.json", "seed_*/case.toml", "seed_*/fields.h5",
         "grid_check_*/compare.json")


def campaign_upstream(records: list[dict]) -> dict[str, Path]:
    """role → every file the records were read from (compare.collect), numbered."""
    files = sorted({p for d in {r["dir"] for r in records} for pattern in READS for p in Path(d).glob(pattern)})
    up = {}
    for i, p in enumerate(files):
        base = p.stem if p.name.startswith("fit_") else p.name.split(".")[0]
        up[f"{base}.{i}"] = p
    return up


class CampaignStage(Stage):
    """Summaries over every compared case of the sweep directories."""

    name = "campaign"
    version = CAMPAIGN_VERSION

    def __init__(self, sweep_dirs, out, *, n_boot: int = 500, log=None):
        super().__init__(log=log)
        self.sweep_dirs, self.out, self.n_boot = [Path(d) for d in sweep_dirs], Path(out), n_boot

    def outputs(self) -> list[Path]:
        return [self.out / "summary.json", self.out / "cases.csv", self.out / "campaign.html"]

    def declare(self) -> Inputs:
        if isinstance(self.n_boot, bool) or not isinstance(self.n_boot, int) or self.n_boot < 0:
            raise InputError(f"--boot = {self.n_boot} is invalid; allowed: an integer >= 0")
        self.records = collect(self.sweep_dirs)
        if not self.records:
            raise InputError(f"campaign: no case with DEM fields or a compare.json under "
                             f"{', '.join(map(str, self.sweep_dirs))}")
        return Inputs(upstream=campaign_upstream(self.records),
                      settings={"boot": self.n_boot, "sweeps": [str(d) for d in self.sweep_dirs]})

    def _compute(self) -> tuple[dict, dict[str, bytes]]:
        groups = aggregate(self.records)
        aspect, gamma_series = split_axes(groups)
        samples = onset_samples(self.records, gamma_series)
        onset = fit_onset(samples, n_boot=self.n_boot) if len(samples) >= MIN_ONSET_GAMMAS else None
        models = model_onsets(gamma_series, self.n_boot)
        figs = figures_png(aspect, gamma_series, onset, models)
        summary = {"sweeps": [str(d) for d in self.sweep_dirs], "n_records": len(self.records),
                   "groups": groups, "aspect_series": [g["group"] for g in aspect],
                   "gamma_series": [g["group"] for g in gamma_series], "onset": onset, "onset_models": models,
                   "verdicts": verdict_table(aspect, gamma_series, onset, models), "figures": list(figs)}
        return summary, figs

    def _write(self, result, out: Writer) -> None:
        from compare.campaign.page import cases_markdown, page_html, verdicts_markdown

        summary, figs = result
        for name, png in figs.items():
            out.bytes(self.out / name, png)
        out.text(self.out / "cases.csv", cases_csv(self.records))
        out.text(self.out / "campaign.html", page_html(summary))
        out.text(self.out / "verdicts.md", verdicts_markdown(summary))
        out.text(self.out / "cases.md", cases_markdown(summary))
        out.json(self.out / "summary.json", summary)
