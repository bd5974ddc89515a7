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

A stop is trusted only with a resolved Jacobian: at the end point the forward differences are
taken again with a 10x longer step; if a column changes by more than JACOBIAN_AGREEMENT the
Jacobian the trust region relied on is noise (a flow hypersensitive to a parameter, or solver
noise above the step's signal) and the fit says so instead of reporting a stalled search as
converged.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np
from scipy import optimize

from granconv.errors import InputError, SolverBlowUp
from granconv.fields import Grid, velocity

from continuum.models import declaration

from compare.fit.common import MethodResult, case_value, parameters, with_params
from compare.comparison.regrid import fourier_phase_interp, regrid

SIGMA_FLOOR = 1e-3
N_BOOT = 200
DIFF_STEP = 1e-4            # finite-difference step of the Jacobian, × max(1, |x|) (log-parameters)
CHECK_STEP = 1e-3           # the 10x longer step of the end-point Jacobian check
JACOBIAN_AGREEMENT = 0.3    # largest relative change of a Jacobian column between the two steps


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


class _Residual:
    """r(x) for log-parameters x: (model − data)/σ block by block; counts solver calls and failures."""

    def __init__(self, data: _Data, case: dict, model: str, names: list, forward: Callable, progress=None):
        self.data, self.case, self.model, self.names = data, case, model, names
        self.forward, self.progress = forward, progress
        self.keys = list(data.blocks)
        self.calls, self.blowups, self.last_error = 0, 0, ""
        self.best = (np.inf, None)
        self.r_bad = np.full(data.n, 1e6)
        self.last = (None, None)

    def __call__(self, x):
        self.calls += 1
        params = {n: float(np.exp(v)) for n, v in zip(self.names, x)}
        try:
            r = self._evaluate(params)
        except (SolverBlowUp, InputError) as e:
            self.blowups += 1
            self.last_error = str(e)
            r = self.r_bad
        c = float(r @ r)
        if c < self.best[0]:
            self.best = (c, np.array(x, float))
        if self.progress:
            self.progress(self.calls, params, c)
        self.last = (np.array(x, float), r)
        return r

    def jacobian(self, x, hi=None):
        """least_squares' `jac`: forward differences at DIFF_STEP (see forward_differences)."""
        x = np.asarray(x, float)
        r = self.last[1] if self.last[0] is not None and np.array_equal(self.last[0], x) else self(x)
        return forward_differences(self, x, r, DIFF_STEP, hi)

    def _evaluate(self, params: dict) -> np.ndarray:
        mod = model_on_data(self.forward(with_params(self.case, self.model, params)), self.data)
        parts = []
        for k in self.keys:
            m, d, s, nph = self.data.blocks[k]
            parts.append((mod[k][m] - d) / s / np.sqrt(nph))
        r = np.concatenate(parts)
        if not np.all(np.isfinite(r)):
            raise SolverBlowUp("non-finite solution fields")
        return r


def _log_bounds(model: str, names: list) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the log-parameters: the declared upper end of a fixed fit_range, else none."""
    decl_params = declaration(model).PARAMETERS
    lo = np.full(len(names), -np.inf)
    hi = np.full(len(names), np.inf)
    for i, n in enumerate(names):
        rng = decl_params[n].fit_range
        if isinstance(rng, tuple):
            hi[i] = np.log(rng[1])
    return lo, hi


def _start(resid: _Residual, case, model, start: dict, fallback, bounds) -> tuple[np.ndarray, str]:
    """The log-parameters to start from: `start` (non-positive values replaced by the case's), or
    `fallback` when the solver fails there; InputError when it fails at both."""
    lo, hi = bounds
    x0 = []
    for n in resid.names:
        v = start.get(n, case_value(case, model, n))
        x0.append(np.log(v if np.isfinite(v) and v > 0 else case_value(case, model, n)))
    x0 = np.clip(np.array(x0), lo + 1e-9, hi - 1e-9)
    resid(x0)
    if not resid.blowups:
        return x0, "start"
    if fallback is not None:  # the solver fails at the start: restart from the case values
        x0 = np.clip(np.array([np.log(fallback[n]) for n in resid.names]), lo + 1e-9, hi - 1e-9)
        n_fail = resid.blowups
        resid(x0)
        if resid.blowups == n_fail:
            return x0, "fallback (solver failed at the start values)"
    raise InputError(f"forward fit: the solver cannot run this case ({resid.last_error})")


def _bootstrap(data: _Data, keys, J, r, x, n_boot: int, seed: int) -> np.ndarray:
    """Parameters of phase-bin resamples, linearised about the optimum: each bin's rows reweighted."""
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
    return np.array(boots)


def _covariance_stderr(names, x, r, J) -> dict:
    """Standard errors from s²(JᵀJ)⁻¹ (s² the residual variance), mapped from log-parameters."""
    p = len(names)
    s2 = float(r @ r) / max(r.size - p, 1)
    try:
        cov_x = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov_x = np.full((p, p), np.nan)
    return {n: float(np.exp(x[i]) * np.sqrt(max(cov_x[i, i], 0))) for i, n in enumerate(names)}


def forward_differences(resid: Callable, x: np.ndarray, r: np.ndarray, step: float,
                        hi: np.ndarray | None = None) -> np.ndarray:
    """The Jacobian of `resid` at x by forward differences of step·max(1, |x_i|) (backwards where a
    forward step would cross `hi`). Not scipy's diff_step: its step is relative to |x_i| (scipy
    1.17), so a log-parameter near 0 (a parameter near 1, e.g. R = 1 − 1e-12 at the end of a
    twin fit) gets a step of 1e-16 and a Jacobian column of round-off (measured: 78× too large)."""
    J = np.empty((np.size(r), x.size))
    for i in range(x.size):
        h = step * max(1.0, abs(x[i]))
        if hi is not None and x[i] + h > hi[i]:
            h = -h
        xe = np.array(x, float)
        xe[i] += h
        J[:, i] = (np.asarray(resid(xe), float) - r) / h
    return J


def jacobian_disagreement(resid: Callable, x: np.ndarray, r: np.ndarray, J: np.ndarray,
                          hi: np.ndarray | None = None, step: float = CHECK_STEP) -> np.ndarray:
    """Per column, |J' − J| / max(|J'|, |J|) with J' the forward differences at `step`."""
    J2 = forward_differences(resid, x, r, step, hi)
    scale = np.maximum(np.maximum(np.linalg.norm(J2, axis=0), np.linalg.norm(J, axis=0)), 1e-300)
    return np.linalg.norm(J2 - J, axis=0) / scale


def _jacobian_problem(names, disagreement) -> list[str]:
    bad = [f"{n} {100 * d:.0f} %" for n, d in zip(names, disagreement) if not d <= JACOBIAN_AGREEMENT]
    if not bad:
        return []
    return [f"stopped on an unresolved Jacobian (finite differences at steps {DIFF_STEP:g} and "
            f"{CHECK_STEP:g} differ by {', '.join(bad)}): a stalled search, not a verified minimum"]


def _problems(res, resid: _Residual, values: dict, stderr: dict) -> list[str]:
    problems = []
    if not res.success or res.status <= 0:
        problems.append(f"least_squares did not converge ({res.message})")
    if resid.blowups:
        problems.append(f"{resid.blowups} solver runs failed during the search")
    for n, v in values.items():
        se = stderr.get(n, np.nan)
        if not np.isfinite(se) or se > v:
            problems.append(f"{n} not determined by the data (error {se:.3g} > value)")
    return problems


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
    names = list(free)
    resid = _Residual(data, case, model, names, forward or default_forward(model), progress)
    bounds = _log_bounds(model, names)
    x0, started_from = _start(resid, case, model, start, fallback, bounds)
    res = optimize.least_squares(resid, x0, jac=lambda x: resid.jacobian(x, bounds[1]), bounds=bounds,
                                 method="trf", x_scale=1.0,
                                 xtol=xtol, ftol=1e-10, gtol=1e-10, max_nfev=max_nfev)
    x = res.x if float(res.fun @ res.fun) <= resid.best[0] * (1 + 1e-12) else resid.best[1]
    r, J = res.fun, res.jac
    values = {n: float(np.exp(v)) for n, v in zip(names, x)}
    stderr = _covariance_stderr(names, x, r, J)
    boots = _bootstrap(data, resid.keys, J, r, x, n_boot, seed)
    stderr_boot = {n: float(np.std(boots[:, i], ddof=1)) for i, n in enumerate(names)} if len(boots) > 1 else {}
    calls = resid.calls
    problems = _problems(res, resid, values, stderr)  # the search's own, before the check's extra solves
    disagreement = jacobian_disagreement(resid, res.x, r, J, bounds[1])
    problems += _jacobian_problem(names, disagreement)
    cost = float(r @ r)
    return MethodResult(
        method="forward", model=model, values=values, stderr=stderr, stderr_bootstrap=stderr_boot,
        fixed={n: case_value(case, model, n) for n in parameters(model) if n not in free},
        misfit=float(np.sqrt(cost / r.size)),
        misfit_definition="rms of (model - data)/sigma over the residual blocks (phase blocks / sqrt(n_phase))",
        n_data=int(r.size), wall_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0,
        converged=not problems, message="; ".join(problems) or "ok",
        extra={"solver_calls": calls, "jacobian_check_calls": resid.calls - calls,
               "jacobian_disagreement": {n: float(d) for n, d in zip(names, disagreement)},
               "nfev": int(res.nfev), "njev": int(res.njev or 0),
               "status": int(res.status), "start": {n: float(np.exp(v)) for n, v in zip(names, x0)},
               "started_from": started_from,
               "grid": grid_note, "blocks": ["/".join(k) for k in resid.keys], "n_boot": int(len(boots)),
               "bootstrap": "phase bins resampled, linearised about the optimum"})
