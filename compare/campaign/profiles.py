"""The convection's shape as experiments measured it: a thin downflow layer at each side wall and
an upflow in the middle that decays with depth below the free surface, roughly exponentially
(Knight, Jaeger & Nagel, PRL 70, 3728, 1993; Ehrichs et al., Science 267, 1632, 1995).

From one fields.h5 (cycle means): the wall layer's width (distance from each wall to where the
bed-averaged vertical mass flux changes sign, in grain diameters), and the decay length λ of
the central upflow, v_z(depth) ∝ exp(−depth/λ), from a weighted fit of ln v_z over the rows
where the upflow exceeds twice its standard error.
"""
from __future__ import annotations

import math

import numpy as np

from granconv.fields import velocity

MIN_ROWS = 3


def _row_mean(a: np.ndarray) -> np.ndarray:
    """Mean of the finite entries of each row (NaN for a row with none), without warnings."""
    n = np.isfinite(a).sum(axis=1)
    return np.where(n > 0, np.nansum(a, axis=1) / np.maximum(n, 1), np.nan)


def _crossing(x: np.ndarray, f: np.ndarray) -> float | None:
    """First x where f changes sign (linear interpolation); None if it never does."""
    s = np.sign(f)
    for i in range(len(f) - 1):
        if s[i] != 0 and s[i + 1] != 0 and s[i] != s[i + 1]:
            return float(x[i] + (x[i + 1] - x[i]) * f[i] / (f[i] - f[i + 1]))
    return None


def wall_layer(fs, bed_height: float) -> dict:
    """Width of the downflow layer at each wall: bed-averaged j_z(x) from the wall to its first sign change."""
    g = fs.grid
    jz = fs.get("cycle_mean", "jz")
    rows = g.z <= bed_height
    prof = _row_mean(jz[rows].T)
    half = g.nx // 2
    left = _crossing(g.x[:half], prof[:half])
    right = _crossing((g.width - g.x[half:])[::-1], prof[half:][::-1])
    down = [w for w, p in ((left, prof[0]), (right, prof[-1])) if w is not None and p < 0]
    return {"wall_layer": float(np.mean(down)) if down else None, "wall_layers_found": len(down)}


def centre_decay(fs, bed_height: float, floor: float) -> dict:
    """Decay length of the central upflow below the surface, with its standard error."""
    g = fs.grid
    rho, jz = fs.get("cycle_mean", "rho"), fs.get("cycle_mean", "jz")
    err = fs.get("cycle_mean", "jz_stderr") if fs.has("cycle_mean", "jz_stderr") else None
    cols = np.abs(g.x - 0.5 * g.width) <= g.width / 6
    vz = velocity(rho, jz, floor)[:, cols]
    v = _row_mean(vz)
    if err is None:
        return {"centre_decay": None, "centre_decay_err": None}
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.sqrt(_row_mean(np.where(rho[:, cols] >= floor, err[:, cols] / np.maximum(rho[:, cols], floor), np.nan) ** 2)
                    / cols.sum())
    ok = np.isfinite(v) & np.isfinite(e) & (v > 2 * e) & (g.z <= bed_height)
    if ok.sum() < MIN_ROWS:
        return {"centre_decay": None, "centre_decay_err": None}
    depth, y, w = bed_height - g.z[ok], np.log(v[ok]), v[ok] / e[ok]   # σ(ln v) = e / v
    A = np.vstack([np.ones_like(depth), -depth]).T
    coef, *_ = np.linalg.lstsq(A * w[:, None], y * w, rcond=None)
    cov = np.linalg.inv((A * w[:, None]).T @ (A * w[:, None]))
    k, k_err = coef[1], math.sqrt(cov[1, 1])
    if k <= 2 * k_err:  # no decay resolved (flat or growing with depth)
        return {"centre_decay": None, "centre_decay_err": None, "centre_growth_rate": float(k)}
    return {"centre_decay": float(1 / k), "centre_decay_err": float(k_err / k ** 2)}


def flow_profile(fs, bed_height: float, floor: float, grain_diameter: float) -> dict:
    """Wall-layer width (in grain diameters and as a fraction of the box width) and central decay length."""
    wl, cd = wall_layer(fs, bed_height), centre_decay(fs, bed_height, floor)
    scale = lambda v: None if v is None else v / grain_diameter  # noqa: E731
    return {"wall_layer_over_d": scale(wl["wall_layer"]), "wall_layers_found": wl["wall_layers_found"],
            "wall_layer_over_width": None if wl["wall_layer"] is None else wl["wall_layer"] / fs.grid.width,
            "centre_decay_over_d": scale(cd["centre_decay"]), "centre_decay_over_d_err": scale(cd["centre_decay_err"])}
