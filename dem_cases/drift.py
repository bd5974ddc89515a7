"""Crude mean-flow estimate from particles.h5: displacements at equal phase one cycle apart.

The bed oscillates at ~Γ g/ω against a mean flow ~100× smaller, so averaging instantaneous
velocities is hopeless; x_i(k + P) − x_i(k) (same phase, one cycle later) removes the
oscillation. Binned on a coarse grid (x, z) at the start position; for the DEM stage's own
checks and benchmarks (coarse_grain does the real fields).
"""
from __future__ import annotations

import numpy as np

from granconv.artifacts import open_artifact


def load(path):
    with open_artifact(path, "particles") as f:
        pos = f["particles/all/position/value"][:]
        cyc = f["observables/cycle/value"][:]
        P = int(f.attrs["phases_per_cycle"])
        box = f["particles/all/box"]
        edges = box.attrs["edges"] if "edges" in box.attrs else box["edges/value"][0]  # older files: the attribute
        rad = f["particles/all/radius"][:]
    return pos, cyc, P, edges, rad


def cycle_displacements(pos: np.ndarray, cyc: np.ndarray, P: int, skip_cycles: int = 0):
    """(start positions, displacement per cycle) pairs for every frame k with k+P in range."""
    k = np.nonzero(cyc >= skip_cycles)[0]
    k = k[k + P < len(pos)]
    return pos[k], pos[k + P] - pos[k]


def binned_drift(path, nx: int = 6, nz: int = 4, skip_cycles: int = 5) -> dict:
    """Mean displacement per cycle (paper lengths) in nx × nz bins of the start position."""
    pos, cyc, P, edges, rad = load(path)
    x0, dx = cycle_displacements(pos, cyc, P, skip_cycles)
    W = edges[0]
    H = float(np.quantile(pos[..., 2], 0.99)) + float(rad.max())  # bed top, not the lid
    ix = np.clip((x0[..., 0] / W * nx).astype(int), 0, nx - 1).ravel()
    iz = np.clip((x0[..., 2] / H * nz).astype(int), 0, nz - 1).ravel()
    out = np.full((2, nz, nx), np.nan)
    cnt = np.zeros((nz, nx))
    np.add.at(cnt, (iz, ix), 1)
    for c, comp in enumerate((0, 2)):
        s = np.zeros((nz, nx))
        np.add.at(s, (iz, ix), dx[..., comp].ravel())
        with np.errstate(invalid="ignore"):
            out[c] = s / cnt
    return {"ux": out[0], "uz": out[1], "count": cnt, "width": W, "bed_height": H}


def wall_drift(path, band_d: float = 3.0, skip_cycles: int = 5) -> dict:
    """Mean vertical displacement per cycle near the side walls (within band_d diameters) and inside.

    Also returns the standard error from the spread of per-cycle means (cycles are the
    independent-ish samples), so a test can ask for a drift beyond noise.
    """
    pos, cyc, P, edges, rad = load(path)
    d = 2 * float(np.mean(rad))
    W = edges[0]
    x0, dx = cycle_displacements(pos, cyc, P, skip_cycles)
    res = {}
    wall = (x0[..., 0] < band_d * d) | (x0[..., 0] > W - band_d * d)
    inner = np.abs(x0[..., 0] - W / 2) < W / 4
    for name, m in (("wall", wall), ("interior", inner)):
        per_frame = np.array([dx[f, m[f], 2].mean() if m[f].any() else np.nan for f in range(len(dx))])
        per_frame = per_frame[np.isfinite(per_frame)]
        n = max(1, len(per_frame) // P)  # roughly independent samples: cycles
        res[name] = float(per_frame.mean())
        res[name + "_se"] = float(per_frame.std(ddof=1) / np.sqrt(n)) if len(per_frame) > 1 else float("nan")
    res["diameter"] = d
    return res
