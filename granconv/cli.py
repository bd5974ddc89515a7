"""`granconv` command line: one subcommand per stage.

Each subcommand module provides `add_arguments(parser)` and `main(args) -> int`; a stage's
module also `stage_from_args(args)` (a `granconv.stage.Stage`), which gives every stage the
flag `--input-hash` (print the hash its output would carry; run nothing). Modules are
imported only when their subcommand runs, so `granconv --help` is instant.
Bad input (`InputError`) becomes one line on stderr and exit status 2; a solver
blow-up (`SolverBlowUp`) one line and exit status 3; never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from granconv import __version__
from granconv.errors import InputError, SolverBlowUp

# name → (module, one-line help); the data walks down this list
SUBCOMMANDS = [
    ("case", "granconv.case_cli", "validate a case file and print its geometry mapping and units"),
    ("dem", "dem_cases.cli", "run a LIGGGHTS vibrated bed from a case file; particles → H5MD particles.h5"),
    ("cg", "coarse_grain.cli", "coarse-grain particles.h5 → fields.h5 (rho, v, T_g, stress; mean, phase, drift)"),
    ("seeds", "coarse_grain.seeds", "combine the fields.h5 of several DEM seeds of one case (seed-to-seed errors)"),
    ("solve", "continuum.cli", "solve continuum model A or B for a case → solution.h5"),
    ("stability", "continuum.floquet.cli", "Floquet stability of model A's bouncing state: sigma_eff(q), Gamma_c, q_m"),
    ("fit", "compare.fit.cli", "fit T, R (model A) or tau (model B) to coarse-grained fields"),
    ("compare", "compare.comparison.cli", "compare DEM fields with model A and B solutions in a run directory"),
    ("report", "compare.report.cli", "write the HTML report for one or more run directories"),
    ("sweep", "compare.sweep.cli", "run a batch sweep of cases on Dask, resumable"),
    ("campaign", "compare.campaign.cli", "summarise sweeps: per-case rolls with seed error bars, onset fit, verdicts"),
]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too; keep just the line)
        self.exit(2, f"granconv: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="granconv", description="Granular-convection workbench: DEM vs continuum models A and B.")
    p.add_argument("--version", action="version", version=f"granconv {__version__}")
    sub = p.add_subparsers(dest="stage", metavar="STAGE", parser_class=_Parser)
    for name, module, help_text in SUBCOMMANDS:
        sp = sub.add_parser(name, help=help_text, description=help_text)
        sp.set_defaults(_module=module)
        if name == (sys.argv[1] if len(sys.argv) > 1 else None) or os.environ.get("GRANCONV_ALL_ARGS"):
            try:
                mod = importlib.import_module(module)
                mod.add_arguments(sp)
                if hasattr(mod, "stage_from_args"):
                    sp.add_argument("--input-hash", action="store_true",
                                    help="print the input hash the output would carry and exit (runs nothing)")
            except ModuleNotFoundError as e:
                if e.name and (e.name == module or module.startswith(e.name + ".")):
                    sp.set_defaults(_missing=True)
                else:
                    raise
    return p


def main(argv: list[str] | None = None) -> int:
    if argv is not None:
        sys.argv = ["granconv", *argv]
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:])
    if not args.stage:
        parser.print_help()
        return 0
    if getattr(args, "_missing", False):
        print(f"granconv: error: stage {args.stage!r} is not available in this build", file=sys.stderr)
        return 2
    try:
        return _dispatch(importlib.import_module(args._module), args)
    except InputError as e:
        print(f"granconv: error: {e}", file=sys.stderr)
        return e.exit_code
    except SolverBlowUp as e:
        print(f"granconv: solver stopped: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("granconv: interrupted", file=sys.stderr)
        return 130


def _dispatch(mod, args) -> int:
    if getattr(args, "input_hash", False):
        print(mod.stage_from_args(args).input_hash())
        return 0
    entry = getattr(mod, "main", None) or mod.run
    return int(entry(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
