"""`granconv fit {A,B} FIELDS.h5 [MORE.h5 ...] --case CASE.toml --out FIT.json [--method equation|forward|both|constitutive|all]`.

Fits model A's T, R (χ, b on request) or model B's c0², μ, τ (ρc, β on request) to
coarse-grained (or any shared-layout) fields: method 1 equation-based (compare.fit.equation),
method 2 forward through the solver (compare.fit.forward), started from method 1; method 3
constitutive (compare.fit.constitutive): each coefficient from its own relation in the measured
total stress (needs fields with contacts; several fields files = seeds of one case). Writes
one JSON with both methods' values, uncertainties, misfit, wall time and convergence flag;
`best` is the forward result when it ran and converged, else the constitutive one when it ran
and converged, else the equation result. A fit
that does not converge keeps its best estimate, says so on stderr and in the JSON
(`converged: false`), and the report flags it. The output is skipped when up to date and set
aside (never overwritten) when made from other inputs.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from granconv import code_version
from granconv.artifacts import config_hash, set_aside, write_json_atomic
from granconv.case import case_config, load_case
from granconv.errors import InputError
from granconv.schema import MAX_CELLS, flag
from granconv.fields import read_fields

from continuum.models import model_names

from compare.comparison.same_case import check_same_case
from compare.fit.common import case_value, default_free, parameters, parse_free
from compare.fit.equation import N_BOOT, fit_equation


def add_arguments(p) -> None:
    p.add_argument("model", choices=model_names(), help="continuum model whose coefficients are fitted")
    p.add_argument("fields", nargs="+", help="coarse-grained fields.h5 (phase-resolved); several (seeds of one case) "
                   "for --method constitutive")
    p.add_argument("--case", required=True, help="the case file the fields belong to")
    p.add_argument("--out", required=True, help="output JSON (fit_A.json / fit_B.json)")
    p.add_argument("--method", choices=["equation", "forward", "both", "constitutive", "all"], default="both",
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


def _positive(name, v, lo=1):
    if v is not None and v < lo:
        raise InputError(f"--{name} = {v} is invalid; allowed: an integer >= {lo}")


ALGO_VERSION = 2  # bump when a fit method changes, so older fit files count as stale


def fit_input_hash(fields_attrs: dict, case: dict, args, more_attrs=()) -> str:
    opts = {k: getattr(args, k) for k in ("model", "method", "free", "nx", "nz", "cycles", "average_cycles",
                                          "max_solves", "boot")}
    more = [str(a.get("input_hash", "")) for a in more_attrs]
    return config_hash("fit", ALGO_VERSION, opts, str(fields_attrs.get("input_hash", "")), case_config(case),
                       *([more] if more else []))


def stored_json_hash(path: Path) -> str | None:
    try:
        return json.loads(path.read_text()).get("input_hash")
    except (OSError, ValueError, AttributeError):
        return None


def forward_settings(case: dict, model: str, args) -> dict:
    """Solver grid and cycles for the forward fit: the options, else the case's own solver settings.

    The solver's convergence criterion (docs/continuum.md: one cell per Stokes layer sqrt(2/R))
    is the floor, enforced by the solver itself (InputError naming the smallest nx/nz). The
    default is the case grid — the grid of solution_X.h5 and, by default, of fields.h5 — not that
    floor: the twin benchmark (docs/compare.md) shows a forward fit on a grid twice coarser
    than the data's converged solution is off by ~5 % in T and ~8 % in c0².
    """
    c = case["continuum"]
    return {"nx": args.nx or c["nx"], "nz": args.nz or c["nz"], "cycles": args.cycles or c["cycles"],
            "average_cycles": args.average_cycles or min(c["average_cycles"], args.cycles or c["cycles"])}


def run_fit(model: str, fields_path, case_path, out, *, args) -> dict:
    paths = list(fields_path) if isinstance(fields_path, (list, tuple)) else [fields_path]
    if len(paths) > 1 and args.method != "constitutive":
        raise InputError(f"{len(paths)} fields files given with --method {args.method}; allowed: several fields files "
                         "only with --method constitutive (one file otherwise)")
    fields_path = paths[0]
    case = load_case(case_path)
    free = parse_free(model, args.free)
    for name in ("nx", "nz", "cycles", "average_cycles", "max_solves"):
        _positive(name.replace("_", "-"), getattr(args, name), 2 if name in ("nx", "nz") else 1)
    _positive("boot", args.boot, 0)
    fs = read_fields(fields_path, "fields")
    notes = check_same_case(case, fs.attrs, fields_path, "fields")
    more = [read_fields(p, "fields") for p in paths[1:]]
    for p, f in zip(paths[1:], more):
        notes += check_same_case(case, f.attrs, p, "fields")
    out = Path(out)
    h = fit_input_hash(fs.attrs, case, args, [f.attrs for f in more])
    if out.exists() and not args.force and stored_json_hash(out) == h:
        print(f"granconv fit: {out} is up to date (skipped)")
        return json.loads(out.read_text())
    methods = {}
    if args.method == "constitutive":
        eq = None
    else:
        eq = fit_equation(fs, case, model, free, n_boot=args.boot)
    if args.method in ("equation", "both", "all"):
        methods["equation"] = eq.to_dict()
    if args.method in ("constitutive", "all"):
        from compare.fit.constitutive import fit_constitutive
        maps = out.with_name(out.stem + "_constitutive.h5")
        methods["constitutive"] = fit_constitutive([fs] + more, case, model, free, n_boot=args.boot,
                                                   maps_path=maps, maps_hash=h).to_dict()
    if args.method in ("forward", "both", "all"):
        from compare.fit.forward import default_forward, fit_forward
        st = forward_settings(case, model, args)
        bar = _bar(args.max_solves)
        prior = {n: case_value(case, model, n) for n in free}
        start = eq.values if eq.converged else prior
        try:
            fw = fit_forward(fs, case, model, free, start, fallback=prior,
                             forward=default_forward(model, **st), max_nfev=args.max_solves, n_boot=args.boot,
                             grid_note=json.dumps(st), progress=bar.step if bar else None)
            methods["forward"] = fw.to_dict()
        except InputError as e:
            if args.method == "forward":
                raise
            # --method both: keep the equation-based result, record why the forward fit did not run
            methods["forward"] = {"method": "forward", "model": model, "params": {}, "converged": False,
                                  "message": f"not run: {e}", "misfit": None, "wall_time_s": None,
                                  "cpu_time_s": None, "extra": {"grid": json.dumps(st)}}
        finally:
            if bar:
                bar.close()
    order = [m for m in ("forward", "constitutive", "equation") if m in methods]
    best_name = next((m for m in order if methods[m]["converged"] and methods[m]["params"]), order[0])
    best = methods[best_name]
    if not best["params"] and eq is not None:
        best_name, best = "equation", eq.to_dict()
    result = {
        "stage": "fit", "model": model, "input_hash": h, "code_version": code_version(),
        "case_name": case["name"], "case_hash": config_hash(case_config(case)),
        "fields": str(fields_path), "fields_input_hash": str(fs.attrs.get("input_hash", "")),
        "more_fields": [str(p) for p in paths[1:]],
        "case_setting_differences": notes, "free": list(free), "methods": methods,
        "best_method": best_name, "best": best["params"], "converged": bool(best["converged"]),
        "message": best["message"],
        "all_converged": all(m["converged"] for m in methods.values()),
        "not_converged": [k for k, m in methods.items() if not m["converged"]],
    }
    if out.exists():
        set_aside(out)
    write_json_atomic(out, result)
    summary = ", ".join(f"{n} = {v['value']:.4g} ± {(v['stderr'] or 0):.2g}" for n, v in best["params"].items())
    print(f"granconv fit {model}: {summary} ({best_name}; misfit {best['misfit']:.3g}) → {out}")
    for k in result["not_converged"]:
        print(f"granconv: warning: {k} fit of model {model} did not converge: {methods[k]['message']}; "
              f"best estimate kept in {out}", file=sys.stderr)
    return result


class _bar:
    def __new__(cls, total):
        try:
            from tqdm import tqdm
        except ImportError:
            return None
        self = super().__new__(cls)
        self.t = tqdm(total=total, desc="forward fit (solves)", unit="solve", disable=None, leave=False)
        return self

    def step(self, n, params, cost):
        self.t.update(1)
        self.t.set_postfix({k: f"{v:.4g}" for k, v in params.items()} | {"cost": f"{cost:.3g}"})

    def close(self):
        self.t.close()


def run(args) -> int:
    run_fit(args.model, args.fields, args.case, args.out, args=args)
    return 0
