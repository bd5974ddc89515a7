"""`granconv fit {A,B} FIELDS.h5 [MORE.h5 ...] --case CASE.toml --out FIT.json [--method equation|forward|both|constitutive|all]`.

Arguments only; the stage is `compare.fit.stage.FitStage` (Python: `compare.fit.stage.run_fit`).
"""
from __future__ import annotations

from granconv.progress import add_flag
from granconv.schema import MAX_CELLS, flag

from continuum.models import model_names

from compare.fit.common import default_free, parameters
from compare.fit.equation import N_BOOT
from compare.fit.stage import METHODS


def add_arguments(p) -> None:
    p.add_argument("model", choices=model_names(), help="continuum model whose coefficients are fitted")
    p.add_argument("fields", nargs="+", help="coarse-grained fields.h5 (phase-resolved); several (seeds of one case) "
                   "for --method constitutive")
    p.add_argument("--case", required=True, help="the case file the fields belong to")
    p.add_argument("--out", required=True, help="output JSON (fit_A.json / fit_B.json)")
    p.add_argument("--method", choices=METHODS, default="both",
                   help="equation-based (fast), forward through the solver (accurate), both (default), constitutive "
                        "(from the measured stress), or all three")
    p.add_argument("--free", default=None,
                   help="comma-separated parameters to fit (default first, then the others: " + "; ".join(
                       f"{m}: {','.join(default_free(m))}[,{','.join(n for n in parameters(m) if n not in default_free(m))}]"
                       for m in model_names()) + ")")
    p.add_argument("--nx", type=flag("--nx", int, 1, MAX_CELLS), default=None, help="forward fit: solver cells across (default: continuum.nx)")
    p.add_argument("--nz", type=flag("--nz", int, 1, MAX_CELLS), default=None, help="forward fit: solver cells up")
    p.add_argument("--cycles", type=flag("--cycles", int, 1, 1_000_000), default=None, help="forward fit: periods integrated per solve")
    p.add_argument("--average-cycles", type=flag("--average-cycles", int, 1, 1_000_000), default=None, help="forward fit: periods averaged")
    p.add_argument("--max-solves", type=flag("--max-solves", int, 1, 100_000), default=40, help="forward fit: budget of least-squares evaluations")
    p.add_argument("--boot", type=flag("--boot", int, 0, 1_000_000), default=N_BOOT, help="bootstrap resamples (phase bins)")
    p.add_argument("--force", action="store_true", help="refit even if the output is up to date")
    add_flag(p)


def stage_from_args(args):
    from compare.fit.stage import FitStage

    return FitStage(args.model, args.fields, args.case, args.out, method=args.method, free=args.free, nx=args.nx,
                    nz=args.nz, cycles=args.cycles, average_cycles=args.average_cycles,
                    max_solves=args.max_solves, boot=args.boot)


def main(args) -> int:
    stage_from_args(args).run(force=args.force, progress=False if args.no_progress else None)
    return 0
