"""`granconv compare CASE_DIR [--models A,B,C]`: DEM fields against model solutions in one run directory.

Arguments only; the stage is `compare.comparison.stage.CompareStage` (Python: `compare_run`).
"""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("run_dir", help="case directory holding case.toml, fields.h5 and solution_<M>.h5 per model")
    p.add_argument("--models", default=None,
                   help="models to compare, comma-separated (default: every model with a solution_<M>.h5 there)")
    p.add_argument("--force", action="store_true", help="recompute even if compare.json is up to date")


def stage_from_args(args):
    from compare.comparison.stage import CompareStage, parse_models

    return CompareStage(args.run_dir, None if args.models is None else parse_models(args.models))


def main(args) -> int:
    stage_from_args(args).run(force=args.force, progress=False)
    return 0
