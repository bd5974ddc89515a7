"""Method 1, equation-based: coefficients by weighted, regularised linear least squares.

The phase-resolved fields give every term of the momentum equations (compare.fit.terms)
except the coefficients, which enter linearly: (T, 1/R[, χ/R]) for model A and
(c0², μ, 1/τ) for model B. The parameters that enter non-linearly (b of model A,
ρc and β of model B) are profiled: an outer bounded minimisation of the residual
over them, with the linear solve inside (variable projection).

Rows are weighted by 1/σ of the left-hand side when the fields carry error bars
(compare.fit.terms.row_sigma), else uniformly. Noisy fields make noisy regressors
(ρ∇²v above all), which biases plain least squares towards zero; with error bars the
normal equations are corrected by the noise covariance of rows and targets, estimated by
adding N_NOISE extra noise draws of the same size (errors-in-variables correction); a ridge of relative strength
RIDGE pulls each coefficient towards its case value only where the data do not
determine it. Uncertainties: the linear-model covariance (residual variance ×
(AᵀWA)⁻¹) and a bootstrap over phase bins (whole bins resampled with replacement,
the outer parameters re-optimised each time).
"""
from __future__ import annotations

import time

import numpy as np
from scipy import optimize

from granconv.errors import InputError

from compare.fit.common import MethodResult, case_value
from compare.fit.terms import (PhaseData, Terms, field_noise, momentum_terms, perturbed, phase_data, pressure_gradient,
                        relaxation_drive, row_sigma)

RIDGE = 1e-6
N_BOOT = 200
N_NOISE = 16   # Monte-Carlo draws for the errors-in-variables correction


def _linear_names(model: str, free: tuple[str, ...]) -> list[str]:
    if model == "A":
        return ["T", "inv_R"] + (["chiR"] if "chi" in free else [])
    return ["c0_sq", "mu"] + (["inv_tau"] if "tau" in free else [])


def _system(terms: Terms, model: str, free, outer: dict, fixed: dict):
    """Design matrix A (rows: masked cells × phases × components), target y, per-row phase index."""
    m = terms.mask
    cols, ys = [], []
    if model == "A":
        b = outer.get("b", fixed.get("b", 0.0))
        gp = pressure_gradient(terms, b)
        chi = fixed.get("chi", 0.0)
        for c in ("x", "z"):
            y = terms.acc[c] - (terms.rho * terms.forcing if c == "z" else 0.0)
            visc = terms.lap[c] + (0.0 if "chi" in free else chi * terms.graddiv[c])
            col = [-gp[c][m], visc[m]] + ([terms.graddiv[c][m]] if "chi" in free else [])
            cols.append(np.stack(col, axis=1))
            ys.append(y[m])
    else:
        rho_c = outer.get("rho_c", fixed.get("rho_c"))
        beta = outer.get("beta", fixed.get("beta"))
        relax = relaxation_drive(terms, rho_c, beta)
        inv_tau = None if "tau" in free else 1.0 / fixed["tau"]
        for c in ("x", "z"):
            y = terms.acc[c].copy()
            col = [-terms.drho[c][m], terms.lap[c][m]]
            if c == "z":
                if inv_tau is None:
                    col.append(relax[m])
                else:
                    y = y - inv_tau * relax
            elif inv_tau is None:
                col.append(np.zeros(int(m.sum())))
            cols.append(np.stack(col, axis=1))
            ys.append(y[m])
    A = np.concatenate(cols)
    y = np.concatenate(ys)
    ph = np.nonzero(m)[0]
    return A, y, np.concatenate([ph, ph])


