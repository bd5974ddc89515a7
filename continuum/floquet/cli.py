"""`granconv stability A [CASE.toml] ...`: sigma_eff(q) of model A's bouncing state, max, q_m, Gamma_c.

Arguments only; the stage is `continuum.floquet.stage.StabilityStage`. Writes
CASE_DIR/stability_A.h5 (layout in docs/model_a_stability.md) when --out is given.
"""
from __future__ import annotations

import math

from granconv.errors import InputError


def add_arguments(p) -> None:
    from granconv.case import SCHEMA
    from granconv.schema import MAX_CELLS, flag

    c = SCHEMA["continuum"]
    p.add_argument("model", help="continuum model (only A has a stability analysis)")
    p.add_argument("case", nargs="?", default=None, help="case TOML (continuum T, R, chi, b, box, drive.gamma)")
    p.add_argument("--T", type=flag("--T", like=c["T"]), default=None, help="temperature T (default: case or 10)")
    p.add_argument("--R", type=flag("--R", like=c["R"]), default=None, help="Reynolds number R (default: case or 10)")
    p.add_argument("--chi", type=flag("--chi", like=c["chi"]), default=None, help="bulk-viscosity factor chi (default: case or 0)")
    p.add_argument("--b", type=flag("--b", like=c["b"]), default=None, help="excluded volume b of P = T rho/(1 - b rho) (default: case or 0)")
    p.add_argument("--mean-density", type=flag("--mean-density", like=c["mean_density"]), default=None, help="mean solid fraction (matters only when b > 0)")
    p.add_argument("--height", type=flag("--height", float, 0.0, 1e6, lo_open=True), default=None, help="lid height H, paper units (default: case or 10)")
    p.add_argument("--width", type=flag("--width", float, 0.0, 1e6, lo_open=True), default=None, help="box width W, paper units (marks q = 2 pi/W; with --side-walls q = n pi/W)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--gamma", type=flag("--gamma", like=SCHEMA["drive"]["gamma"]), default=None, help="one Gamma (default: case drive.gamma or 1.2)")
    g.add_argument("--gamma-scan", default=None, metavar="LO:HI:N", help="N Gamma values from LO to HI")
    p.add_argument("--nz", type=flag("--nz", int, 2, MAX_CELLS), default=300, help="cells in z (default 300; converged to ~1e-3 in sigma at T = R = 10)")
    p.add_argument("--qmin", type=flag("--qmin", float, 0.0, 1e3, lo_open=True), default=0.05, help="smallest q of the scan (default 0.05)")
    p.add_argument("--qmax", type=flag("--qmax", float, 0.0, 1e3, lo_open=True), default=2.0, help="largest q of the scan (default 2)")
    p.add_argument("--nq", type=flag("--nq", int, 1, 1024), default=16, help="q values in the scan (default 16)")
    p.add_argument("--side-walls", action="store_true", help="only the modes q = n pi/W of a box with side walls")
    p.add_argument("--no-adaptive", action="store_true",
                   help="no adaptive q refinement (only the scan values, the best one refined by Brent)")
    p.add_argument("--q-tol", type=flag("--q-tol", float, 0.0, 1.0, lo_open=True), default=2e-3,
                   help="adaptive refinement: smallest q interval split (default 2e-3; narrower tongues may be missed)")
    p.add_argument("--find-gamma-c", action="store_true", help="find Gamma_c (max_q sigma_eff = 0) by brentq in the Gamma range")
    p.add_argument("--gamma-range", default="1.0:1.6", metavar="LO:HI", help="bracket for --find-gamma-c without --gamma-scan")
    p.add_argument("--out", default=None, metavar="CASE_DIR", help="write CASE_DIR/stability_A.h5")


def _range(text: str, name: str, n_parts: int):
    parts = text.split(":")
    if len(parts) != n_parts:
        raise InputError(f"stability: --{name} = {text!r} is invalid; allowed: {'LO:HI:N' if n_parts == 3 else 'LO:HI'}")
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        raise InputError(f"stability: --{name} = {text!r} is invalid; allowed: numbers LO:HI{':N' if n_parts == 3 else ''}") from None
    if not all(math.isfinite(v) for v in vals) or vals[1] < vals[0] or min(vals[:2]) < 0:
        raise InputError(f"stability: --{name} = {text!r} is invalid; allowed: 0 <= LO <= HI")
    if n_parts == 3 and (vals[2] < 1 or not vals[2].is_integer()):
        raise InputError(f"stability: --{name} = {text!r} is invalid; allowed: N an integer >= 1")
    return vals


def stage_from_args(args):
    from continuum.floquet.stage import StabilityStage

    return StabilityStage(
        args.case, args.out, model=args.model, T=args.T, R=args.R, chi=args.chi, b=args.b,
        mean_density=args.mean_density, height=args.height, width=args.width, gamma=args.gamma,
        gamma_scan=_range(args.gamma_scan, "gamma-scan", 3) if args.gamma_scan else None, nz=args.nz,
        qmin=args.qmin, qmax=args.qmax, nq=args.nq, side_walls=args.side_walls, adaptive=not args.no_adaptive,
        q_tol=args.q_tol, find_gamma_c=args.find_gamma_c, gamma_range=_range(args.gamma_range, "gamma-range", 2))


def main(args) -> int:
    stage_from_args(args).run()
    return 0
