"""Method 1, equation-based: coefficients by weighted, regularised linear least squares.

The phase-resolved fields give every term of the momentum equation (compare.fit.terms),
the template every model declaration fills (continuum.models):

    ρ(∂t v + v·∇v) − ρ a(t) = −θ_P ∇Π(ρ) + θ_ν ρ[∇²v + χ∇(∇·v)] (+ θ_χ ρ∇(∇·v)) (+ θ_τ ẑ ρ(V − v_z))

The coefficients θ enter linearly; which parameter each one is comes from the declared
roles: "pressure" (P = θ_P Π, Π the EOS at unit scale), "viscosity" / "inverse_viscosity"
(θ_ν = ν or 1/ν), "bulk_ratio" (θ_χ = νχ when χ is free), "relaxation_time" (θ_τ = 1/τ).
The parameters that enter non-linearly (no role: b of model A, ρc and β of model B) are
profiled: an outer bounded minimisation of the residual over them, with the linear solve
inside (variable projection).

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

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from granconv.errors import InputError

from continuum.models import declaration
from continuum.models.base import body_force_of

from compare.fit.common import MethodResult, case_value, parameters
from compare.fit.terms import (PhaseData, Terms, field_noise, momentum_terms, perturbed, phase_data,
                               relaxation_drive, row_sigma)

RIDGE = 1e-6
N_BOOT = 200
N_NOISE = 16   # Monte-Carlo draws for the errors-in-variables correction


ROLE_COLUMN = {"pressure": "pressure", "viscosity": "viscous", "inverse_viscosity": "viscous",
               "bulk_ratio": "bulk", "relaxation_time": "relaxation"}


@dataclass
class Form:
    """A model's momentum equation as linear columns: which parameter each coefficient is."""
    model: str
    decl: object
    free: tuple
    case_values: dict     # every parameter's value in the case (the fixed ones and the prior)
    gamma: float
    role: dict            # role → parameter name
    columns: list         # linear columns in order: "pressure", "viscous", "bulk", "relaxation"
    outer: list           # (name, lo, hi) of the profiled parameters

    def param(self, column: str) -> str:
        return next(self.role[r] for r, c in ROLE_COLUMN.items() if c == column and r in self.role)

    def values_at(self, outer: dict) -> dict:
        """All parameter values with the profiled ones at `outer`."""
        return {**self.case_values, **outer}


def equation_form(case: dict, model: str, free: tuple, rho_data_max: float) -> Form:
    decl = declaration(model)
    role = {p.role: n for n, p in decl.PARAMETERS.items() if p.role}
    if "pressure" not in role:
        raise InputError(f"equation fit: model {model} declares no parameter with role 'pressure'")
    columns = ["pressure"] + (["viscous"] if {"viscosity", "inverse_viscosity"} & set(role) else [])
    columns += [ROLE_COLUMN[r] for r in ("bulk_ratio", "relaxation_time") if r in role and role[r] in free]
    outer = [(n, *_outer_range(decl.PARAMETERS[n], n, rho_data_max)) for n in free if not decl.PARAMETERS[n].role]
    values = {n: case_value(case, model, n) for n in parameters(model)}
    return Form(model, decl, tuple(free), values, float(case["drive"]["gamma"]), role, columns, outer)


def _outer_range(p, name: str, rho_data_max: float) -> tuple[float, float]:
    """Search range of a profiled parameter: its declared fit_range (a pair, or a function of the
    data's largest density), else its case range."""
    rng = p.fit_range(rho_data_max) if callable(p.fit_range) else p.fit_range
    lo, hi = rng or (p.lo or 0.0, p.hi)
    return float(lo), float(hi)


def _body_force(form: Form, terms: Terms) -> dict:
    """ρ a_c(t) at every phase."""
    a = np.array([body_force_of(form.decl, float(t), form.gamma) for t in terms.phase])
    return {c: terms.rho * a[:, k][:, None, None] for k, c in enumerate(("x", "z"))}


