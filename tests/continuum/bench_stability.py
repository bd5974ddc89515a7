"""Speed of the Floquet analysis (make bench), side by side in one run; writes docs/bench/stability.json.

  * the base state at the bracket ends: plain periods (new) vs Newton-GMRES from 1e-5 (old), same orbit;
  * one period of the tangent-linear system: numba kernel vs straightforward numpy;
  * one sigma_eff(q): ARPACK k = 3, ncv = 12 (old) vs k = 2, ncv = 6 warm-started (new, `sample_q`);
  * max_q sigma_eff at Gamma = 1.2: the fixed 8-value grid + Brent (old) vs the adaptive scan (new),
    with what each finds (the old grid misses the resonance tongue at sqrt(T) q = 1);
  * a threshold search to 3 digits (brentq, xtol 2e-4) for the Gamma where max_q sigma_eff crosses
    LEVEL: the model has no zero crossing at T = R = 10 (docs/model_a_stability.md), so a level
    crossing stands in for Gamma_c; same code path (`find_gamma_c(level=...)`), old vs new.
CPU times (process_time) beside wall times: the machine is shared. Run: pytest -m bench -s tests/bench_stability.py
"""
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from continuum.floquet.base_state import Column, base_state
from continuum.floquet.monodromy import find_gamma_c, floquet, sample_q, scan_gamma
from continuum.floquet.tangent import lin_period_numpy, nvec, period_map, unpack

ROOT = Path(__file__).resolve().parents[2]
REF = Column.of("A", T=10.0, R=10.0, H=10.0)
NZ = 300          # production grid (converged to ~1e-3 in sigma)
QMIN, QMAX = 0.1, 1.5
LEVEL = -0.0335   # crossed between Gamma = 1.05 and 1.3 by both methods' max_q sigma_eff
BRACKET = (1.05, 1.3)  # nz = 300 meets the resolution criterion up to Gamma = 1.3


def _best(f, n=3):
    ts = []
    for _ in range(n):
        t0 = time.process_time()
        f()
        ts.append(time.process_time() - t0)
    return min(ts)


def _timed(f):
    t0, c0 = time.perf_counter(), time.process_time()
    out = f()
    return out, time.perf_counter() - t0, time.process_time() - c0


