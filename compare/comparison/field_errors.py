"""Field errors of a model solution against DEM fields, in units of the DEM error bars.

Compared quantities: ρ and v = j/ρ (cells with ρ ≥ floor in both), cycle-averaged and
per phase bin, and the granular temperature T_g where both carry it (a model with a temperature
equation against the coarse-graining's kinetic T_g = tr σ_kin/2ρ). Each cycle-mean difference is divided by the joint standard error of that cell,
√(σ_DEM² + σ_model²) (σ_v = √(σ_j² + v²σ_ρ²)/ρ; the model's σ is its own `<var>_stderr`, batch
means or the period-to-period change, moved onto the DEM grid; `error_bars` says which were
used). Per phase only the DEM's error is used (solutions carry no phase errors): the phase group's own *_stderr when the
fields carry it, else the cycle-mean error × √n_phase (a bin holds 1/n_phase of the
samples). Reported per quantity: z_rms = rms of those z-scores, frac_within_2sigma, and
rel_rms = ‖model − DEM‖/‖DEM‖ (the only measure when the DEM has no error bars).
The solution is moved onto the DEM grid and phases first if they differ; its point samples at the
DEM's phases 2πk/N (/phase_sample) are used where it has them, its bin means otherwise.
"""
from __future__ import annotations

import numpy as np

from granconv.fields import FieldSet, velocity

from compare.comparison.regrid import check_same_box, fourier_phase_interp, regrid, same_grid


def _stats(m, d, s):
    ok = np.isfinite(m) & np.isfinite(d)
    if not ok.any():
        return {"z_rms": None, "frac_within_2sigma": None, "rel_rms": None, "n": 0}
    diff = m[ok] - d[ok]
    norm = float(np.sqrt(np.mean(d[ok] ** 2)))
    out = {"rel_rms": float(np.sqrt(np.mean(diff**2)) / norm) if norm > 0 else None, "n": int(ok.sum()),
           "rms": float(np.sqrt(np.mean(diff**2)))}
    if s is not None:
        ss = np.asarray(s, float)[ok]
        good = np.isfinite(ss) & (ss > 0)
        if good.any():
            z = diff[good] / ss[good]
            out["z_rms"] = float(np.sqrt(np.mean(z**2)))
            out["frac_within_2sigma"] = float(np.mean(np.abs(z) <= 2))
            return out
    out["z_rms"] = None
    out["frac_within_2sigma"] = None
    return out


def _v_err(rho, j, srho, sj, floor):
    if sj is None:
        return None
    v = velocity(rho, j, floor)
    sr = np.zeros_like(rho) if srho is None else np.nan_to_num(srho)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.nan_to_num(sj) ** 2 + np.nan_to_num(v) ** 2 * sr**2) / rho


def _joint(a, b):
    """√(a² + b²) of two standard-error fields, either of which may be missing (None)."""
    if a is None and b is None:
        return None
    sq = sum(np.nan_to_num(np.asarray(x, float)) ** 2 for x in (a, b) if x is not None)
    return np.sqrt(sq)


def field_errors(dem: FieldSet, sol: FieldSet, floor: float) -> dict:
    """z-scores and relative errors of `sol` against `dem` (see module text)."""
    check_same_box(dem.grid, sol.grid, f"{sol.path} vs {dem.path}")
    regridded = not same_grid(dem.grid, sol.grid)
    cmd, cms = dem.groups["cycle_mean"], sol.groups["cycle_mean"]
    mod = {k: regrid(cms[k], sol.grid, dem.grid) for k in ("rho", "jx", "jz")}
    out = {"regridded": regridded, "cycle_mean": {}, "phase": {}}
    rd, rm = cmd["rho"], mod["rho"]
    mask = (rd >= floor) & (rm >= floor)
    e = lambda g, n: g.get(f"{n}_stderr")
    me = {k: regrid(np.nan_to_num(cms[f"{k}_stderr"]), sol.grid, dem.grid) for k in ("rho", "jx", "jz")
          if f"{k}_stderr" in cms}
    srho = e(cmd, "rho")
    out["error_bars"] = ("DEM and model (joint)" if me else "DEM only (the solution has no error bars)") \
        if srho is not None else ("model only" if me else "none")
    out["cycle_mean"]["rho"] = _stats(np.where(mask, rm, np.nan), np.where(mask, rd, np.nan),
                                      _joint(srho, me.get("rho")))
    for c in ("x", "z"):
        vd = velocity(rd, cmd[f"j{c}"], floor)
        vm = velocity(rm, mod[f"j{c}"], floor)
        sv = _v_err(rd, cmd[f"j{c}"], srho, e(cmd, f"j{c}"), floor)
        svm = _v_err(rm, mod[f"j{c}"], me.get("rho"), me.get(f"j{c}"), floor)
        out["cycle_mean"][f"v{c}"] = _stats(np.where(mask, vm, np.nan), np.where(mask, vd, np.nan), _joint(sv, svm))
    if "T_g" in cmd and "T_g" in cms:
        tm = regrid(np.nan_to_num(cms["T_g"], nan=0.0), sol.grid, dem.grid)
        stm = regrid(np.nan_to_num(cms["T_g_stderr"]), sol.grid, dem.grid) if "T_g_stderr" in cms else None
        out["cycle_mean"]["T_g"] = _stats(np.where(mask, tm, np.nan), np.where(mask, cmd["T_g"], np.nan),
                                          _joint(e(cmd, "T_g"), stm))
    if not (dem.has("phase", "rho") and sol.has("phase", "rho")):
        out["phase"] = None
        return out
    group = solution_phase_group(sol)
    out["phase_source"] = group if group == "phase_sample" else "phase (bin means)"
    out["phase"] = phase_errors(dem, sol, floor)
    return out


