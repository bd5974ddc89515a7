"""The fit tests' twin experiments run with each candidate default stepper, side by side.

    PYTHONPATH=. python studies/integrator_defaults/twins.py auto-rk3 auto-rk2 explicit@0.2 [--only 'B 10x10'] [--out FILE.json]

For each stepper the twins of tests/compare/test_fit.py and test_fit_constitutive.py are made and fitted
back with that stepper (data and forward model alike, as a default switch would do): the 10 x 10 model-A
and model-B twins (equation + forward fit), the 20 x 20 twins (A noise-free, A with 2 % noise, B) and
the constitutive twins. Printed and written: the fitted values' relative errors, the twin solve's steps,
IMEX steps and CPU time, and any blow-up; the tests' tolerances are quoted, not changed.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from granconv.case import with_overrides  # noqa: E402
from granconv.errors import SolverBlowUp  # noqa: E402


def _with(case, integrator):
    """The case with the stepper `integrator` ("name" or "name@cfl")."""
    name, _, cfl = integrator.partition("@")
    return with_overrides(case, {"continuum.integrator": name, **({"continuum.cfl": float(cfl)} if cfl else {})})


def _errors(values, truth):
    return {n: values[n] / t - 1 for n, t in truth.items()}


def _solve(case, model):
    from continuum.api import build, solve_case
    c0 = time.process_time()
    sol = solve_case(case, model)
    st = build(case, model)[3]
    return sol, {"steps": sol.stats["steps"], "cpu_s": time.process_time() - c0, "stepper": st.name,
                 "visc_limited_steps": sol.stats["visc_limited_steps"], "imex_steps": sol.stats["imex_steps"],
                                                   "max_cfl": sol.stats.get("max_cfl")}


def twin_10(model, integrator, tmp):
    """test_twin_model_{a,b}_real_solver: equation fit (tol 5 % A, 6 % B), forward fit (tol 1 %)."""
    from compare.fit.equation import fit_equation
    from compare.fit.forward import default_forward, fit_forward
    from granconv.fields import read_fields
    from tests.helpers.synthetic_fields import twin_case
    case = _with(twin_case(), integrator)
    sol, cost = _solve(case, model)
    sol.write(tmp / f"t10{model}.h5", f"twin-{model}", case)
    fs = read_fields(tmp / f"t10{model}.h5")
    if model == "A":
        prior, truth = twin_case(continuum={"T": 7.0, "R": 1.6}), {"T": 10.0, "R": 1.0}
    else:
        prior, truth = twin_case(model_b={"c0_sq": 7.0, "mu": 1.5, "tau": 2.0}), {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0}
    prior = _with(prior, integrator)
    eq = fit_equation(fs, prior, model, tuple(truth), n_boot=50)
    c0 = time.process_time()
    fw = fit_forward(fs, prior, model, tuple(truth), eq.values, forward=default_forward(model), n_boot=50)
    return {"twin_solve": cost, "equation": _errors(eq.values, truth), "forward": _errors(fw.values, truth),
            "forward_converged": fw.converged, "forward_cpu_s": time.process_time() - c0,
            "solver_calls": fw.extra.get("solver_calls"), "tolerance": {"equation": 0.05 if model == "A" else 0.06,
                                                                        "forward": 0.01}}


def twin_20(model, truth, noise, integrator, tmp):
    """test_twin_20x20: forward fit within 1 % (and within 4 sigma with noise)."""
    from compare.fit.equation import fit_equation
    from compare.fit.forward import default_forward, fit_forward
    from compare.fit.twin import bench_case, twin_file
    case = _with(bench_case(model, 20, truth), integrator)
    c0 = time.process_time()
    fs = twin_file(tmp / f"t20{model}{noise}.h5", case, model, noise)
    cost = {"cpu_s": time.process_time() - c0}
    start = {k: v * (0.7 if i % 2 == 0 else 1.5) for i, (k, v) in enumerate(truth.items())}
    prior = _with(bench_case(model, 20, start), integrator)
    eq = fit_equation(fs, prior, model, tuple(truth))
    fw = fit_forward(fs, prior, model, tuple(truth), eq.values if eq.converged else start,
                     forward=default_forward(model), fallback=start)
    sig = {n: (fw.values[n] - t) / max(fw.stderr[n], fw.stderr_bootstrap[n]) for n, t in truth.items()} if noise else {}
    return {"twin_solve": cost, "equation": _errors(eq.values, truth), "forward": _errors(fw.values, truth),
            "forward_converged": fw.converged, "forward_sigmas": sig, "tolerance": {"forward": 0.01, "sigmas": 4}}


def twin_constitutive(model, truth, integrator, tmp):
    """test_constitutive_twin_of_the_real_solver_within_1_percent."""
    from compare.fit.constitutive import fit_constitutive
    from compare.fit.twin import constitutive_twin_file
    from tests.helpers.synthetic_fields import twin_case
    sec = {"continuum": {k: v for k, v in truth.items() if k in ("T", "R", "b", "chi")},
           "model_b": {k: v for k, v in truth.items() if k in ("c0_sq", "mu", "tau")}}
    case = _with(twin_case(**sec), integrator)
    fs = constitutive_twin_file(tmp / f"tc{model}.h5", case, model)
    prior = _with(twin_case(continuum={"T": 7.0, "R": 1.6, "b": 0.2, "chi": 0.0},
                            model_b={"c0_sq": 7.0, "mu": 1.5, "tau": 2.0}), integrator)
    r = fit_constitutive([fs], prior, model, tuple(truth), n_boot=0)
    return {"constitutive": _errors(r.values, truth), "converged": r.converged,
            "fve_min": min(rel["fve"] for rel in r.extra["relations"].values()), "tolerance": {"constitutive": 0.01}}


TWINS = [
    ("A 10x10", lambda i, d: twin_10("A", i, d)),
    ("B 10x10", lambda i, d: twin_10("B", i, d)),
    ("A 20x20", lambda i, d: twin_20("A", {"T": 10.0, "R": 1.0}, 0.0, i, d)),
    ("A 20x20 noise 2%", lambda i, d: twin_20("A", {"T": 10.0, "R": 1.0}, 0.02, i, d)),
    ("B 20x20", lambda i, d: twin_20("B", {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0}, 0.0, i, d)),
    ("A constitutive", lambda i, d: twin_constitutive("A", {"T": 10.0, "R": 1.0, "b": 0.5, "chi": 0.5}, i, d)),
    ("B constitutive", lambda i, d: twin_constitutive("B", {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0}, i, d)),
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("integrators", nargs="+")
    ap.add_argument("--only", default=None, help="comma-separated twin names (default: all)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    rows = []
    for name, run in TWINS:
        if a.only and name not in a.only.split(","):
            continue
        for integ in a.integrators:  # interleaved: each twin with every stepper before the next twin
            with tempfile.TemporaryDirectory() as d:
                c0 = time.process_time()
                try:
                    row = run(integ, Path(d))
                except SolverBlowUp as e:
                    row = {"failure": str(e)[:200]}
                row.update({"twin": name, "integrator": integ, "cpu_s": time.process_time() - c0,
                            "load": " ".join(f"{x:.2f}" for x in os.getloadavg())})
            print(json.dumps(row), flush=True)
            rows.append(row)
    if a.out:
        Path(a.out).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
