"""`granconv stability A [CASE.toml] ...`: sigma_eff(q) of model A's bouncing state, max, q_m, Gamma_c.

Writes CASE_DIR/stability_A.h5 (layout in docs/model_a_stability.md) when --out is given.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from granconv.errors import InputError

from continuum.models import declaration

STABILITY_VERSION = "stability-A/1 (staggered FV + RK4 tangent linear, ARPACK)"


def add_arguments(p) -> None:
    p.add_argument("model", help="continuum model (only A has a stability analysis)")
    p.add_argument("case", nargs="?", default=None, help="case TOML (continuum T, R, chi, b, box, drive.gamma)")
    p.add_argument("--T", type=float, default=None, help="temperature T (default: case or 10)")
    p.add_argument("--R", type=float, default=None, help="Reynolds number R (default: case or 10)")
    p.add_argument("--chi", type=float, default=None, help="bulk-viscosity factor chi (default: case or 0)")
    p.add_argument("--b", type=float, default=None, help="excluded volume b of P = T rho/(1 - b rho) (default: case or 0)")
    p.add_argument("--mean-density", type=float, default=None, help="mean solid fraction (matters only when b > 0)")
    p.add_argument("--height", type=float, default=None, help="lid height H, paper units (default: case or 10)")
    p.add_argument("--width", type=float, default=None, help="box width W, paper units (marks q = 2 pi/W; with --side-walls q = n pi/W)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--gamma", type=float, default=None, help="one Gamma (default: case drive.gamma or 1.2)")
    g.add_argument("--gamma-scan", default=None, metavar="LO:HI:N", help="N Gamma values from LO to HI")
    p.add_argument("--nz", type=int, default=300, help="cells in z (default 300; converged to ~1e-3 in sigma at T = R = 10)")
    p.add_argument("--qmin", type=float, default=0.05, help="smallest q of the scan (default 0.05)")
    p.add_argument("--qmax", type=float, default=2.0, help="largest q of the scan (default 2)")
    p.add_argument("--nq", type=int, default=16, help="q values in the scan (default 16)")
    p.add_argument("--side-walls", action="store_true", help="only the modes q = n pi/W of a box with side walls")
    p.add_argument("--no-adaptive", action="store_true",
                   help="no adaptive q refinement (only the scan values, the best one refined by Brent)")
    p.add_argument("--q-tol", type=float, default=2e-3,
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


def params_from(args) -> dict:
    """Model parameters: defaults (paper reference), then the case, then the flags."""
    model_a = declaration("A")
    p = {**{n: f.default for n, f in model_a.PARAMETERS.items()},
         "mean_density": 0.5, "H": 10.0, "W": 10.0, "gamma": 1.2}
    case = None
    if args.case:
        from granconv.case import load_case, parameter_values

        case = load_case(args.case)
        d = case["derived"]
        p.update(parameter_values(model_a, case), mean_density=d["mean_density"],
                 H=d["continuum_height"], W=d["continuum_width"], gamma=case["drive"]["gamma"])
    for k, a in (("T", "T"), ("R", "R"), ("chi", "chi"), ("b", "b"), ("mean_density", "mean_density"),
                 ("H", "height"), ("W", "width"), ("gamma", "gamma")):
        v = getattr(args, a)
        if v is not None:
            p[k] = float(v)
    if not (p["W"] > 0 and math.isfinite(p["W"])):
        raise InputError(f"stability: width = {p['W']!r} is invalid; allowed: width > 0")
    return p, case


def run(args) -> int:
    from granconv.artifacts import atomic_h5, config_hash, set_aside, up_to_date, canonical_json
    from continuum.floquet.base_state import Column, check_grid
    from continuum.floquet.monodromy import scan_gamma, find_gamma_c

    if args.model.upper() != "A":
        raise InputError(f"stability: model = {args.model!r} is invalid; allowed: 'A' (model B has no bouncing-state analysis)")
    p, case = params_from(args)
    gammas = [p["gamma"]]
    if args.gamma_scan:
        lo, hi, n = _range(args.gamma_scan, "gamma-scan", 3)
        gammas = list(np.linspace(lo, hi, int(n)))
    if not (0 < args.q_tol < 1):
        raise InputError(f"stability: --q-tol = {args.q_tol!r} is invalid; allowed: 0 < q-tol < 1")
    adaptive = not (args.no_adaptive or args.side_walls)
    if args.nq < 1 or not (0 <= args.qmin <= args.qmax) or not math.isfinite(args.qmax):
        raise InputError(f"stability: q range qmin = {args.qmin}, qmax = {args.qmax}, nq = {args.nq} is invalid; "
                         "allowed: 0 <= qmin <= qmax, nq >= 1")
    model = Column.of("A", gamma=max(gammas), H=p["H"], mean_density=p["mean_density"],
                      **{n: p[n] for n in declaration("A").PARAMETERS})
    for g in gammas:
        model.with_(gamma=float(g)).check()
    check_grid(model, args.nz)
    if args.side_walls:
        n_max = max(1, int(args.qmax * p["W"] / math.pi))
        qs = np.arange(1, n_max + 1) * math.pi / p["W"]
        qs = qs[qs >= args.qmin] if np.any(qs >= args.qmin) else qs[:1]
    else:
        qs = np.linspace(args.qmin, args.qmax, args.nq)
    spec = {"version": STABILITY_VERSION, "params": p, "gammas": [float(g) for g in gammas], "nz": args.nz,
            "q": [float(q) for q in qs], "side_walls": bool(args.side_walls), "find_gamma_c": bool(args.find_gamma_c),
            "gamma_range": args.gamma_range, "adaptive": adaptive, "q_tol": args.q_tol}
    ihash = config_hash(spec)
    out = None
    if args.out:
        out = Path(args.out) / "stability_A.h5"
        if up_to_date(out, ihash):
            print(f"granconv stability: {out} is up to date (same inputs); skipped")
            return 0

    t0 = time.perf_counter()
    scans = []
    print(f"model A: T = {p['T']:g}, R = {p['R']:g}, chi = {p['chi']:g}, b = {p['b']:g}, H = {p['H']:g}, "
          f"W = {p['W']:g}, nz = {args.nz}{', side-wall modes q = n pi/W' if args.side_walls else ''}")
    for g in gammas:
        s = scan_gamma(model, g, args.nz, qs=qs, refine=not args.side_walls, adaptive=adaptive, q_tol=args.q_tol)
        scans.append(s)
        print(f"\nGamma = {g:.4f}  (base state: {s.base_info['nsteps_per_period']} steps/period, "
              f"periodic to {s.base_info['periodicity_residual']:.1e}; {s.seconds:.1f} s)")
        print("      q     sigma_eff")
        for q, sg in zip(s.q, s.sigma):
            print(f"  {q:7.4f}  {sg:+.6f}")
        if s.refined is not None:
            a = s.refined
            inner = "none" if a.interior_max is None else f"{a.interior_max:+.6f} at q = {a.q_interior:.4f}"
            print(f"  adaptive refinement: {len(a.samples)} q values (q_tol {args.q_tol:g}); interior maximum {inner}")
        print(f"  max sigma_eff = {s.sigma_max:+.6f} at q_m = {s.q_max:.4f}")
    gc = qm = None
    evals = []
    if args.find_gamma_c:
        if len(gammas) > 1:
            sm = np.array([s.sigma_max for s in scans])
            idx = np.nonzero(np.sign(sm[:-1]) != np.sign(sm[1:]))[0]
            lo, hi = (gammas[idx[0]], gammas[idx[0] + 1]) if idx.size else (gammas[0], gammas[-1])
        else:
            lo, hi = _range(args.gamma_range, "gamma-range", 2)
        gc, qm, evals = find_gamma_c(model, args.nz, lo, hi, qs=qs, refine=not args.side_walls, adaptive=adaptive,
                                     q_tol=args.q_tol, scan0=scans[-1].refined)
        if gc is None:
            print(f"\nGamma_c: max_q sigma_eff does not change sign on [{lo:g}, {hi:g}] "
                  f"(values {', '.join(f'{e[1]:+.4f}' for e in evals)}): no Gamma_c there")
        else:
            print(f"\nGamma_c = {gc:.4f}, q_m = {qm:.4f}")
    print(f"\n(total {time.perf_counter() - t0:.1f} s)")
    if out is not None:
        set_aside(out)
        from continuum.floquet.base_state import base_state
        extra = {"model": "A", "solver": STABILITY_VERSION, "params_json": canonical_json(p),
                 "T": p["T"], "R": p["R"], "chi": p["chi"], "b": p["b"], "height": p["H"], "width": p["W"],
                 "mean_density": p["mean_density"], "nz": args.nz, "side_walls": int(args.side_walls),
                 "sigma_definition": "sigma_eff = ln|mu_max| / (2 pi), mu = Floquet multiplier over one period 2 pi",
                 "units": "paper: length g/omega^2, time 1/omega"}
        cfg = None if case is None else {k: v for k, v in case.items() if k != "derived"}
        with atomic_h5(out, input_hash=ihash, case=cfg, stage="stability", extra_attrs=extra) as f:
            f.create_dataset("gamma", data=np.array(gammas, float))
            f.create_dataset("q", data=np.asarray(qs, float))
            f.create_dataset("sigma_eff", data=np.array([s.sigma for s in scans]))
            f.create_dataset("sigma_max", data=np.array([s.sigma_max for s in scans]))
            f.create_dataset("q_max", data=np.array([s.q_max for s in scans]))
            f.create_dataset("mu_abs", data=np.array([[abs(m[0]) for m in s.multipliers] for s in scans]))
            f.create_dataset("gamma_c", data=np.nan if gc is None else gc)
            f.create_dataset("q_m", data=np.nan if qm is None else qm)
            if evals:
                f.create_dataset("gamma_c_search", data=np.array(evals, float))
                f["gamma_c_search"].attrs["columns"] = "gamma, sigma_max, q_max"
            for i, sc in enumerate(scans):
                if sc.refined is not None:
                    a = f.create_group(f"refined/{i}")
                    a.attrs["gamma"] = sc.gamma
                    for name in ("q", "sigma", "branch", "phase"):
                        a.create_dataset(name, data=sc.refined.column(name))
                    a.attrs["interior_max"] = np.nan if sc.refined.interior_max is None else sc.refined.interior_max
                    a.attrs["q_interior"] = np.nan if sc.refined.q_interior is None else sc.refined.q_interior
            conv = f.create_group("convergence")
            for k in ("nsteps_per_period", "dt", "periodicity_residual", "max_cfl", "newton_iterations"):
                conv.create_dataset(k, data=np.array([s.base_info[k] for s in scans]))
            conv.attrs["nz"] = args.nz
            conv.attrs["dz"] = p["H"] / args.nz
            # base state at the first Gamma (space-time plot)
            bs = base_state(model.with_(gamma=float(gammas[0])), args.nz)
            t, rho, w = bs.sample(64)
            b = f.create_group("base")
            b.attrs["gamma"] = float(gammas[0])
            b.create_dataset("t", data=t)
            b.create_dataset("z", data=bs.grid.zc)
            b.create_dataset("zf", data=bs.grid.zf)
            b.create_dataset("rho0", data=rho)
            b.create_dataset("w0", data=w)
        print(f"wrote {out}")
    return 0
