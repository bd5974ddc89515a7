"""`granconv solve {A,B} CASE.toml --out CASE_DIR` → CASE_DIR/solution_<model>.h5.

Arguments only; the stage is `continuum.stage.SolveStage` (Python: `continuum.stage.run_solve`).
Progress bar over periods on stderr.
"""
from __future__ import annotations

import argparse

from granconv.progress import add_flag as add_progress_flag


def _positive_int(name, key=None):
    """A positive integer flag, at most what the case key (continuum.KEY) allows."""
    from granconv.case import SCHEMA
    from granconv.schema import flag

    return flag(name, int, 1, like=SCHEMA["continuum"][key or name.removeprefix("--").replace("-", "_")])


def add_arguments(p: argparse.ArgumentParser) -> None:
    from continuum.models import model_names
    p.add_argument("model", choices=model_names(), help="continuum model")
    p.add_argument("case", help="case TOML file")
    p.add_argument("--out", required=True, help="case directory; writes solution_<model>.h5 there")
    p.add_argument("--nx", type=_positive_int("--nx"), help="cells across (default: continuum.nx)")
    p.add_argument("--nz", type=_positive_int("--nz"), help="cells up (default: continuum.nz)")
    p.add_argument("--cycles", type=_positive_int("--cycles"), help="periods (default: continuum.cycles)")
    p.add_argument("--average-cycles", type=_positive_int("--average-cycles"),
                   help="last periods averaged (default: continuum.average_cycles)")
    p.add_argument("--converge", choices=["auto", "periodic", "stationary", "off"],
                   help="criterion that ends the run (default: continuum.converge; off with --cycles)")
    p.add_argument("--max-cycles", type=_positive_int("--max-cycles"),
                   help="cap on the periods of a converging run (default: continuum.max_cycles)")
    p.add_argument("--accelerator", choices=["none", "anderson"],
                   help="periodic-orbit accelerator (default: continuum.accelerator)")
    p.add_argument("--integrator", choices=["auto", "auto-rk2", "explicit", "explicit-rk2", "imex"], help="time stepper (default: continuum.integrator)")
    p.add_argument("--fit", metavar="FIT.json",
                   help="take the model's parameters from a `granconv fit` result (its best estimate); "
                        "an unusable fit (not converged, flagged) falls back to the case values with a warning")
    p.add_argument("--grid", choices=["case", "auto"], default="case",
                   help="case: continuum.nx, nz; auto: the coarsest grid the model's resolution criterion "
                        "(one cell per Stokes layer sqrt(2 nu)) accepts at its parameters (--nx/--nz still win)")
    p.add_argument("--force", action="store_true", help="recompute even if the output is up to date")
    add_progress_flag(p)


def stage_from_args(args):
    from continuum.stage import SolveStage

    return SolveStage(args.case, args.model, args.out, nx=args.nx, nz=args.nz, cycles=args.cycles,
                      average_cycles=args.average_cycles, integrator=args.integrator, converge=args.converge,
                      max_cycles=args.max_cycles, accelerator=args.accelerator, fit=args.fit,
                      grid=args.grid)


def main(args) -> int:
    stage_from_args(args).run(force=args.force, progress=False if args.no_progress else None)
    return 0
