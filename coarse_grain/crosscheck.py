"""`granconv cg` against LIGGGHTS's own `fix ave/euler` cell averages on the same run.

Both sides are reduced to the same quantity before they are compared: per phase bin, the
Favre (mass-weighted) mean over the cycles the coarse-graining used, averaged over each
LIGGGHTS cell's x–z footprint. The coarse-grained side averages its cells' jx, jz, ρ over the
footprint (overlap-weighted) and divides; the LIGGGHTS side weights each frame's cell velocity
by its volume fraction. LIGGGHTS bins grains by centre into cells laid over the whole domain,
not aligned with the walls; since no centre comes within a radius of a wall, a cell ending
within a radius of a wall (or beyond it) stands for the strip up to the wall, and its footprint
is snapped to the wall (`effective_footprint`). Only cells with at least half their width in the
box, and a mean solid fraction above `min_phi` (the bed, not the dilute spray above it), are
judged; `margin` keeps a further distance from the walls. Each difference is stated in units of the combined standard error of
the two cycle means (cycle-to-cycle scatter; the two estimates come from the same grains, so
this error bar is conservative for their difference).
"""
from __future__ import annotations

import math

import numpy as np

from granconv.artifacts import open_artifact
from granconv.errors import InputError
from granconv.fields import read_fields

from coarse_grain.schedule import phase_bins_of

MIN_PHI = 0.2


def overlap_weights(centres: np.ndarray, spacing: float, lo: float, hi: float) -> np.ndarray:
    """Length of [lo, hi] covered by each grid cell of the given centres and spacing."""
    a = np.maximum(centres - spacing / 2, lo)
    b = np.minimum(centres + spacing / 2, hi)
    return np.clip(b - a, 0.0, None)


def footprint_average(field: np.ndarray, grid, box: tuple[float, float, float, float]) -> np.ndarray:
    """Overlap-weighted average of `field[..., z, x]` over the rectangle box = (x0, x1, z0, z1)."""
    wx = overlap_weights(grid.x, grid.dx, box[0], box[1])
    wz = overlap_weights(grid.z, grid.dz, box[2], box[3])
    w = np.outer(wz, wx)
    return np.tensordot(field, w, axes=([-2, -1], [0, 1])) / w.sum()


def euler_phase_means(particles, cycles: tuple[int, int], n_bins: int) -> dict:
    """Per phase bin: cycle means and standard errors of phi, phi*vx, phi*vz, pressure (LIGGGHTS side)."""
    with open_artifact(particles, "particles") as f:
        if "observables/liggghts_euler" not in f:
            raise InputError(f"particles {particles}: no /observables/liggghts_euler "
                             "(run the DEM case with run.euler_check = true)")
        g = f["observables/liggghts_euler"]
        data = {k: g[k][()] for k in ("phi", "vx", "vz", "pressure")}
        xc, zc, size = g["x"][()], g["z"][()], g.attrs["cell_size"]
        cycle = f["observables/cycle/value"][()]
        phase = f["observables/phase/value"][()]
    use = (cycle >= cycles[0]) & (cycle <= cycles[1])
    bins = phase_bins_of(phase[use], n_bins)
    cyc = cycle[use] - cycles[0]
    n_cyc = cycles[1] - cycles[0] + 1
    phi = data["phi"][use]
    q = {"phi": phi, "jx": phi * np.nan_to_num(data["vx"][use]), "jz": phi * np.nan_to_num(data["vz"][use]),
         "pressure": data["pressure"][use]}
    per_cycle = {k: np.zeros((n_cyc, n_bins) + phi.shape[1:]) for k in q}
    counts = np.zeros((n_cyc, n_bins))
    np.add.at(counts, (cyc, bins), 1.0)
    for k, v in q.items():
        np.add.at(per_cycle[k], (cyc, bins), v)
        per_cycle[k] /= np.maximum(counts, 1)[:, :, None, None]
    return {"per_cycle": per_cycle, "x": xc, "z": zc, "dx": float(size[0]), "dz": float(size[2])}


def effective_footprint(lo: float, hi: float, wall_hi: float, r: float) -> tuple[float, float] | None:
    """The part of [lo, hi] that a grain-centre bin stands for, or None if it holds (almost) no centres.

    No grain centre comes closer than a radius r to a wall, so a LIGGGHTS cell that ends within r
    of a wall (or beyond it) holds the grains of the whole strip up to that wall: its footprint is
    snapped to the wall. Cells with less than half their width inside [r, wall − r] are dropped.
    """
    inside = min(hi, wall_hi - r) - max(lo, r)
    if inside < 0.5 * (hi - lo):
        return None
    a = 0.0 if lo <= r else lo
    b = wall_hi if hi >= wall_hi - r else hi
    return a, b


def interior_cells(eu: dict, width: float, height: float, radius: float, margin: float = 0.0) -> dict:
    """(iz, ix) → effective x–z footprint (x0, x1, z0, z1) of the LIGGGHTS cells inside the box."""
    out = {}
    for iz, z in enumerate(eu["z"]):
        fz = effective_footprint(z - eu["dz"] / 2, z + eu["dz"] / 2, height, radius)
        for ix, x in enumerate(eu["x"]):
            fx = effective_footprint(x - eu["dx"] / 2, x + eu["dx"] / 2, width, radius)
            if fx and fz and min(fx[0], width - fx[1], fz[0]) >= margin:
                out[(iz, ix)] = (*fx, *fz)
    return out


