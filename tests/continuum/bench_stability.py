"""Speed of the Floquet analysis (make bench): numba kernel vs straightforward numpy, side by side,
and the wall time of the production computations. Writes docs/bench/stability.json.

Run: pytest -m bench -s tests/continuum/bench_stability.py
"""
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from continuum.floquet.base_state import ModelA, base_state
from continuum.floquet.monodromy import scan_gamma, find_gamma_c, floquet
from continuum.floquet.tangent import period_map, lin_period_numpy, unpack, nvec

ROOT = Path(__file__).resolve().parents[2]
REF = ModelA(T=10.0, R=10.0, H=10.0)


def _best(f, n=3):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def _stream_bandwidth(nbytes=64 * 2**20):
    a = np.ones(nbytes // 8)
    b = np.empty_like(a)
    t = _best(lambda: np.copyto(b, a), 5)
    return 2 * a.nbytes / t  # read + write, bytes/s


@pytest.mark.bench
def test_bench_stability():
    nz = 300  # production grid (converged to ~1e-3 in sigma, docs/model_a_stability.md)
    res = {"host_load_1min": os.getloadavg()[0], "nz": nz}
    t0 = time.perf_counter()
    bs = base_state(REF.with_(gamma=1.2), nz)
    res["base_state_s"] = time.perf_counter() - t0
    res["nsteps_per_period"] = bs.nsteps
    n = nz
    v = np.random.default_rng(0).standard_normal(nvec(n))
    period_map(bs, 0.4, v)  # compile
    t_numba = _best(lambda: period_map(bs, 0.4, v))
    # numpy reference over a tenth of the period, scaled (same arithmetic, one vector)
    st = bs.stages[: bs.nsteps // 10]
    R, W, U = unpack(v, n)
    t_np = _best(lambda: lin_period_numpy(st, n, 0.4, bs.grid.dz, REF.T, REF.b, REF.nu, REF.chi, bs.dt,
                                          R.copy(), W.copy(), U.copy()), 2) * bs.nsteps / st.shape[0]
    cell_stages = n * bs.nsteps * 4
    bw = _stream_bandwidth()
    # bytes a stage must move at least: the stored base stage (2n+1 doubles, streamed from memory);
    # the perturbation arrays (~30 n doubles) stay in cache
    bytes_min = bs.stages.nbytes
    res.update({
        "matvec_numba_s": t_numba, "matvec_numpy_s": t_np, "speedup_numba_vs_numpy": t_np / t_numba,
        "cell_stage_updates_per_s_numba": cell_stages / t_numba, "cell_stage_updates_per_s_numpy": cell_stages / t_np,
        "stream_bandwidth_GB_s": bw / 1e9, "bandwidth_bound_matvec_s": bytes_min / bw,
        "matvec_over_bandwidth_bound": t_numba / (bytes_min / bw),
    })
    # one sigma_eff(q) (Arnoldi, cold start) and max_q at one Gamma
    t0 = time.perf_counter()
    r = floquet(bs, 0.4)
    res["floquet_one_q_s"] = time.perf_counter() - t0
    res["floquet_one_q_matvecs"] = r.matvecs
    c0 = time.process_time()
    s = scan_gamma(REF, 1.2, nz, qmin=0.1, qmax=1.5, nq=8)
    res["max_sigma_at_gamma_s"] = s.seconds
    res["max_sigma_at_gamma_cpu_s"] = time.process_time() - c0
    res["max_sigma_at_gamma"] = s.sigma_max
    res["q_max"] = s.q_max
    # the Gamma_c search on the paper's bracket (result: no sign change, see docs/model_a_stability.md)
    t0, c0 = time.perf_counter(), time.process_time()
    gc, qm, evals = find_gamma_c(REF, nz, 1.05, 1.2, qmin=0.1, qmax=1.5, nq=8)
    res["gamma_c_search_s"] = time.perf_counter() - t0
    res["gamma_c_search_cpu_s"] = time.process_time() - c0  # ~ the wall time on an idle core
    res["max_sigma_eval_cpu_s"] = res["gamma_c_search_cpu_s"] / len(evals)
    # brentq to xtol 2e-4 on a bracket of width 0.15 takes ~6 evaluations after the two ends
    res["projected_gamma_c_3_digits_cpu_s"] = res["max_sigma_eval_cpu_s"] * 8
    res["gamma_c"] = gc
    res["gamma_c_evals"] = evals
    out = ROOT / "docs" / "bench" / "stability.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2, default=float) + "\n")
    print(json.dumps(res, indent=2, default=float))
    assert res["speedup_numba_vs_numpy"] > 1.0