def _solve(A, y, w, prior, noise=None):
    """Weighted ridge solve towards `prior` on column-normalised variables.

    `noise` = (EE, Ee): per-row means of E Eᵀ and E e, the noise in the design rows and targets
    (Monte Carlo, see _noise_products); their weighted sums are taken off the normal equations
    (errors-in-variables correction: noisy regressors such as ρ∇²v otherwise shrink their coefficient).
    Returns θ, normal matrix, column scales, RSS, TSS, whether the correction was applied.
    """
    Aw, yw = A * w[:, None], y * w
    s = np.linalg.norm(Aw, axis=0)
    s[s == 0] = 1.0
    An = Aw / s
    G = An.T @ An
    rhs = An.T @ yw
    corrected = False
    if noise is not None:
        w2 = w**2
        S_AA = np.einsum("r,rij->ij", w2, noise[0]) / np.outer(s, s)
        S_Ay = np.einsum("r,ri->i", w2, noise[1]) / s
        Gc = G - S_AA
        if np.linalg.eigvalsh(Gc).min() > 1e-3 * np.linalg.eigvalsh(G).max():
            G, rhs, corrected = Gc, rhs - S_Ay, True
    u0 = prior * s
    M = G + RIDGE * np.eye(A.shape[1])
    u = np.linalg.solve(M, rhs + RIDGE * u0)
    theta = u / s
    r = yw - Aw @ theta
    return theta, M, s, float(r @ r), float(yw @ yw), corrected


def _noise_products(pd, terms, model, free, outer, fixed, noise, n_draw, seed):
    """Per-row E[E Eᵀ], E[E e] of the design rows and targets under the fields' noise (Monte Carlo)."""
    A0, y0, _ = _system(terms, model, free, outer, fixed)
    EE = np.zeros(A0.shape + (A0.shape[1],))
    Ee = np.zeros(A0.shape)
    rng = np.random.default_rng(seed)
    for _ in range(n_draw):
        t = momentum_terms(perturbed(pd, noise, rng), mask=terms.mask)
        A, y, _ = _system(t, model, free, outer, fixed)
        E, e = A - A0, y - y0
        EE += E[:, :, None] * E[:, None, :]
        Ee += E * e[:, None]
    return EE / n_draw, Ee / n_draw


def _physical(model, names, theta, outer, fixed):
    d = dict(zip(names, theta))
    out = {}
    if model == "A":
        out["T"] = d["T"]
        out["R"] = 1.0 / d["inv_R"] if d["inv_R"] != 0 else np.inf
        if "chiR" in d:
            out["chi"] = d["chiR"] * out["R"]
    else:
        out["c0_sq"] = d["c0_sq"]
        out["mu"] = d["mu"]
        if "inv_tau" in d:
            out["tau"] = 1.0 / d["inv_tau"] if d["inv_tau"] != 0 else np.inf
    out.update(outer)
    return out


def _prior(model, names, case):
    vals = {"T": case_value(case, "T"), "inv_R": 1 / case_value(case, "R"),
            "chiR": case_value(case, "chi") / case_value(case, "R"), "c0_sq": case_value(case, "c0_sq"),
            "mu": case_value(case, "mu"), "inv_tau": 1 / case_value(case, "tau")} if model == "A" else {
            "c0_sq": case_value(case, "c0_sq"), "mu": case_value(case, "mu"), "inv_tau": 1 / case_value(case, "tau")}
    return np.array([vals[n] for n in names])


def _outer_spec(model, free, rho_max):
    if model == "A":
        return [("b", 0.0, 0.95 / max(rho_max, 1e-9))] if "b" in free else []
    spec = []
    if "rho_c" in free:
        spec.append(("rho_c", 0.05, 1.0))
    if "beta" in free:
        spec.append(("beta", 0.05, 1.0))
    return spec


def _fit_once(terms, model, free, fixed, prior, w_all, spec, x0, noise_at=None, cache=None):
    """Best outer parameters (bounded) and the linear coefficients at them.

    noise_at(outer) → per-row noise products for the errors-in-variables correction, or None;
    `cache` (a dict) keeps design matrices between calls (the bootstrap re-uses them).
    """
    cache = {} if cache is None else cache
    def at(xo, noise=None):
        outer = {n: float(v) for (n, _, _), v in zip(spec, xo)}
        key = tuple(sorted(outer.items()))
        if key not in cache:
            if len(cache) > 64:
                cache.clear()
            cache[key] = _system(terms, model, free, outer, fixed)
        A, y, ph = cache[key]
        th, M, s, rss, tss, corr = _solve(A, y, w_all, prior, noise)
        return outer, th, M, s, rss, tss, A, y, corr

    ok = True
    xo = np.asarray(x0, float)
    if spec:
        lo = np.array([s[1] for s in spec])
        hi = np.array([s[2] for s in spec])
        n0 = noise_at({n: float(v) for (n, _, _), v in zip(spec, np.clip(xo, lo, hi))}) if noise_at else None
        res = optimize.minimize(lambda v: at(v, n0)[4], np.clip(xo, lo, hi), method="L-BFGS-B",
                                bounds=list(zip(lo, hi)), options={"maxiter": 200})
        xo, ok = res.x, bool(res.success)
    noise = noise_at({n: float(v) for (n, _, _), v in zip(spec, xo)}) if noise_at else None
    return at(xo, noise) + (ok, noise)