def _liggghts_favre(pc: dict, num: str, axis=0) -> tuple[np.ndarray, np.ndarray]:
    """Favre mean num/phi over cycles (axis 0) and its standard error from the per-cycle residuals."""
    phi, j = pc["phi"], pc[num]
    n = phi.shape[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        v = j.mean(0) / phi.mean(0)
        resid = j - v * phi
        se = resid.std(0, ddof=1) / math.sqrt(n) / phi.mean(0)
    return v, se


def _cg_footprints(fs, cells: dict, names) -> dict:
    """Footprint averages of the coarse-grained phase (and cycle-mean) fields for every judged cell."""
    out = {}
    for group in ("phase", "cycle_mean"):
        src = fs.groups[group]
        for name in names:
            vals, errs = [], []
            for box in cells.values():
                vals.append(footprint_average(src[name], fs.grid, box))
                errs.append(footprint_average(src[name + "_stderr"], fs.grid, box))
            out[(group, name)] = (np.stack(vals, -1), np.stack(errs, -1))
    return out


def _agreement(a, a_err, b, b_err) -> dict:
    """How two estimates of one quantity agree: z-scores of the difference and the relative rms."""
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    err = np.hypot(np.asarray(a_err, float).ravel(), np.asarray(b_err, float).ravel())
    ok = np.isfinite(a) & np.isfinite(b) & np.isfinite(err) & (err > 0)
    if not ok.any():
        return {"n": 0}
    z = (a[ok] - b[ok]) / err[ok]
    rms_signal = float(np.sqrt(np.mean(b[ok] ** 2)))
    return {"n": int(ok.sum()), "median_abs_z": float(np.median(np.abs(z))), "max_abs_z": float(np.max(np.abs(z))),
            "fraction_within_2sigma": float(np.mean(np.abs(z) < 2)), "mean_z": float(np.mean(z)),
            "rms_difference": float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2))), "rms_signal": rms_signal,
            "rms_difference_over_signal": float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2)) / rms_signal)
            if rms_signal > 0 else math.nan}


def crosscheck(particles, fields, *, min_phi: float = MIN_PHI, margin: float = 0.0) -> dict:
    """Compare fields.h5 with the LIGGGHTS euler cells of the same run; a JSON-ready summary."""
    fs = read_fields(fields, "fields")
    a = fs.attrs
    cycles = (int(a["cycles_used_first"]), int(a["cycles_used_last"]))
    n_bins = len(fs.get("phase", "phase"))
    eu = euler_phase_means(particles, cycles, n_bins)
    radius = 0.55 * float(a["grain_diameter"])    # the largest grains of a ±10 % spread
    cells = interior_cells(eu, fs.grid.width, fs.grid.height, radius, margin)
    pc = eu["per_cycle"]
    phi_mean = pc["phi"].mean((0, 1))
    cells = {c: box for c, box in cells.items() if phi_mean[c] >= min_phi}
    if not cells:
        raise InputError(f"fields {fields}: no LIGGGHTS euler cell lies inside the bed, {margin:.3g} from the "
                         f"walls with solid fraction >= {min_phi}; allowed: a bed several cells wide and deep")
    iz, ix = np.array(list(cells)).T
    cg = _cg_footprints(fs, cells, ("rho", "jx", "jz"))
    result = {"cells": len(cells), "cycles": list(cycles), "phase_bins": n_bins,
              "cell_size": [eu["dx"], eu["dz"]], "margin": margin, "min_phi": min_phi}
    at_wall = np.array([box[0] == 0 or box[1] == fs.grid.width or box[2] == 0 for box in cells.values()])
    result["cells_at_a_wall"] = int(at_wall.sum())
    # a snapped cell's grains are spread over its effective footprint, not LIGGGHTS's cell volume
    area = np.array([(b[1] - b[0]) * (b[3] - b[2]) for b in cells.values()])
    scale = eu["dx"] * eu["dz"] / area
    for subset, keep in (("", np.ones_like(at_wall)), ("interior:", ~at_wall), ("wall:", at_wall)):
        if keep.any():
            result.update({subset + k: v for k, v in _judge(pc, cg, iz[keep], ix[keep], keep, scale[keep]).items()})
    return result


def _judge(pc: dict, cg: dict, iz, ix, keep, scale) -> dict:
    """Agreement of ρ, vx, vz per phase bin and in the cycle mean, for the cells selected by `keep`."""
    out = {}
    for group in ("phase", "cycle_mean"):
        lg = pc if group == "phase" else {k: v.mean(1, keepdims=True) for k, v in pc.items()}
        rho, rho_e = (a[..., keep] for a in cg[(group, "rho")])
        sel = (slice(None), slice(None), iz, ix)
        phi = lg["phi"][sel]
        phi_fp = phi * scale
        out[f"{group}/rho"] = _agreement(rho, rho_e, phi_fp.mean(0), phi_fp.std(0, ddof=1) / math.sqrt(len(phi)))
        for comp in ("x", "z"):
            j, j_e = (a[..., keep] for a in cg[(group, "j" + comp)])
            v_cg, v_cg_err = j / rho, j_e / rho
            v_lg, v_lg_err = _liggghts_favre({"phi": phi, "j": lg["j" + comp][sel]}, "j")
            if group == "cycle_mean":
                v_cg, v_cg_err = v_cg[None], v_cg_err[None]
            out[f"{group}/v{comp}"] = _agreement(v_cg, v_cg_err, v_lg, v_lg_err)
    return out
