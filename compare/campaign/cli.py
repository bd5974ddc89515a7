"""`granconv campaign SWEEP_DIR... --out DIR`: per-case summaries with seed error bars, figures, verdicts.

Arguments only; the stage is `compare.campaign.stage.CampaignStage`. Writes to DIR: summary.json,
cases.csv (one row per case and seed), aspect.png / gamma.png / onset.png and campaign.html.
Small files only: they are committed.
"""
from __future__ import annotations

import json


def add_arguments(p) -> None:
    p.add_argument("sweep_dirs", nargs="+", metavar="SWEEP_DIR", help="sweep output directories")
    p.add_argument("--out", required=True, help="directory for the summaries, figures and campaign.html")
    from granconv.schema import flag

    p.add_argument("--boot", type=flag("--boot", int, 0, 1_000_000), default=500,
                   help="bootstrap resamples of the onset fit")
    p.add_argument("--force", action="store_true", help="rewrite even if the summaries are up to date")


def run_campaign(sweep_dirs, out, n_boot: int = 500, *, force: bool = False) -> dict:
    """Summarise the sweeps into `out`; returns the summary that summary.json holds."""
    from compare.campaign.stage import CampaignStage

    run = CampaignStage(sweep_dirs, out, n_boot=n_boot).run(force=force, progress=False)
    return json.loads(run.outputs[0].read_text())


def stage_from_args(args):
    from compare.campaign.stage import CampaignStage

    return CampaignStage(args.sweep_dirs, args.out, n_boot=args.boot)


def main(args) -> int:
    from compare.campaign.collect import SOURCES

    s = run_campaign(args.sweep_dirs, args.out, n_boot=args.boot, force=args.force)
    print(f"granconv campaign: {s['n_records']} case runs in {len(s['groups'])} cases → {args.out}")
    for v in s["verdicts"]:
        print(f"  {v['claim']}: " + "; ".join(f"{src} {v[src]['reading']}" for src in SOURCES if src in v))
    return 0
