"""Model A stability study (slow; not a test): every number and figure of docs/model_a_stability.md.

    python -m studies.model_a_stability.study --out OUT/stability_study.json [--only base,curves]

Stages (results appended to the JSON after each item, so a partial run is usable):
  base   periodic base state at Gamma = 1.2 (nz = 400), 64 phases, for the space-time figure
  curves sigma_eff(q) at Gamma = 1.05, 1.12, 1.2, 1.4 (nz = 300)
  conv   convergence at Gamma = 1.2: nz = 200, 300, 400 and half the time step, selected q
  gmax   max_q sigma_eff vs Gamma on 0 .. 2
  var    variants at Gamma = 1.2: chi, b, height, T, R
  direct direct integration of the linear problem vs the Floquet multiplier
  adaptive the interior maximum by the adaptive q scan: reference vs Gamma, variants at Gamma = 1.2
"""
from __future__ import annotations

import argparse
import json
import math
import time
import traceback
from pathlib import Path

import numpy as np

from granconv.artifacts import atomic_path

from continuum.floquet.base_state import Column, base_state, min_cells
from continuum.floquet.monodromy import adaptive_scan, scan_q, max_sigma, direct_growth, floquet

REF = Column.of("A", T=10.0, R=10.0, H=10.0, chi=0.0, b=0.0, mean_density=0.5)
Q_CURVE = np.round(np.concatenate([[0.02, 0.05], np.arange(0.1, 2.51, 0.1)]), 4)
Q_CONV = [0.05, 0.4, 0.6, 1.0]


def _save(path: Path, data: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1, default=float))


def stage_base(data):
    bs = base_state(REF.with_(gamma=1.2), 400)
    t, rho, w = bs.sample(128)
    np.savez_compressed(Path(data["_dir"]) / "stability_base_state.npz", t=t, z=bs.grid.zc, zf=bs.grid.zf,
                        rho=rho, w=w, info=json.dumps(bs.info()))
    data["base"] = {"info": bs.info(), "history": bs.history}


def stage_curves(data, nz=300):
    out = data.setdefault("curves", {})
    for g in (1.2, 1.05, 1.12, 1.4):
        if str(g) in out:
            continue
        t0 = time.perf_counter()
        bs = base_state(REF.with_(gamma=g), max(nz, min_cells(REF.with_(gamma=g))))
        sig, mus, nmv = scan_q(bs, Q_CURVE)
        smax, qm, *_ = max_sigma(bs, 0.02, 2.5, 6)
        out[str(g)] = {"q": Q_CURVE.tolist(), "sigma": sig.tolist(), "nz": bs.grid.nz,
                       "mu": [[float(abs(x)) for x in m[:3]] for m in mus],
                       "arg_mu": [float(np.angle(m[0])) for m in mus],
                       "sigma_max": smax, "q_max": qm, "seconds": time.perf_counter() - t0, "matvecs": nmv,
                       "base": bs.info()}
        yield


def stage_conv(data):
    out = data.setdefault("conv", {})
    for nz, cfl in ((200, 1.0), (200, 0.5), (300, 1.0), (400, 1.0), (600, 1.0)):
        key = f"{nz}_{cfl}"
        if key in out:
            continue
        t0 = time.perf_counter()
        bs = base_state(REF.with_(gamma=1.2), nz, cfl=cfl)
        sig, mus, nmv = scan_q(bs, Q_CONV)
        _, rho, w = bs.sample(16)
        out[key] = {"nz": nz, "cfl": cfl, "nsteps": bs.nsteps, "q": Q_CONV, "sigma": sig.tolist(),
                    "rho_max": float(rho.max()), "rho_min": float(rho.min()), "w_max": float(w.max()),
                    "w_min": float(w.min()), "seconds": time.perf_counter() - t0, "base": bs.info(),
                    "rho_t0": bs.rho0.tolist()}
        yield


def stage_gmax(data, nz=300):
    out = data.setdefault("gmax", {})
    for g in (1.2, 1.0, 1.4, 0.0, 1.6, 0.5, 2.0, 1.1, 1.3, 1.8):
        if str(g) in out:
            continue
        m = REF.with_(gamma=g)
        n = max(nz, min_cells(m))
        t0 = time.perf_counter()
        try:
            bs = base_state(m, n)
            qs = np.array([0.02, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.4])
            sig, mus, nmv = scan_q(bs, qs)
            i = int(np.argmax(sig[1:])) + 1  # finite-q maximum (q >= 0.1)
            smax, qm, *_ = max_sigma(bs, qs[max(i - 1, 1)], qs[min(i + 1, len(qs) - 1)], 3)
            q0mu = floquet(bs, 0.0, k=3).multipliers
            out[str(g)] = {"nz": n, "q": qs.tolist(), "sigma": sig.tolist(), "sigma_max_all": float(max(sig.max(), smax)),
                           "sigma_max_finite_q": float(max(sig[1:].max(), smax)), "q_max": qm,
                           "q0_multipliers_abs": [float(abs(x)) for x in q0mu],
                           "seconds": time.perf_counter() - t0, "base": bs.info()}
        except Exception as e:  # a failed base state is a result too (recorded, not hidden)
            out[str(g)] = {"nz": n, "error": f"{e.__class__.__name__}: {e}"}
        yield