def pressure_density_fit(fs, floor: float) -> dict | None:
    """T and b of P = Tρ/(1 − bρ) straight from the measured pressure (DEM fields only).

    Uses the phase-resolved kinetic pressure p_kin (plus the contact pressure p_c when the
    fields have it) against ρ, cells with ρ ≥ floor: P(1 − bρ) = Tρ is linear in (T, b),
    P = Tρ + b ρP. Also reports the mass-weighted granular temperature ⟨T_g⟩. Returns None
    when the fields carry no pressure (continuum solutions).
    """
    g = fs.groups.get("phase", {})
    if "p_kin" not in g or "rho" not in g:
        return None
    rho = np.asarray(g["rho"], float)
    P = np.asarray(g["p_kin"], float) + (np.asarray(g["p_c"], float) if "p_c" in g else 0.0)
    ok = np.isfinite(rho) & np.isfinite(P) & (rho >= floor)
    if ok.sum() < 4:
        return None
    r, p = rho[ok], P[ok]
    out = {"pressure": "p_kin + p_c" if "p_c" in g else "p_kin (no contact stress in the fields)"}
    T0 = float(np.sum(p * r) / np.sum(r * r))
    out["T_ideal"] = T0  # b = 0
    X = np.stack([r, r * p], axis=1)
    coef, *_ = np.linalg.lstsq(X, p, rcond=None)
    out["T"], out["b"] = float(coef[0]), float(coef[1])
    resid = p - X @ coef
    out["rel_rms_residual"] = float(np.sqrt(np.mean(resid**2)) / np.sqrt(np.mean(p**2)))
    if "T_g" in g:
        tg = np.asarray(g["T_g"], float)
        m = ok & np.isfinite(tg)
        out["T_g_mass_weighted"] = float(np.sum(tg[m] * rho[m]) / np.sum(rho[m])) if m.any() else None
    return out


