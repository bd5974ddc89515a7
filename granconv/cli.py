"""`granconv` command line: one subcommand per stage.

Each subcommand module provides `add_arguments(parser)` and `main(args) -> int`; a stage's
module also `stage_from_args(args)` (a `granconv.stage.Stage`), which gives every stage the
flag `--input-hash` (print the hash its output would carry; run nothing). Modules are
imported only when their subcommand runs, so `granconv --help` is instant.
Bad input (`InputError`) becomes one line on stderr and exit status 2; a solver
blow-up (`SolverBlowUp`) one line and exit status 3; never a traceback (docs/reliability.md):
a file-system refusal (`OSError`: read-only, not a directory, disk full) is bad input naming
its path, anything else one line "internal error" with exit status 1 (GRANCONV_DEBUG=1 shows
the traceback). Numerical warnings (numpy, scipy) are held back while a stage runs: dropped
when it fails (its one line says why), shown once each when it succeeds.
"""
from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys
import traceback
import warnings
from pathlib import Path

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
    with warnings.catch_warnings(record=True) as held:
        warnings.simplefilter("default")
        code = _guarded(importlib.import_module, args)
    if code == 0:
        _show_warnings(held)
    return code


def one_line(msg) -> str:
    """An error message as one line (details belong in the log file the message names)."""
    lines = [ln.strip() for ln in str(msg).splitlines() if ln.strip()]
    return lines[0] if lines else msg.__class__.__name__


def os_error_line(e: OSError) -> str:
    """An OSError as one line naming the path and what the system refused."""
    where = " -> ".join(str(f) for f in (e.filename, e.filename2) if f is not None)
    what = (e.strerror or str(e) or e.__class__.__name__).lower()
    if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        what += " (disk full or over quota)"
    return f"{where}: {what}" if where else what


def _guarded(load, args) -> int:
    """Run the subcommand; every failure becomes one line on stderr and an exit status."""
    try:
        return _dispatch(load(args._module), args)
    except InputError as e:
        print(f"granconv: error: {one_line(e)}", file=sys.stderr)
        return e.exit_code
    except SolverBlowUp as e:
        print(f"granconv: solver stopped: {one_line(e)}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("granconv: interrupted", file=sys.stderr)
        return 130
    except OSError as e:
        print(f"granconv: error: {os_error_line(e)}", file=sys.stderr)
        return 2
    except MemoryError:
        print("granconv: error: out of memory; allowed: a smaller grid or fewer grains", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 — the last resort: a bug, still one line
        if os.environ.get("GRANCONV_DEBUG"):
            traceback.print_exc()
        tb = traceback.extract_tb(e.__traceback__)
        at = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        print(f"granconv: internal error: {e.__class__.__name__}: {one_line(e)}{at} "
              f"(GRANCONV_DEBUG=1 shows the traceback)", file=sys.stderr)
        return 1


def _show_warnings(held) -> None:
    """Each distinct held warning once, as one line."""
    seen = set()
    for w in held:
        key = (w.category.__name__, str(w.message))
        if key not in seen:
            seen.add(key)
            print(f"granconv: warning: {key[0]}: {one_line(w.message)}", file=sys.stderr)


def _dispatch(mod, args) -> int:
    if getattr(args, "input_hash", False):
        print(mod.stage_from_args(args).input_hash())
        return 0
    entry = getattr(mod, "main", None) or mod.run
    return int(entry(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
