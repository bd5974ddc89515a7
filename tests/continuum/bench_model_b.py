"""Model B speed against model A (`make bench`), side by side in one run; writes docs/bench/model_b.json.

- cell-updates/s of model B at τ = 1e-3, 1, 1e3 against model A on the same grid and case
  (paper reference, Γ = 1.2, IMEX), runs interleaved A, B, B, B and repeated; the best of
  the repeats is kept for each (the machine is shared, the best is the least disturbed);
- the adaptive step model B takes at each τ, and the largest fixed step (a multiple of the
  advective one) at which one cycle still runs: it does not shrink with τ, because the
  relaxation is integrated exactly.
"""
from __future__ import annotations

import json
import math

import pytest

from tests.helpers.cli import EXAMPLES, ROOT

from granconv.artifacts import write_json_atomic
from granconv.case import load_case
from granconv.errors import SolverBlowUp

pytestmark = pytest.mark.bench

OUT = ROOT / "docs" / "bench" / "model_b.json"
TAUS = (1e-3, 1.0, 1e3)
N = 48
REPEATS = 3


def _run(case, model, tau=None, **kw):
    from continuum.api import solve_case
    ov = {"continuum.phase_bins": 8}
    if tau is not None:
        ov["model_b.tau"] = tau
    sol = solve_case(case, model, overrides=ov, nx=N, nz=N, cycles=kw.pop("cycles", 2), average_cycles=1, **kw)
    return sol.stats


def _step_costs(case, reps=300):
    import time

    import numpy as np

    from continuum.api import apply_overrides, build
    from continuum.fv.initial import initial_state
    out = {}
    U0 = None
    for key, model, tau in [("A", "A", None)] + [(f"B tau={t:g}", "B", t) for t in TAUS]:
        c = case if tau is None else apply_overrides(case, {"model_b.tau": tau})
        m, grid, scheme, stepper = build(c, model, nx=N, nz=N)
        if U0 is None:
            U0 = initial_state(m, grid, float(c["derived"]["mean_density"]), 0.01)
            U0[2] = U0[0] * 0.1  # a moving state, so every branch of the kernels runs
        dt = 0.5 * stepper.dt_allowed(scheme.scan(U0)[0])
        stepper.step(U0, 1.0, dt)
        best = np.inf
        for _ in range(reps):
            t0 = time.perf_counter()
            stepper.step(U0, 1.0, dt)
            best = min(best, time.perf_counter() - t0)
        out[key] = {"us": best * 1e6}
    for v in out.values():
        v["speed_ratio_to_A"] = out["A"]["us"] / v["us"]
    return out


def test_bench_model_b():
    case = load_case(EXAMPLES / "paper_reference.toml")
    _run(case, "A", cycles=1)  # compile
    _run(case, "B", 1.0, cycles=1)
    best: dict = {}
    for _ in range(REPEATS):
        for key, model, tau in [("A", "A", None)] + [(f"B tau={t:g}", "B", t) for t in TAUS]:
            s = _run(case, model, tau)
            b = best.get(key)
            if b is None or s["cell_updates_per_s"] > b["cell_updates_per_s"]:
                best[key] = {k: s[k] for k in ("cell_updates_per_s", "steps", "wall_s", "dt_min", "dt_mean",
                                               "visc_limited_steps")}
    # the same comparison per step, robust to a shared machine: best of many timed single steps on
    # the same state (model A's final state), model A vs model B at each τ
    step_cost = _step_costs(case)
    rA = best["A"]["cell_updates_per_s"]
    rows = {k: {**v, "ratio_to_A": v["cell_updates_per_s"] / rA} for k, v in best.items()}
    # largest fixed step that survives one cycle, as a multiple of the model's own adaptive dt_min
    step = {}
    for tau in TAUS:
        dt0 = rows[f"B tau={tau:g}"]["dt_min"]
        ok = None
        for f in (0.5, 1.0, 1.5, 2.0, 3.0):
            try:
                _run(case, "B", tau, cycles=1, dt_fixed=f * dt0, integrator="imex")
                ok = f * dt0
            except SolverBlowUp:
                break
        step[f"{tau:g}"] = {"adaptive_dt_min": dt0, "largest_stable_fixed_dt": ok,
                            "largest_over_adaptive": None if ok is None else ok / dt0}
    out = {"step_cost_best_of_300_us": step_cost, "grid": [N, N], "case": "paper_reference (Gamma 1.2, T = c0^2 = 10, R = 1/mu = 10)", "integrator": "imex",
           "repeats": REPEATS, "speed": rows, "step_vs_tau": step,
           "note": "cell_updates_per_s = steps*cells/wall (best of repeats, interleaved runs on a shared machine)"}
    write_json_atomic(OUT, out)
    print("\nmodel B vs model A, %dx%d, IMEX" % (N, N))
    for k, v in rows.items():
        print(f"  {k:12s} {v['cell_updates_per_s'] / 1e6:7.3f} M cell-updates/s  ratio {v['ratio_to_A']:.3f}  "
              f"dt_min {v['dt_min']:.3g}  steps {v['steps']}")
    for k, v in step_cost.items():
        print(f"  one IMEX step {k:12s} {v['us']:8.1f} us (best of 300)  A/B time ratio {v['speed_ratio_to_A']:.3f}")
    for k, v in step.items():
        print(f"  tau={k:6s} adaptive dt {v['adaptive_dt_min']:.3g}  largest stable fixed dt {v['largest_stable_fixed_dt']}")
    print(json.dumps(out["step_vs_tau"]))
    for t in TAUS:
        assert rows[f"B tau={t:g}"]["ratio_to_A"] >= 0.8, rows
        assert step_cost[f"B tau={t:g}"]["speed_ratio_to_A"] >= 0.8, step_cost
    # the adaptive step follows the flow speed (small τ: vz follows V, a faster flow); the largest
    # stable fixed step is what would shrink if the relaxation limited it — it does not
    big = [v["largest_stable_fixed_dt"] for v in step.values()]
    assert all(b is not None for b in big), step
    assert min(big) >= 0.7 * max(big), step
    assert step["0.001"]["largest_stable_fixed_dt"] > 10 * 1e-3
    assert math.isfinite(rA)