def _columns(form: Form, terms: Terms, values: dict) -> tuple[dict, dict]:
    """Regressors per linear column and the target per component, at the given parameter values."""
    unit = {**values, form.role["pressure"]: 1.0}
    c2 = form.decl.eos(np.ascontiguousarray(terms.rho), form.decl.eos_parameters(unit))[1]
    force = _body_force(form, terms)
    bulk = form.role.get("bulk_ratio")
    chi_fixed = values[bulk] if bulk is not None and "bulk" not in form.columns else 0.0
    drive = None
    if "relaxation_time" in form.role:
        v0 = form.decl.relaxation_velocity(np.ascontiguousarray(terms.rho),
                                           form.decl.relax_parameters(values, form.gamma))
        drive = relaxation_drive(terms, v0)
    cols, target = {}, {}
    for c in ("x", "z"):
        y = terms.acc[c] - force[c]
        col = {"pressure": -c2 * terms.drho[c],
               "viscous": terms.lap[c] + chi_fixed * terms.graddiv[c],
               "bulk": terms.graddiv[c],
               "relaxation": drive if c == "z" else np.zeros_like(terms.rho)}
        if drive is not None and "relaxation" not in form.columns and c == "z":
            y = y - drive / values[form.role["relaxation_time"]]
        cols[c], target[c] = {k: col[k] for k in form.columns}, y
    return cols, target


def _system(terms: Terms, form: Form, outer: dict):
    """Design matrix A (rows: masked cells × phases × components), target y, per-row phase index."""
    m = terms.mask
    cols, target = _columns(form, terms, form.values_at(outer))
    A = np.concatenate([np.stack([cols[c][k][m] for k in form.columns], axis=1) for c in ("x", "z")])
    y = np.concatenate([target[c][m] for c in ("x", "z")])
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


def _noise_products(pd, terms, form: Form, outer, noise, n_draw, seed):
    """Per-row E[E Eᵀ], E[E e] of the design rows and targets under the fields' noise (Monte Carlo)."""
    A0, y0, _ = _system(terms, form, outer)
    EE = np.zeros(A0.shape + (A0.shape[1],))
    Ee = np.zeros(A0.shape)
    rng = np.random.default_rng(seed)
    for _ in range(n_draw):
        t = momentum_terms(perturbed(pd, noise, rng), mask=terms.mask)
        A, y, _ = _system(t, form, outer)
        E, e = A - A0, y - y0
        EE += E[:, :, None] * E[:, None, :]
        Ee += E * e[:, None]
    return EE / n_draw, Ee / n_draw


def _inverse(x: float) -> float:
    return 1.0 / x if x != 0 else math.inf


def _physical(form: Form, theta, outer: dict) -> dict:
    """Parameter values from the linear coefficients (by role) and the profiled parameters."""
    d = dict(zip(form.columns, theta))
    out = {form.role["pressure"]: d["pressure"]}
    if "viscous" in d:
        inverse = "inverse_viscosity" in form.role
        out[form.param("viscous")] = _inverse(d["viscous"]) if inverse else d["viscous"]
    if "bulk" in d:
        out[form.role["bulk_ratio"]] = d["bulk"] / d["viscous"] if d["viscous"] else math.inf
    if "relaxation" in d:
        out[form.role["relaxation_time"]] = _inverse(d["relaxation"])
    out.update(outer)
    return out