def _matvec(bs):
    n = bs.grid.nz
    v = np.random.default_rng(0).standard_normal(nvec(n))
    period_map(bs, 0.4, v)  # compile / load the cache
    t_numba = _best(lambda: period_map(bs, 0.4, v))
    st = bs.stages[: bs.nsteps // 10]  # numpy over a tenth of the period, scaled
    R, W, U = unpack(v, n)
    t_np = _best(lambda: lin_period_numpy(st, n, 0.4, bs.grid.dz, REF.eos, REF.eos_params, REF.nu, REF.chi, bs.dt,
                                          R.copy(), W.copy(), U.copy()), 2) * bs.nsteps / st.shape[0]
    return {"matvec_numba_cpu_s": t_numba, "matvec_numpy_cpu_s": t_np, "ratio_numba_over_numpy": t_np / t_numba}


def _one_q(bs):
    out = {}
    prev = sample_q(bs, 0.30)
    for label, fn in (("old_k3_ncv12", lambda: floquet(bs, 0.31, k=3, ncv=12, v0=prev.vector)),
                      ("new_k2_ncv6", lambda: sample_q(bs, 0.31, v0=prev.vector))):
        r, wall, cpu = _timed(fn)
        out[label] = {"cpu_s": cpu, "matvecs": r.matvecs, "sigma": r.sigma}
    out["ratio_cpu_old_over_new"] = out["old_k3_ncv12"]["cpu_s"] / out["new_k2_ncv6"]["cpu_s"]
    return out


def _max_at_gamma():
    old, w_old, c_old = _timed(lambda: scan_gamma(REF, 1.2, NZ, qmin=QMIN, qmax=QMAX, nq=8, adaptive=False))
    new, w_new, c_new = _timed(lambda: scan_gamma(REF, 1.2, NZ, qmin=QMIN, qmax=QMAX, nq=8))
    a = new.refined
    return {"old_fixed_grid": {"sigma_max": old.sigma_max, "q_max": old.q_max, "cpu_s": c_old, "wall_s": w_old,
                               "matvecs": old.matvecs},
            "new_adaptive": {"sigma_max": new.sigma_max, "q_max": new.q_max, "cpu_s": c_new, "wall_s": w_new,
                             "matvecs": new.matvecs, "samples": len(a.samples),
                             "interior_max": a.interior_max, "q_interior": a.q_interior},
            "sigma_max_new_minus_old": new.sigma_max - old.sigma_max}


def _threshold_search():
    out = {}
    for label, adaptive in (("old_fixed_grid", False), ("new_adaptive_tracking", True)):
        (g, qm, evals), wall, cpu = _timed(lambda: find_gamma_c(REF, NZ, *BRACKET, qmin=QMIN, qmax=QMAX, nq=8,
                                                                  adaptive=adaptive, level=LEVEL))
        out[label] = {"gamma_star": g, "q_m": qm, "cpu_s": cpu, "wall_s": wall, "gamma_evaluations": len(evals),
                      "evals": evals}
    out["ratio_cpu_old_over_new"] = out["old_fixed_grid"]["cpu_s"] / out["new_adaptive_tracking"]["cpu_s"]
    out["goal_s"] = 30.0
    return out


def _base_state_paths(gammas=BRACKET):
    """Base state at the bracket ends: plain periods while they contract (new) vs Newton-GMRES from 1e-5 (old)."""
    import continuum.floquet.base_state as B

    out = {}
    for g in gammas:
        row = {}
        for label, rate in (("new_plain_periods", B.PLAIN_RATE), ("old_newton_from_1e-5", 0.0)):
            saved, B.PLAIN_RATE = B.PLAIN_RATE, rate
            try:
                bs, wall, cpu = _timed(lambda: base_state(REF.with_(gamma=g), NZ))
            finally:
                B.PLAIN_RATE = saved
            row[label] = {"cpu_s": cpu, "wall_s": wall, "newton_iterations": bs.newton_iters,
                          "periods": bs.periods_integrated, "residual": bs.residual, "stages": bs.stages}
        a, b = row["new_plain_periods"].pop("stages"), row["old_newton_from_1e-5"].pop("stages")
        row["max_rel_difference_stages"] = float(np.max(np.abs(a - b)) / np.max(np.abs(b)))  # the flow sigma sees
        row["ratio_cpu_old_over_new"] = row["old_newton_from_1e-5"]["cpu_s"] / row["new_plain_periods"]["cpu_s"]
        out[str(g)] = row
    return out


@pytest.mark.bench
def test_bench_stability():
    load0 = os.getloadavg()
    (bs, wall, cpu) = _timed(lambda: base_state(REF.with_(gamma=1.2), NZ))
    res = {"nz": NZ, "nsteps_per_period": bs.nsteps, "base_state_cpu_s": cpu, "base_state_wall_s": wall,
           "base_state_paths": _base_state_paths(), "matvec": _matvec(bs), "one_sigma_q": _one_q(bs), "max_sigma_at_gamma_1_2": _max_at_gamma(),
           "threshold_search": {"level": LEVEL, "bracket": BRACKET, "xtol": 2e-4, **_threshold_search()},
           "load_average_1_5_15_start": load0, "load_average_1_5_15_end": os.getloadavg()}
    out = ROOT / "docs" / "bench" / "stability.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2, default=float) + "\n")
    print(f"\nstability bench (load {load0[0]:.1f} -> {os.getloadavg()[0]:.1f}):")
    print(json.dumps(res, indent=2, default=float))
    assert res["matvec"]["ratio_numba_over_numpy"] > 1.0
    assert all(r["max_rel_difference_stages"] < 1e-8 for r in res["base_state_paths"].values())
    assert res["max_sigma_at_gamma_1_2"]["sigma_max_new_minus_old"] >= -1e-6  # adaptive never finds less
