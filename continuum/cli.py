"""`granconv solve {A,B} CASE.toml --out CASE_DIR` → CASE_DIR/solution_<model>.h5.

Skips the run when the output exists with the same input hash (case config +
model + solver options); an output from other inputs is set aside, never
overwritten silently; the write is atomic. Progress bar over periods on stderr.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from granconv.artifacts import set_aside, up_to_date
from granconv.case import load_case
from granconv.errors import InputError

from continuum.models import model_names


def _positive_int(name):
    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r} is invalid; allowed: a positive integer") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} = {v} is invalid; allowed: a positive integer")
        return v
    return conv


def convergence_line(cv: dict) -> str:
    """One line: the criterion met (or NOT CONVERGED), its residual against its tolerance, periods used."""
    if cv["convergence"] == "none":
        return (f"NOT CONVERGED after {cv['periods']} periods (cap {cv['max_cycles']}): periodic residual "
                f"{cv['periodic_residual']:.3g} (tol {cv['periodic_tol']:g}), stationary residual "
                f"{cv['stationary_residual']:.3g} (tol {cv['stationary_tol']:g}); flagged, not to be judged")
    return (f"{cv['convergence']} to {cv['convergence_residual']:.3g} (tol {cv['convergence_tol']:g}) after "
            f"{cv['periods']} periods, mean over periods {cv['window_first'] + 1}-{cv['window_end']}")


def add_arguments(p: argparse.ArgumentParser) -> None:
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
    p.add_argument("--integrator", choices=["auto", "explicit", "explicit-rk2", "imex"], help="time stepper (default: continuum.integrator)")
    p.add_argument("--fit", metavar="FIT.json",
                   help="take the model's parameters from a `granconv fit` result (its best estimate); "
                        "an unusable fit (not converged, flagged) falls back to the case values with a warning")
    p.add_argument("--grid", choices=["case", "auto"], default="case",
                   help="case: continuum.nx, nz; auto: the coarsest grid the model's resolution criterion "
                        "(one cell per Stokes layer sqrt(2 nu)) accepts at its parameters (--nx/--nz still win)")
    p.add_argument("--force", action="store_true", help="recompute even if the output is up to date")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from continuum.api import resolution_grid, solution_hash, solve_case
    from continuum.fitted import case_at_fit

    case = load_case(args.case)
    fitted, record = {}, {"parameter_source": "case"}
    if args.fit:
        case, fitted, record = case_at_fit(case, args.fit, args.model)
    c = case["continuum"]
    nx, nz = resolution_grid(case, args.model) if args.grid == "auto" else (c["nx"], c["nz"])
    record["grid_source"] = "auto: one cell per Stokes layer at these parameters" if args.grid == "auto" else "case"
    opts = {"nx": args.nx or nx, "nz": args.nz or nz, "cycles": args.cycles,
            "average_cycles": args.average_cycles, "integrator": args.integrator or c["integrator"],
            "converge": args.converge, "max_cycles": args.max_cycles, "accelerator": args.accelerator}
    out = Path(args.out) / f"solution_{args.model}.h5"
    h = solution_hash(case, args.model, {**opts, "fitted": fitted, **({"source": record} if args.fit else {})})
    if out.exists() and up_to_date(out, h) and not args.force:
        print(f"granconv solve: {out} is up to date (skipped)", file=sys.stderr)
        return 0
    sol = solve_case(case, args.model, progress=not args.quiet, **opts)
    sol.provenance.update(record)
    if out.exists() and not up_to_date(out, h):  # only once the new solution exists
        set_aside(out)
    sol.write(out, h, case)
    s = sol.stats
    uni = "stayed horizontally uniform (a 1D column stands for it)" if sol.horizontally_uniform else \
        f"horizontal non-uniformity {s['nonuniformity_max']:.3g}"
    at = ", ".join(f"{k.split('.')[1]} = {v:.4g}" for k, v in fitted.items())
    print(f"granconv solve: model {args.model} at the {record['parameter_source']} parameters"
          f"{' (' + at + ')' if at else ''} on {opts['nx']} x {opts['nz']} cells ({record['grid_source']})",
          file=sys.stderr)
    cv = sol.convergence
    print(f"granconv solve: {convergence_line(cv)}", file=sys.stderr)
    print(f"granconv solve: wrote {out}: {s['steps']} steps in {s['wall_s']:.1f} s, "
          f"mass drift {s['mass_drift_max']:.2g}, circulation max|psi| = {s['circulation']:.4g}, {uni}",
          file=sys.stderr)
    return 0


def main(argv=None) -> int:  # pragma: no cover - convenience
    p = argparse.ArgumentParser(prog="granconv solve")
    add_arguments(p)
    try:
        return run(p.parse_args(argv))
    except InputError as e:
        print(f"granconv: error: {e}", file=sys.stderr)
        return 2
