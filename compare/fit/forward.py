"""Method 2, forward: adjust the parameters until the continuum solution matches the fields.

scipy.optimize.least_squares (trust-region reflective, log-parameters, finite-difference
Jacobian) on the residual vector of, block by block,

    phase-resolved ρ, v_x, v_z  (every phase bin, cells with ρ ≥ floor)
    cycle-averaged mass flux j_x, j_z (the mean flow)

each entry (model − data)/σ with σ the field's standard error (a floor of 1e-3 of the
block's rms — for the mean flux, of the phase-resolved flux — keeps noise-free twins well
posed and stops a vanishing mean flow from dominating), phase blocks divided by √n_phase so the
mean flow weighs as much as one phase-resolved field. The model is evaluated on its own
grid and phases and interpolated onto the data's (bilinear in space, Fourier in phase).
Uncertainties: covariance s²(JᵀJ)⁻¹ at the optimum (s² = residual variance) and a
bootstrap over phase bins linearised about the optimum.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np
from scipy import optimize

from granconv.errors import InputError, SolverBlowUp
from granconv.fields import Grid, velocity

from compare.fit.common import MethodResult, case_value, with_params
from compare.comparison.regrid import fourier_phase_interp, regrid

SIGMA_FLOOR = 1e-3
N_BOOT = 200


def default_forward(model: str, *, nx=None, nz=None, cycles=None, average_cycles=None) -> Callable:
    """The real forward model: continuum.api.solve_case on the given (coarse) grid."""
    try:
        from continuum.api import solve_case
    except ImportError as e:
        raise InputError(f"forward fit: the continuum solver is not available in this build ({e})") from None

    def run(case):
        return solve_case(case, model, nx=nx, nz=nz, cycles=cycles, average_cycles=average_cycles)
    return run


class _Data:
    """The data blocks (flattened, masked) and their σ."""

    def __init__(self, fs, case):
        self.grid: Grid = fs.grid
        self.floor = float(case["cg"]["density_floor"])
        ph = fs.get("phase", "phase")
        self.phase = np.asarray(ph, float)
        rho = fs.get("phase", "rho")
        self.blocks = {}
        mask = np.isfinite(rho) & (rho >= self.floor)
        get = fs.groups["phase"].get
        v = {c: (get(f"v{c}") if get(f"v{c}") is not None else velocity(rho, fs.get("phase", f"j{c}"), self.floor))
             for c in ("x", "z")}
        for name, arr, err in (("rho", rho, get("rho_stderr")), ("vx", v["x"], get("vx_stderr")),
                               ("vz", v["z"], get("vz_stderr"))):
            m = mask & np.isfinite(arr)
            self.blocks[("phase", name)] = (m, np.asarray(arr, float)[m], self._sigma(arr, err, m), self.phase.size)
        cm = fs.groups["cycle_mean"]
        rm = cm["rho"]
        mm = np.isfinite(rm) & (rm >= self.floor)
        for name in ("jx", "jz"):
            arr = cm[name]
            m = mm & np.isfinite(arr)
            pj = get(name)  # the oscillating flux sets the scale of the σ floor of the (small) mean flux
            scale = float(np.sqrt(np.nanmean(np.square(pj)))) if pj is not None else None
            self.blocks[("cycle_mean", name)] = (m, np.asarray(arr, float)[m],
                                                 self._sigma(arr, cm.get(f"{name}_stderr"), m, scale), 1)
        self.n = sum(b[1].size for b in self.blocks.values())

    @staticmethod
    def _sigma(arr, err, m, scale=None):
        a = np.asarray(arr, float)[m]
        own = float(np.sqrt(np.mean(a**2))) if a.size else 1.0
        scale = max(own, scale or 0.0)
        floor = SIGMA_FLOOR * scale + 1e-300
        if err is None:
            return np.full(a.shape, floor)
        return np.maximum(np.nan_to_num(np.asarray(err, float)[m]), floor)


def model_on_data(sol, data: _Data) -> dict:
    """Solution fields interpolated onto the data grid and phases, keyed like the data blocks."""
    sg: Grid = sol.grid
    out = {}
    sph = np.asarray(sol.phase["phase"], float)
    prho = np.asarray(sol.phase["rho"], float)
    pv = {}
    for c in ("x", "z"):
        pv[c] = np.asarray(sol.phase[f"v{c}"], float) if f"v{c}" in sol.phase else velocity(prho, sol.phase[f"j{c}"], data.floor)
    for name, arr in (("rho", prho), ("vx", pv["x"]), ("vz", pv["z"])):
        a = regrid(np.nan_to_num(arr), sg, data.grid)
        out[("phase", name)] = fourier_phase_interp(a, sph, data.phase)
    for name in ("jx", "jz"):
        out[("cycle_mean", name)] = regrid(np.asarray(sol.cycle_mean[name], float), sg, data.grid)
    return out


def fit_forward(fs, case: dict, model: str, free: tuple[str, ...], start: dict, *,
                forward: Callable | None = None, grid_note: str = "", max_nfev: int = 40,
                n_boot: int = N_BOOT, seed: int = 0, xtol: float = 1e-8, progress=None,
                fallback: dict | None = None) -> MethodResult:
    """Method 2 on a field file, starting from `start` (method 1's values); see the module text.

    `fallback` (e.g. the case's values) is the start used instead when the solver fails at `start`.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    if not fs.has("phase", "rho"):
        raise InputError(f"{fs.path}: no phase/rho; the forward fit needs phase-resolved fields")
    data = _Data(fs, case)
    if forward is None:
        forward = default_forward(model)
    names = list(free)
    x0 = []
    for n in names:
        v = start.get(n, case_value(case, n))
        if not (np.isfinite(v) and v > 0):
            v = case_value(case, n)
        x0.append(np.log(v))
    x0 = np.array(x0)
    lo = np.full(len(names), -np.inf)
    hi = np.full(len(names), np.inf)
    for i, n in enumerate(names):
        if n in ("rho_c", "beta"):
            hi[i] = 0.0  # ≤ 1
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    fixed = {n: case_value(case, n) for n in ("T", "R", "chi", "b", "c0_sq", "mu", "tau", "rho_c", "beta")
             if n not in free and ((model == "A") == (n in ("T", "R", "chi", "b")))}
    calls = {"n": 0, "blowups": 0, "best": (np.inf, x0.copy())}
    keys = list(data.blocks)
    r_bad = None

    def resid(x):
        nonlocal r_bad
        calls["n"] += 1
        params = {n: float(np.exp(v)) for n, v in zip(names, x)}
        try:
            sol = forward(with_params(case, params))
            mod = model_on_data(sol, data)
            parts = []
            for k in keys:
                m, d, s, nph = data.blocks[k]
                parts.append((mod[k][m] - d) / s / np.sqrt(nph))
            r = np.concatenate(parts)
            if not np.all(np.isfinite(r)):
                raise SolverBlowUp("non-finite solution fields")
        except (SolverBlowUp, InputError) as e:
            calls["blowups"] += 1
            calls["last_error"] = str(e)
            if r_bad is None:
                r_bad = np.full(data.n, 1e6)
            r = r_bad
        c = float(r @ r)
        if c < calls["best"][0]:
            calls["best"] = (c, np.array(x, float))
        if progress:
            progress(calls["n"], params, c)
        return r

    started_from = "start"
    resid(x0)
    if calls["blowups"] and fallback is not None:  # the solver fails at the start: restart from the case values
        x0 = np.clip(np.array([np.log(fallback[n]) for n in names]), lo + 1e-9, hi - 1e-9)
        started_from = "fallback (solver failed at the start values)"
        n_fail = calls["blowups"]
        resid(x0)
        if calls["blowups"] > n_fail:
            raise InputError(f"forward fit: the solver cannot run this case ({calls['last_error']})")
    elif calls["blowups"]:
        raise InputError(f"forward fit: the solver cannot run this case ({calls['last_error']})")
    res = optimize.least_squares(resid, x0, bounds=(lo, hi), method="trf", diff_step=1e-4, x_scale=1.0,
                                 xtol=xtol, ftol=1e-10, gtol=1e-10, max_nfev=max_nfev)
    x = res.x if float(res.fun @ res.fun) <= calls["best"][0] * (1 + 1e-12) else calls["best"][1]
    r = res.fun
    J = res.jac
    p = len(names)
    dof = max(r.size - p, 1)
    s2 = float(r @ r) / dof
    try:
        cov_x = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov_x = np.full((p, p), np.nan)
    values = {n: float(np.exp(v)) for n, v in zip(names, x)}
    stderr = {n: float(values[n] * np.sqrt(max(cov_x[i, i], 0))) for i, n in enumerate(names)}
    # bootstrap over phase bins, linearised about the optimum: reweight each phase bin's rows
    rng = np.random.default_rng(seed)
    nph = data.phase.size
    bin_of = []
    for k in keys:
        m, d, s, n_ph = data.blocks[k]
        bin_of.append(np.nonzero(m)[0] if k[0] == "phase" else np.full(d.size, -1))
    bin_of = np.concatenate(bin_of)
    boots = []
    for _ in range(n_boot):
        cnt = np.bincount(rng.integers(0, nph, nph), minlength=nph).astype(float)
        w = np.where(bin_of >= 0, cnt[np.clip(bin_of, 0, None)], 1.0)
        Jw = J * w[:, None]
        try:
            dx = -np.linalg.solve(J.T @ Jw, Jw.T @ r)
        except np.linalg.LinAlgError:
            continue
        boots.append(np.exp(x + dx))
    boots = np.array(boots)
    stderr_boot = {n: float(np.std(boots[:, i], ddof=1)) for i, n in enumerate(names)} if len(boots) > 1 else {}
    problems = []
    if not res.success or res.status <= 0:
        problems.append(f"least_squares did not converge ({res.message})")
    if calls["blowups"]:
        problems.append(f"{calls['blowups']} solver runs failed during the search")
    for n in names:
        se = stderr.get(n, np.nan)
        if not np.isfinite(se) or se > values[n]:
            problems.append(f"{n} not determined by the data (error {se:.3g} > value)")
    cost = float(r @ r)
    return MethodResult(
        method="forward", model=model, values=values, stderr=stderr, stderr_bootstrap=stderr_boot, fixed=fixed,
        misfit=float(np.sqrt(cost / r.size)),
        misfit_definition="rms of (model - data)/sigma over the residual blocks (phase blocks / sqrt(n_phase))",
        n_data=int(r.size), wall_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0, converged=not problems,
        message="; ".join(problems) or "ok",
        extra={"solver_calls": calls["n"], "nfev": int(res.nfev), "njev": int(res.njev or 0),
               "status": int(res.status), "start": {n: float(np.exp(v)) for n, v in zip(names, x0)},
               "started_from": started_from,
               "grid": grid_note, "blocks": ["/".join(k) for k in keys], "n_boot": int(len(boots)),
               "bootstrap": "phase bins resampled, linearised about the optimum"})