def solution_phase_group(sol: FieldSet) -> str:
    """The solution's states at the DEM's own sampling phases 2πk/N where it has them, else its bin means."""
    return "phase_sample" if sol.has("phase_sample", "rho") else "phase"


def phase_errors(dem: FieldSet, sol: FieldSet, floor: float) -> dict:
    """Per phase bin: z-scores in the DEM's phase error bars and relative errors (see module text)."""
    cmd = dem.groups["cycle_mean"]
    pd = dem.groups["phase"]
    ps = sol.groups[solution_phase_group(sol)]
    nph = pd["phase"].size
    pm = {k: fourier_phase_interp(regrid(np.nan_to_num(ps[k]), sol.grid, dem.grid), ps["phase"], pd["phase"])
          for k in ("rho", "jx", "jz") if k in ps}
    scale = np.sqrt(nph)
    derived_err = "phase *_stderr of the DEM fields"
    def perr(n):
        nonlocal derived_err
        if f"{n}_stderr" in pd:
            return pd[f"{n}_stderr"]
        if f"{n}_stderr" in cmd:
            derived_err = "cycle-mean stderr x sqrt(n_phase) (no phase stderr in the DEM fields)"
            return np.broadcast_to(cmd[f"{n}_stderr"] * scale, pd["rho"].shape)
        return None
    prd, prm = pd["rho"], pm["rho"]
    pmask = (prd >= floor) & (prm >= floor)
    per_phase = {}
    s_rho = perr("rho")
    per_phase["rho"] = [_stats(np.where(pmask[k], prm[k], np.nan), np.where(pmask[k], prd[k], np.nan),
                               None if s_rho is None else s_rho[k]) for k in range(nph)]
    for c in ("x", "z"):
        jd = pd.get(f"j{c}")
        if jd is None or f"j{c}" not in pm:
            continue
        vd = velocity(prd, jd, floor)
        vm = velocity(prm, pm[f"j{c}"], floor)
        sj = perr(f"j{c}")
        sv = None if sj is None else _v_err(prd, jd, s_rho, sj, floor)
        per_phase[f"v{c}"] = [_stats(np.where(pmask[k], vm[k], np.nan), np.where(pmask[k], vd[k], np.nan),
                                     None if sv is None else sv[k]) for k in range(nph)]
    if "T_g" in pd and "T_g" in ps:
        tm, st = fourier_phase_interp(regrid(np.nan_to_num(ps["T_g"]), sol.grid, dem.grid), ps["phase"], pd["phase"]), \
            perr("T_g")
        per_phase["T_g"] = [_stats(np.where(pmask[k], tm[k], np.nan), np.where(pmask[k], pd["T_g"][k], np.nan),
                                   None if st is None else st[k]) for k in range(nph)]
    summary = {}
    for n, lst in per_phase.items():
        zs = [s["z_rms"] for s in lst if s["z_rms"] is not None]
        rs = [s["rel_rms"] for s in lst if s["rel_rms"] is not None]
        summary[n] = {"z_rms": float(np.sqrt(np.mean(np.square(zs)))) if zs else None,
                      "z_rms_per_phase": [s["z_rms"] for s in lst],
                      "rel_rms": float(np.sqrt(np.mean(np.square(rs)))) if rs else None,
                      "rel_rms_per_phase": [s["rel_rms"] for s in lst]}
    summary["error_bars"] = derived_err
    return summary