def _stderr(form: Form, theta, cov) -> dict:
    """Standard errors of the parameters from the coefficients' covariance (delta method)."""
    d = dict(zip(form.columns, theta))
    se = dict(zip(form.columns, np.sqrt(np.clip(np.diag(cov), 0, None))))
    out = {form.role["pressure"]: se["pressure"]}
    if "viscous" in d:
        inverse = "inverse_viscosity" in form.role
        out[form.param("viscous")] = ((se["viscous"] / d["viscous"] ** 2 if d["viscous"] else math.inf)
                                      if inverse else se["viscous"])
    if "bulk" in d:
        i, j = form.columns.index("bulk"), form.columns.index("viscous")
        g = np.zeros(len(form.columns))
        g[i], g[j] = 1 / d["viscous"], -d["bulk"] / d["viscous"] ** 2
        out[form.role["bulk_ratio"]] = float(np.sqrt(max(g @ cov @ g, 0)))
    if "relaxation" in d:
        out[form.role["relaxation_time"]] = se["relaxation"] / d["relaxation"] ** 2 if d["relaxation"] else math.inf
    return out


def _prior(form: Form) -> np.ndarray:
    """The coefficients at the case's parameter values (what the ridge pulls towards)."""
    v, role = form.case_values, form.role
    nu, chi = (float(x) for x in form.decl.viscosity(v))
    prior = {"pressure": v[role["pressure"]], "viscous": nu, "bulk": nu * chi,
             "relaxation": _inverse(v[role["relaxation_time"]]) if "relaxation_time" in role else 0.0}
    return np.array([prior[c] for c in form.columns])


def _fit_once(terms, form: Form, prior, w_all, x0, noise_at=None, cache=None):
    """Best outer parameters (bounded) and the linear coefficients at them.

    noise_at(outer) → per-row noise products for the errors-in-variables correction, or None;
    `cache` (a dict) keeps design matrices between calls (the bootstrap re-uses them).
    """
    cache = {} if cache is None else cache
    spec = form.outer

    def at(xo, noise=None):
        outer = {n: float(v) for (n, _, _), v in zip(spec, xo)}
        key = tuple(sorted(outer.items()))
        if key not in cache:
            if len(cache) > 64:
                cache.clear()
            cache[key] = _system(terms, form, outer)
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


def _row_weights(pd: PhaseData, terms: Terms, n_cells: int) -> tuple[np.ndarray, str]:
    """1/σ of each row from the field error bars (floored), or uniform weights without them."""
    sig = row_sigma(pd, terms)
    if sig is None:
        return np.ones(2 * n_cells), "uniform"
    m = terms.mask
    s = np.concatenate([sig["x"][m], sig["z"][m]])
    floor = max(np.median(s[s > 0]) * 1e-2, 1e-300) if np.any(s > 0) else 1.0
    return 1.0 / np.maximum(s, floor), "1/sigma from field error bars"


def _bootstrap(terms, form: Form, prior, w, best, noise_best, n_boot: int, seed: int, systems: dict) -> dict:
    """Standard deviation of each parameter over phase-bin resamples (outer parameters re-optimised)."""
    rng = np.random.default_rng(seed)
    m, nph = terms.mask, terms.phase.size
    outer, values = best
    boots = {n: [] for n in values}
    xo_best = np.array([outer[n] for n, _, _ in form.outer])
    for _ in range(n_boot):
        counts = np.bincount(rng.integers(0, nph, nph), minlength=nph)
        wb = w * np.sqrt(np.concatenate([counts[np.nonzero(m)[0]]] * 2))
        r = _fit_once(terms, form, prior, wb, xo_best, (lambda _o: noise_best) if noise_best is not None else None,
                      systems)
        pb = _physical(form, r[1], r[0])
        for n in boots:
            boots[n].append(pb[n])
    return {n: float(np.std(v, ddof=1)) for n, v in boots.items() if len(v) > 1}


