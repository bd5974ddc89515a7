"""`granconv report RUN_DIR... [--out DIR]`: one self-contained HTML report (+ the PNGs).

Each RUN_DIR is a case directory (holding case.toml) or a sweep directory whose
sub-directories are case directories. Every case needs case.toml, fields.h5 and
compare.json (and the solutions compare.json names); fit_*.json and stability_A.h5 are
optional. The report: verdicts with the parameters each model was solved at (± the fit's
1σ) and the flags that qualify them (fit unusable, solution not converged); per case
DEM | model A | model B side by side (density, mean-flow streamlines, roll centres; ψ below;
a colour scale per panel), the solutions' parameters, grids and convergence; roll-centre
height and wall distance vs aspect ratio; fitted parameters with uncertainties, variance
explained and usability; σ_eff(q) from stability_A.h5; the figures docs/figures/*.png and
tables docs/bench/*.json when present. HTML: templates/report.html (Jinja2); content:
compare.report.build; figures: compare.report.plots. Figures are embedded as base64, so
DIR/index.html stands alone; the same PNGs are written beside it.
"""
from __future__ import annotations

import sys
from pathlib import Path

from compare.report.build import build_report
from compare.report.inputs import case_dirs

ROOT = Path(__file__).resolve().parents[2]
# the repository's docs/ in a checkout; in an installed wheel the copy packaged beside this module
DOCS = ROOT / "docs" if (ROOT / "docs" / "bench").is_dir() else Path(__file__).resolve().parent / "docs"


def add_arguments(p) -> None:
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="case directories or sweep directories")
    p.add_argument("--out", default=None, help="output directory (default: RUN_DIR/report for one RUN_DIR, "
                                               "else report/ beside the first)")
    p.add_argument("--docs", default=str(DOCS), help="where docs/figures and docs/bench are looked for")


def run(args) -> int:
    dirs = case_dirs(args.run_dirs)
    out = Path(args.out) if args.out else (Path(args.run_dirs[0]) / "report" if len(args.run_dirs) == 1
                                           else Path(args.run_dirs[0]).parent / "report")
    docs = Path(args.docs)
    if not (docs / "bench").is_dir() and not (docs / "figures").is_dir():
        print(f"granconv report: no {docs}/bench or {docs}/figures: the speed, accuracy and stability section "
              "is left out (pass --docs DIR)", file=sys.stderr)
    index = build_report(dirs, out, docs)
    print(f"granconv report: {index.resolve()}")
    return 0
