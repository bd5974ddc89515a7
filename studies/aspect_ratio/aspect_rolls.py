"""Roll measurements on a cycle-averaged stream function (aspect-ratio studies of models A and B).

A roll is a local extremum of ψ (granconv.fields.stream_function of the cycle-mean mass
flux; ψ = 0 on the walls, a maximum is counter-clockwise) with |ψ| at least `frac` of
max|ψ|. Its centre is refined to sub-cell accuracy by a parabola through the extremum
and its neighbours in x and in z. For each roll: position, height as a fraction of the
box height, distance to the nearest side wall, sense and strength; for the whole
field: circulation max|ψ|, the |ψ|-weighted mean height, the share of |ψ| in the top
half, and how much circulation lives in the bulk (further than one box height H from
both side walls) compared with the side-wall regions.
"""
from __future__ import annotations

import numpy as np


def _refine(f_m, f_0, f_p):
    """Offset (in cells, |·| ≤ 0.5) of the vertex of the parabola through three samples."""
    den = f_m - 2.0 * f_0 + f_p
    if den == 0.0:
        return 0.0
    return float(np.clip(0.5 * (f_m - f_p) / den, -0.5, 0.5))


def find_rolls(psi: np.ndarray, grid, frac: float = 0.05) -> list[dict]:
    """Local extrema of ψ with |ψ| ≥ frac·max|ψ|, strongest first."""
    psi = np.asarray(psi, float)
    nz, nx = psi.shape
    top = float(np.max(np.abs(psi)))
    if top == 0.0:
        return []
    P = np.pad(psi, 1)  # ψ = 0 on the walls
    rolls = []
    for sgn in (1.0, -1.0):
        S = sgn * P
        c = S[1:-1, 1:-1]
        is_ext = c > 0
        for dk in (-1, 0, 1):
            for di in (-1, 0, 1):
                if dk == 0 and di == 0:
                    continue
                is_ext &= c >= S[1 + dk:nz + 1 + dk, 1 + di:nx + 1 + di]
        for k, i in zip(*np.nonzero(is_ext & (c >= frac * top))):
            ox = _refine(S[k + 1, i], S[k + 1, i + 1], S[k + 1, i + 2])
            oz = _refine(S[k, i + 1], S[k + 1, i + 1], S[k + 2, i + 1])
            x = (i + 0.5 + ox) * grid.dx
            z = (k + 0.5 + oz) * grid.dz
            wall = min(x, grid.width - x)
            rolls.append({"x": x, "z": z, "z_frac": z / grid.height, "x_frac": x / grid.width,
                          "wall_dist": wall, "wall_dist_frac_H": wall / grid.height,
                          "sense": "ccw" if sgn > 0 else "cw", "psi": float(psi[k, i]),
                          "strength": float(abs(psi[k, i]))})
    rolls.sort(key=lambda r: -r["strength"])
    return rolls


def roll_metrics(psi: np.ndarray, grid, frac: float = 0.05) -> dict:
    """Summary numbers of one cycle-averaged ψ field (see module docstring)."""
    psi = np.asarray(psi, float)
    a = np.abs(psi)
    Z = np.broadcast_to(grid.z[:, None], psi.shape)
    X = np.broadcast_to(grid.x[None, :], psi.shape)
    wall = np.minimum(X, grid.width - X)
    tot = float(a.sum()) or 1e-300
    rolls = find_rolls(psi, grid, frac)
    bulk = wall > grid.height
    out = {
        "circulation": float(a.max()),
        "n_rolls": len(rolls),
        "n_ccw": sum(r["sense"] == "ccw" for r in rolls),
        "n_cw": sum(r["sense"] == "cw" for r in rolls),
        "psi_weighted_height_frac": float((Z * a).sum() / tot / grid.height),
        "psi_share_top_half": float(a[Z > 0.5 * grid.height].sum() / tot),
        "psi_weighted_wall_dist_frac_H": float((wall * a).sum() / tot / grid.height),
        "strongest_height_frac": rolls[0]["z_frac"] if rolls else float("nan"),
        "strongest_wall_dist_frac_H": rolls[0]["wall_dist_frac_H"] if rolls else float("nan"),
        "highest_roll_height_frac": max((r["z_frac"] for r in rolls), default=float("nan")),
        "lowest_roll_height_frac": min((r["z_frac"] for r in rolls), default=float("nan")),
        # bulk: further than one box height from both side walls (exists only for W > 2H)
        "bulk_max_psi_ratio": float(a[bulk].max() / a.max()) if bulk.any() and a.max() > 0 else float("nan"),
        "bulk_rolls": sum(r["wall_dist"] > grid.height for r in rolls),
        "rolls": rolls,
    }
    return out
