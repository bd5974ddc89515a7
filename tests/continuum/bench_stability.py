"""Speed of the Floquet analysis (make bench), side by side in one run; writes docs/bench/stability.json.

  * the base state at Gamma = 1.05: plain periods (new) vs Newton-GMRES from 1e-5 (old), same orbit;
  * one period of the tangent-linear system: straightforward numpy vs the column kernel (old) vs the
    row kernel with precomputed coefficients (new), alone and four vectors (four q) per pass;
  * one sigma_eff(q), warm-started: ARPACK k = 2, ncv = 6 on the column kernel (old) vs Krylov-Schur
    checked after every Arnoldi step on the row kernel (new, `sample_q`);
  * max_q sigma_eff at Gamma = 1.2: the fixed 8-value grid + Brent vs the adaptive scan, with what
    each finds (the grid misses the resonance tongue at sqrt(T) q = 1);
  * a threshold search to 3 digits (brentq, xtol 2e-4) for the Gamma where max_q sigma_eff crosses
    LEVEL: the model has no zero crossing at T = R = 10 (docs/model_a_stability.md), so a level
    crossing stands in for Gamma_c; the same adaptive search by the route before this change
    (`monodromy.REFERENCE`: ARPACK on the column kernel, one q at a time) and by the new one.
CPU times (process_time) beside wall times, the load average before each: the machine is shared.
Run: pytest -m bench -s tests/continuum/bench_stability.py
"""
import json
import os
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from continuum.floquet.base_state import Column, base_state
import continuum.floquet.monodromy as M
from continuum.floquet.monodromy import find_gamma_c, sample_q, scan_gamma
from continuum.floquet.tangent import lin_period_numpy, nvec, period_map, period_map_columns, unpack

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
    V = np.random.default_rng(0).standard_normal((nvec(n), 4))
    qs = np.array([0.3, 0.4, 0.5, 0.6])
    period_map(bs, qs, V), period_map_columns(bs, 0.4, V[:, 0])  # compile / load the caches, coefficients
    t_col = _best(lambda: period_map_columns(bs, 0.4, V[:, 0]))
    t_row = _best(lambda: period_map(bs, 0.4, V[:, 0]))
    t_blk = _best(lambda: period_map(bs, qs, V)) / 4
    st = bs.stages[: bs.nsteps // 10]  # numpy over a tenth of the period, scaled
    R, W, U = unpack(V[:, 0], n)
    t_np = _best(lambda: lin_period_numpy(st, n, 0.4, bs.grid.dz, REF.eos, REF.eos_params, REF.nu, REF.chi, bs.dt,
                                          R.copy(), W.copy(), U.copy()), 2) * bs.nsteps / st.shape[0]
    return {"numpy_cpu_s": t_np, "old_column_kernel_cpu_s": t_col, "new_row_kernel_cpu_s": t_row,
            "new_row_kernel_4_per_pass_cpu_s_per_vector": t_blk, "ratio_old_over_new": t_col / t_row,
            "ratio_old_over_new_4_per_pass": t_col / t_blk, "ratio_numpy_over_old": t_np / t_col,
            "load_1min": os.getloadavg()[0]}


def _one_q(bs):
    out = {}
    prev = sample_q(bs, 0.30)
    for label, ref in (("old_arpack_column_kernel", True), ("new_krylov_schur_row_kernel", False)):
        with _route(ref):
            r, wall, cpu = _timed(lambda: sample_q(bs, 0.31, v0=prev.vector))
        out[label] = {"cpu_s": cpu, "matvecs": r.matvecs, "sigma": r.sigma}
    out["ratio_cpu_old_over_new"] = out["old_arpack_column_kernel"]["cpu_s"] / out["new_krylov_schur_row_kernel"]["cpu_s"]
    return out


@contextmanager
def _route(reference: bool):
    saved, M.REFERENCE = M.REFERENCE, reference
    try:
        yield
    finally:
        M.REFERENCE = saved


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
    for label, ref in (("old_arpack_column_kernel", True), ("new_krylov_schur_row_kernel_lockstep", False)):
        load = os.getloadavg()
        with _route(ref):
            (g, qm, evals), wall, cpu = _timed(lambda: find_gamma_c(REF, NZ, *BRACKET, qmin=QMIN, qmax=QMAX, nq=8,
                                                                      level=LEVEL))
        out[label] = {"gamma_star": g, "q_m": qm, "cpu_s": cpu, "wall_s": wall, "gamma_evaluations": len(evals),
                      "evals": evals, "load_1_5_15_before": load}
    old, new = out["old_arpack_column_kernel"], out["new_krylov_schur_row_kernel_lockstep"]
    out["ratio_cpu_old_over_new"] = old["cpu_s"] / new["cpu_s"]
    out["gamma_star_new_minus_old"] = new["gamma_star"] - old["gamma_star"]
    out["goal_cpu_s"] = 30.0
    return out


def _base_state_paths(gammas=(1.05,)):
    """Base state: plain periods while they contract (new) vs Newton-GMRES from 1e-5 (old; 127 s at Gamma = 1.3)."""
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
    assert res["matvec"]["ratio_numpy_over_old"] > 1.0 and res["matvec"]["ratio_old_over_new"] > 1.0
    assert abs(res["threshold_search"]["gamma_star_new_minus_old"]) < 2e-4   # the same Gamma* to 3 digits
    assert all(r["max_rel_difference_stages"] < 1e-8 for r in res["base_state_paths"].values())
    assert res["max_sigma_at_gamma_1_2"]["sigma_max_new_minus_old"] >= -1e-6  # adaptive never finds less