def fit_equation(fs, case: dict, model: str, free: tuple[str, ...], *, n_boot: int = N_BOOT,
                 n_noise: int = N_NOISE, seed: int = 0) -> MethodResult:
    """Method 1 on a field file: values, covariance and bootstrap errors, misfit, wall time."""
    t0, c0 = time.perf_counter(), time.process_time()
    pd: PhaseData = phase_data(fs, case)
    terms = momentum_terms(pd)
    n_cells = int(terms.mask.sum())
    names = _linear_names(model, free)
    if n_cells < 4 * len(free):
        raise InputError(f"{fs.path}: only {n_cells} usable (interior, dense) cell-phases for the equation fit; "
                         f"need at least {4 * len(free)}")
    fixed = {n: case_value(case, n) for n in ("chi", "b", "tau", "rho_c", "beta") if n not in free}
    prior = _prior(model, names, case)
    sig = row_sigma(pd, terms)
    m = terms.mask
    if sig is None:
        w = np.ones(2 * n_cells)
        weighting = "uniform"
    else:
        s = np.concatenate([sig["x"][m], sig["z"][m]])
        floor = max(np.median(s[s > 0]) * 1e-2, 1e-300) if np.any(s > 0) else 1.0
        w = 1.0 / np.maximum(s, floor)
        weighting = "1/sigma from field error bars"
    spec = _outer_spec(model, free, float(np.nanmax(pd.rho)))
    x0 = np.array([case_value(case, n) for n, _, _ in spec])
    nph = pd.phase.size
    noise = field_noise(pd)
    noise_at = None
    if noise is not None and n_noise > 0:
        def noise_at(outer):
            return _noise_products(pd, terms, model, free, outer, fixed, noise, n_noise, seed + 1)
    systems: dict = {}
    full = _fit_once(terms, model, free, fixed, prior, w, spec, x0, noise_at, systems)
    outer, th, M, sc, rss, tss, A, y, corrected, ok_outer, noise_best = full
    dof = max(A.shape[0] - len(th) - len(spec), 1)
    s2 = rss / dof
    cov_u = s2 * np.linalg.inv(M)
    cov = cov_u / np.outer(sc, sc)
    values = _physical(model, names, th, outer, fixed)
    # delta method to the physical parameters
    se_lin = dict(zip(names, np.sqrt(np.clip(np.diag(cov), 0, None))))
    stderr = {}
    d = dict(zip(names, th))
    if model == "A":
        stderr["T"] = se_lin["T"]
        stderr["R"] = se_lin["inv_R"] / d["inv_R"] ** 2 if d["inv_R"] else np.inf
        if "chiR" in d:
            i, j = names.index("chiR"), names.index("inv_R")
            g = np.zeros(len(names))
            g[i], g[j] = 1 / d["inv_R"], -d["chiR"] / d["inv_R"] ** 2
            stderr["chi"] = float(np.sqrt(max(g @ cov @ g, 0)))
    else:
        stderr["c0_sq"], stderr["mu"] = se_lin["c0_sq"], se_lin["mu"]
        if "inv_tau" in d:
            stderr["tau"] = se_lin["inv_tau"] / d["inv_tau"] ** 2 if d["inv_tau"] else np.inf
    # bootstrap over phase bins
    rng = np.random.default_rng(seed)
    boots = {n: [] for n in values}
    xo_best = np.array([outer[n] for n, _, _ in spec])
    for _ in range(n_boot):
        pick = rng.integers(0, nph, nph)
        counts = np.bincount(pick, minlength=nph)
        wb = w * np.sqrt(np.concatenate([counts[np.nonzero(m)[0]]] * 2))
        r = _fit_once(terms, model, free, fixed, prior, wb, spec, xo_best,
                      (lambda _o: noise_best) if noise_best is not None else None, systems)
        pb = _physical(model, names, r[1], r[0], fixed)
        for n in boots:
            boots[n].append(pb[n])
    stderr_boot = {n: float(np.std(v, ddof=1)) for n, v in boots.items() if len(v) > 1}
    for n, _, _ in spec:
        stderr.setdefault(n, stderr_boot.get(n, np.nan))
    problems = []
    if not ok_outer:
        problems.append("outer minimisation over " + ",".join(n for n, _, _ in spec) + " did not converge")
    for n, v in values.items():
        if not np.isfinite(v) or v <= 0 and n not in ("chi", "b"):
            problems.append(f"{n} = {v:.4g} outside its physical range")
        se = max(stderr.get(n, 0) or 0, stderr_boot.get(n, 0) or 0)
        if np.isfinite(v) and v != 0 and se > abs(v):
            problems.append(f"{n} not determined by the data (error {se:.3g} > |value|)")
    colnorm = np.linalg.norm(A * w[:, None], axis=0)
    for n, cn in zip(names, colnorm):
        if cn <= 1e-9 * colnorm.max():
            problems.append(f"{n} not determined: its term vanishes in these fields")
    if noise_best is not None and not corrected:
        problems.append("field noise dominates a term; errors-in-variables correction not applicable")
    cond = float(np.linalg.cond(M))
    if cond > 1e10:
        problems.append(f"normal matrix ill-conditioned (cond {cond:.2g})")
    converged = not problems
    return MethodResult(
        method="equation", model=model, values={n: float(v) for n, v in values.items()},
        stderr={n: float(v) for n, v in stderr.items()}, stderr_bootstrap=stderr_boot,
        fixed=fixed, misfit=float(np.sqrt(rss / tss)) if tss > 0 else float("nan"),
        misfit_definition="relative weighted residual of the momentum equations, ||W(A theta - y)|| / ||W y||",
        n_data=int(A.shape[0]), wall_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0, converged=converged,
        message="; ".join(problems) or "ok",
        extra={"weighting": weighting, "cond": cond, "n_boot": n_boot, "n_phase_bins": int(nph),
               "chi2_per_dof": float(s2) if weighting != "uniform" else None,
               "bootstrap": "phase bins resampled with replacement",
               "pressure_density": pressure_density_fit(fs, pd.floor) if model == "A" else None,
               "noise_correction": bool(corrected), "noise_draws": int(n_noise) if noise_best is not None else 0})