def _problems(form: Form, values, stderr, stderr_boot, A, w, M, ok_outer, noise_best, corrected) -> list[str]:
    """Why the fit should not be trusted (empty: converged)."""
    problems = []
    if not ok_outer:
        problems.append("outer minimisation over " + ",".join(n for n, _, _ in form.outer) + " did not converge")
    for n, v in values.items():
        declared = form.decl.PARAMETERS[n]
        if not np.isfinite(v) or not declared.contains(v):
            problems.append(f"{n} = {v:.4g} outside its declared range ({declared.range_text()})")
        se = max(stderr.get(n, 0) or 0, stderr_boot.get(n, 0) or 0)
        if np.isfinite(v) and v != 0 and se > abs(v):
            problems.append(f"{n} not determined by the data (error {se:.3g} > |value|)")
    colnorm = np.linalg.norm(A * w[:, None], axis=0)
    for c, cn in zip(form.columns, colnorm):
        if cn <= 1e-9 * colnorm.max():
            problems.append(f"{form.param(c)} not determined: its term ({c}) vanishes in these fields")
    if noise_best is not None and not corrected:
        problems.append("field noise dominates a term; errors-in-variables correction not applicable")
    cond = float(np.linalg.cond(M))
    if cond > 1e10:
        problems.append(f"normal matrix ill-conditioned (cond {cond:.2g})")
    return problems


def fit_equation(fs, case: dict, model: str, free: tuple[str, ...], *, n_boot: int = N_BOOT,
                 n_noise: int = N_NOISE, seed: int = 0) -> MethodResult:
    """Method 1 on a field file: values, covariance and bootstrap errors, misfit, wall time."""
    t0, c0 = time.perf_counter(), time.process_time()
    pd: PhaseData = phase_data(fs, case)
    terms = momentum_terms(pd)
    n_cells = int(terms.mask.sum())
    if n_cells < 4 * len(free):
        raise InputError(f"{fs.path}: only {n_cells} usable (interior, dense) cell-phases for the equation fit; "
                         f"need at least {4 * len(free)}")
    form = equation_form(case, model, tuple(free), float(np.nanmax(pd.rho)))
    fixed = {n: v for n, v in form.case_values.items() if n not in free}
    prior = _prior(form)
    w, weighting = _row_weights(pd, terms, n_cells)
    x0 = np.array([form.case_values[n] for n, _, _ in form.outer])
    noise = field_noise(pd)
    noise_at = None
    if noise is not None and n_noise > 0:
        def noise_at(outer):
            return _noise_products(pd, terms, form, outer, noise, n_noise, seed + 1)
    systems: dict = {}
    outer, th, M, sc, rss, tss, A, y, corrected, ok_outer, noise_best = _fit_once(
        terms, form, prior, w, x0, noise_at, systems)
    s2 = rss / max(A.shape[0] - len(th) - len(form.outer), 1)
    cov = s2 * np.linalg.inv(M) / np.outer(sc, sc)
    values = _physical(form, th, outer)
    stderr = _stderr(form, th, cov)
    stderr_boot = _bootstrap(terms, form, prior, w, (outer, values), noise_best, n_boot, seed, systems)
    for n, _, _ in form.outer:
        stderr.setdefault(n, stderr_boot.get(n, np.nan))
    problems = _problems(form, values, stderr, stderr_boot, A, w, M, ok_outer, noise_best, corrected)
    return MethodResult(
        method="equation", model=model, values={n: float(v) for n, v in values.items()},
        stderr={n: float(v) for n, v in stderr.items()}, stderr_bootstrap=stderr_boot,
        fixed=fixed, misfit=float(np.sqrt(rss / tss)) if tss > 0 else float("nan"),
        misfit_definition="relative weighted residual of the momentum equations, ||W(A theta - y)|| / ||W y||",
        n_data=int(A.shape[0]), wall_time_s=time.perf_counter() - t0, cpu_time_s=time.process_time() - c0,
        converged=not problems, message="; ".join(problems) or "ok",
        extra={"weighting": weighting, "cond": float(np.linalg.cond(M)), "n_boot": n_boot,
               "n_phase_bins": int(pd.phase.size), "chi2_per_dof": float(s2) if weighting != "uniform" else None,
               "bootstrap": "phase bins resampled with replacement",
               "pressure_density": pressure_density_fit(fs, pd.floor),
               "noise_correction": bool(corrected), "noise_draws": int(n_noise) if noise_best is not None else 0})