VARIANTS = [
    ("chi=1", {"chi": 1.0}),
    ("b=1, mean 0.3", {"b": 1.0, "mean_density": 0.3}),
    ("H=20", {"H": 20.0}),
    ("H=5", {"H": 5.0}),
    ("T=3", {"T": 3.0}),
    ("R=3", {"R": 3.0}),
    ("T=30", {"T": 30.0}),
]


def stage_var(data):
    out = data.setdefault("var", {})
    qs = np.array([0.02, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.4])
    for g in (1.2,):
        for name, kw in VARIANTS:
            key = f"{name} @ {g}"
            if key in out:
                continue
            m = REF.with_(gamma=g, **kw)
            n = int(math.ceil(min_cells(m) / 10.0) * 10)
            t0 = time.perf_counter()
            try:
                bs = base_state(m, n)
                sig, mus, nmv = scan_q(bs, qs)
                i = int(np.argmax(sig[1:])) + 1
                smax, qm, *_ = max_sigma(bs, qs[max(i - 1, 1)], qs[min(i + 1, len(qs) - 1)], 3)
                out[key] = {"gamma": g, "params": kw, "nz": n, "q": qs.tolist(), "sigma": sig.tolist(),
                            "sigma_max_finite_q": float(max(sig[1:].max(), smax)), "q_max": qm,
                            "seconds": time.perf_counter() - t0}
            except Exception as e:
                out[key] = {"gamma": g, "params": kw, "nz": n, "error": f"{e.__class__.__name__}: {e}"}
            yield


def stage_direct(data):
    out = data.setdefault("direct", {})
    bs = base_state(REF.with_(gamma=1.2), 200)
    for q in (0.05, 0.6):
        if str(q) in out:
            continue
        r = floquet(bs, q, k=4, tol=1e-10)
        sd, ln = direct_growth(bs, q, periods=80, skip=30)
        out[str(q)] = {"sigma_floquet": r.sigma, "sigma_direct": sd, "lognorm": ln.tolist(),
                       "multipliers": [[float(x.real), float(x.imag)] for x in r.multipliers]}
        yield


def _adaptive_row(m, n: int) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    a = adaptive_scan(base_state(m, n), 0.1, 2.0, 12)
    top = None if a.q_interior is None else min(a.samples, key=lambda x: abs(x.q - a.q_interior))
    return {"nz": n, "interior_max": a.interior_max, "q_interior": a.q_interior,
            "branch_at_interior_max": None if top is None else top.branch, "sigma_max_q_ge_0_1": a.sigma_max,
            "q_max": a.q_max, "samples": len(a.samples), "seconds": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0}


def stage_adaptive(data):
    """The interior maximum by the adaptive q scan on [0.1, 2] (the gmax and var stages' fixed grids step
    over the resonance tongues): the reference against Gamma, then the variants at Gamma = 1.2 whose base
    state exists (H = 20 and T = 3 have none, see the var stage)."""
    out = data.setdefault("adaptive", {})
    items = [(f"reference @ {g}", REF.with_(gamma=g), None) for g in (1.2, 1.0, 1.1, 1.3, 1.4, 1.6, 1.8, 0.5)]
    items += [(f"{name} @ 1.2", REF.with_(gamma=1.2, **kw), kw) for name, kw in VARIANTS if name not in ("H=20", "T=3")]
    for key, m, kw in items:
        if key in out:
            continue
        n = max(300, min_cells(m)) if kw is None else int(math.ceil(min_cells(m) / 10.0) * 10)
        try:
            out[key] = {"gamma": m.gamma, "params": kw or {}, **_adaptive_row(m, n)}
        except Exception as e:  # a failed base state is a result too
            out[key] = {"gamma": m.gamma, "params": kw or {}, "nz": n, "error": f"{e.__class__.__name__}: {e}"}
        yield


STAGES = {"base": stage_base, "curves": stage_curves, "conv": stage_conv, "gmax": stage_gmax,
          "var": stage_var, "direct": stage_direct, "adaptive": stage_adaptive}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="results JSON (the base-state npz goes beside it)")
    ap.add_argument("--only", default=",".join(STAGES))
    a = ap.parse_args()
    path = Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(path.read_text()) if path.exists() else {}
    data["_dir"] = str(path.parent)
    for name in a.only.split(","):
        t0 = time.perf_counter()
        try:
            res = STAGES[name](data)
            if res is not None:
                for _ in res:
                    _save(path, data)
                    print(f"[{name}] item done ({time.perf_counter() - t0:.0f} s)", flush=True)
        except Exception:
            traceback.print_exc()
        _save(path, data)
        print(f"[{name}] done in {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
