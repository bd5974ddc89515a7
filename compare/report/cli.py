"""`granconv report RUN_DIR... [--out DIR]`: one self-contained HTML report (+ the PNGs).

Arguments only; the stage is `compare.report.stage.ReportStage` (Python: `run_report`).
Each RUN_DIR is a case directory (holding case.toml) or a sweep directory whose
sub-directories are case directories; figures are embedded, so DIR/index.html stands alone.
"""
from __future__ import annotations


def add_arguments(p) -> None:
    from compare.report.stage import DOCS

    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="case directories or sweep directories")
    p.add_argument("--out", default=None, help="output directory (default: RUN_DIR/report for one RUN_DIR, "
                                               "else report/ beside the first)")
    p.add_argument("--docs", default=str(DOCS), help="where docs/figures and docs/bench are looked for")
    p.add_argument("--force", action="store_true", help="rewrite even if the report is up to date")


def stage_from_args(args):
    from compare.report.stage import ReportStage

    return ReportStage(args.run_dirs, args.out, args.docs)


def main(args) -> int:
    stage_from_args(args).run(force=args.force, progress=False)
    return 0
