"""Onset of convection from roll strength against Γ: S = A (Γ − Γc)^β above Γc, S0 below.

The fit is weighted least squares on the per-Γ seed means (error bars: seed-to-seed standard
errors); the errors of Γc and β come from a bootstrap over seeds (each Γ's seeds resampled with
replacement, the fit redone). A sharp onset is only claimed when the threshold model beats the
smooth alternative S = S0 + A Γ^β (no threshold) by its Akaike information criterion; otherwise
the result says there is no evidence of a sharp onset. A model solved once per bed (`fit_onset_measured`)
has one value per Γ with its own error bar (the roll finder's, from the solution's periodic residual):
the same fit, weighted by those errors, with a parametric bootstrap (each value redrawn from a normal
distribution of its error) in place of the resampling over seeds.

A threshold must be bracketed: the plateau S0 is free, so one Γ below Γc is always matched exactly by
it, and a rising curve with no plateau then gets a "threshold" just above its lowest Γ (where Γc moves
with the bottom of the data). A sharp onset is therefore claimed only with at least `PLATEAU_MIN` Γ
values below the fitted Γc; otherwise the result says the threshold is not bracketed.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import curve_fit


PLATEAU_MIN = 2  # Γ values below Γc needed to test the plateau (one is always fitted exactly by S0)


def threshold_law(g, s0, a, gc, beta):
    return s0 + a * np.clip(g - gc, 0.0, None) ** beta


def smooth_law(g, s0, a, beta):
    return s0 + a * g ** beta


def _fit(law, g, s, err, p0, bounds):
    try:
        p, _ = curve_fit(law, g, s, p0=p0, sigma=err, absolute_sigma=True, bounds=bounds, maxfev=20000)
    except (RuntimeError, ValueError):
        return None, math.inf
    chi2 = float(np.sum(((law(g, *p) - s) / err) ** 2))
    return p, chi2


def fit_onset(per_seed: dict[float, list[float]], n_boot: int = 500, seed: int = 0) -> dict:
    """per_seed: Γ → the strengths of its seeds. Returns Γc, β with bootstrap errors and the AIC test."""
    gammas = np.array(sorted(per_seed))

    def means(samples):
        s = np.array([np.mean(samples[g]) for g in gammas])
        e = np.array([np.std(samples[g], ddof=1) / math.sqrt(len(samples[g])) if len(samples[g]) > 1 else 0.0
                      for g in gammas])
        return s, e

    def resample(rng):
        return {g: list(rng.choice(per_seed[g], size=len(per_seed[g]), replace=True)) for g in gammas}

    return _fit_laws(gammas, per_seed, means, resample, n_boot, seed)


def fit_onset_measured(values: dict[float, tuple[float, float]], n_boot: int = 500, seed: int = 0) -> dict:
    """values: Γ → (strength, its error) measured once per bed. The same fit as `fit_onset`, with a
    parametric bootstrap: each strength redrawn from N(value, error) (errors floored as there)."""
    gammas = np.array(sorted(values))

    def means(samples):
        return (np.array([samples[g][0] for g in gammas], float),
                np.array([samples[g][1] or 0.0 for g in gammas], float))

    def resample(rng):
        s, e = means(values)
        e = np.maximum(e, _error_floor(s))
        return {g: (float(rng.normal(v, err)), err) for g, v, err in zip(gammas, s, e)}

    return _fit_laws(gammas, values, means, resample, n_boot, seed)


def _error_floor(s: np.ndarray) -> float:
    return max(1e-3 * float(np.max(np.abs(s))), 1e-12)


def _fit_laws(gammas, samples0, means, resample, n_boot: int, seed: int) -> dict:
    """Both laws on (Γ, strength ± error) from `means(samples)`; bootstrap over `resample(rng)`."""
    if len(gammas) < 5:
        return {"status": "too few Γ values", "n_gamma": int(len(gammas)), "gammas": [float(g) for g in gammas]}
    lo, hi = float(gammas[0]), float(gammas[-1])
    full_scan = [(g, b) for g in np.linspace(lo - 1.0, hi, 12)[:-1] for b in (0.5, 1.0, 2.0)]

    def both(samples, starts=full_scan):
        s, e = means(samples)
        e = np.maximum(e, _error_floor(s))
        pt, chi_t = None, math.inf
        for gc0, beta0 in starts:   # the threshold law has local minima: start from many (Γc, β)
            p, chi = _fit(threshold_law, gammas, s, e, [s[0], max(s[-1] - s[0], 1e-9), gc0, beta0],
                          ([-np.inf, 0, lo - 1.0, 0.1], [np.inf, np.inf, hi, 4.0]))
            if chi < chi_t:
                pt, chi_t = p, chi
        ps, chi_s = _fit(smooth_law, gammas, s, e, [s[0], max(s[-1] - s[0], 1e-9), 1.0],
                         ([-np.inf, 0, 0.1], [np.inf, np.inf, 8.0]))
        return pt, chi_t, ps, chi_s

    pt, chi_t, ps, chi_s = both(samples0)
    # resamples start from the optimum and from both ends of the range (a full scan each would cost 33x)
    boot_starts = [(float(pt[2]), float(pt[3])) if pt is not None else (0.5 * (lo + hi), 1.0),
                   (lo - 0.5, 1.0), (0.5 * (lo + hi), 1.0)]
    rng = np.random.default_rng(seed)
    boot = []
    for _ in range(n_boot):
        b, *_ = both(resample(rng), boot_starts)
        if b is not None:
            boot.append(b)
    return _summary(gammas, pt, chi_t, ps, chi_s, np.array(boot) if boot else np.zeros((0, 4)))


def _summary(gammas, pt, chi_t, ps, chi_s, boot) -> dict:
    d_aic = (chi_s + 2 * 3) - (chi_t + 2 * 4)   # > 0: the threshold law is preferred
    below = int(np.sum(gammas < pt[2])) if pt is not None else 0
    out = {"status": "ok", "n_gamma": int(len(gammas)), "gammas": gammas.tolist(),
           "chi2_threshold": chi_t, "chi2_smooth": chi_s, "delta_aic": float(d_aic),
           "plateau_points": below, "bracketed": below >= PLATEAU_MIN,
           "sharp_onset": bool(pt is not None and d_aic > 2.0 and below >= PLATEAU_MIN), "n_boot": int(len(boot))}
    if pt is not None:
        out.update({"s0": float(pt[0]), "amplitude": float(pt[1]), "gamma_c": float(pt[2]), "beta": float(pt[3])})
    if len(boot) > 10:
        for k, name in ((2, "gamma_c"), (3, "beta")):
            lo, hi = np.percentile(boot[:, k], [16, 84])
            out[f"{name}_err"] = float(np.std(boot[:, k], ddof=1))
            out[f"{name}_68"] = [float(lo), float(hi)]
    if ps is not None:
        out["smooth"] = {"s0": float(ps[0]), "amplitude": float(ps[1]), "beta": float(ps[2])}
    return out
