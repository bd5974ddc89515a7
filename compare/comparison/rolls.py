"""One roll finder for DEM fields and continuum solutions alike.

Works on a `granconv.fields.FieldSet` (fields.h5 or solution_X.h5, same layout):
the stream function ψ of the cycle-averaged mass flux (jx = ∂ψ/∂z, jz = −∂ψ/∂x,
ψ = 0 on the walls) is computed with `granconv.fields.stream_function`; its
error bar σψ comes from propagating the coarse-graining errors jx_stderr,
jz_stderr through that (linear) map by Monte Carlo, with the noise correlated over the
coarse-graining kernel (attribute kernel_std of fields.h5; independent cells otherwise). A solution
that carries `psi_stderr` (batch means of ψ over a stationary window, or the period-to-period change
of a periodic orbit; docs/formats.md) has σψ = psi_stderr directly, since its errors are correlated
over the whole box and ψ is linear in j. A roll is a local extremum of ψ that stands out of the
noise: |ψ| ≥ k σψ at the centre and a prominence (drop to the saddle that links it to a stronger
same-sign extremum) ≥ k σψ. k is family-wise: at least K_SIGMA and at least the 99th percentile,
over the Monte-Carlo noise fields, of max over the box of |ψ_noise|/σψ, so that a field of
pure noise shows no roll in 99 % of cases whatever the number of cells. Only a field with no error
bars at all falls back on |ψ| ≥ rel_floor · max|ψ|, and says so (`error_source = "none"`): its rolls
have no significance and are not to be judged.
Every rejected extremum of the strongest kind (the strongest of each sense, and any above a quarter
of max|ψ|) is listed with the reason, and `pair` says whether both rolls of the dominant pair were
found, or why the partner was not.
Sense: a maximum of ψ turns counter-clockwise (x right, z up).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from granconv.fields import FieldSet, Grid, stream_function

K_SIGMA = 3.0       # a roll must stand this many standard errors above the noise
REL_FLOOR = 0.02    # fields without error bars only: a roll must be this fraction of the strongest |ψ|
WALL_BAND = 0.08    # width fraction of the wall bands used for the wall flow direction
MIDDLE_BAND = 0.2   # width fraction of the central band


@dataclass
class Roll:
    x: float
    z: float
    sense: str            # "ccw" (ψ maximum) or "cw" (ψ minimum)
    strength: float       # |ψ| at the centre (ψ = 0 on the walls): circulating mass flux
    strength_err: float
    x_err: float
    z_err: float
    height_over_bed: float
    height_over_bed_err: float
    wall_distance: float  # distance from the centre to the nearest side wall
    wall_distance_over_width: float
    nearest_wall: str     # "left" or "right"
    significance: float   # |ψ| / σψ at the centre (inf when σψ = 0)
    in_bed: bool = True   # centre at or below the bed height (only these are compared with DEM)

    def to_dict(self) -> dict:
        return {k: _num(v) for k, v in self.__dict__.items()}


@dataclass
class RollResult:
    rolls: list[Roll]
    psi: np.ndarray
    psi_err: np.ndarray
    divergence: float
    bed_height: float
    bed_height_source: str
    width: float
    flow: dict = field(default_factory=dict)   # left_wall / middle / right_wall → {vz, err, direction}
    k_sigma: float = K_SIGMA
    noise_correlation: float = 0.0
    error_source: str = "none"                   # psi_stderr | monte_carlo | none
    rejected: list = field(default_factory=list)  # candidates that failed, with the reason
    pair: dict = field(default_factory=dict)      # {"status": both | one | none, "why": ...}

    @property
    def count(self) -> int:
        return len(self.rolls)

    def to_dict(self) -> dict:
        return {
            "count": self.count,
            "count_in_bed": sum(r.in_bed for r in self.rolls),
            "rolls": [r.to_dict() for r in self.rolls],
            "senses": "".join("+" if r.sense == "ccw" else "-" for r in self.rolls),
            "psi_max_abs": _num(float(np.max(np.abs(self.psi)))),
            "psi_err_median": _num(float(np.median(self.psi_err))),
            "relative_divergence": _num(self.divergence),
            "bed_height": _num(self.bed_height),
            "bed_height_source": self.bed_height_source,
            "width": _num(self.width),
            "k_sigma": self.k_sigma,
            "noise_correlation_std": self.noise_correlation,
            "error_source": self.error_source,
            "rejected": [{k: _num(v) for k, v in r.items()} for r in self.rejected],
            "pair": self.pair,
            "flow": self.flow,
        }


def _num(v):
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if np.isfinite(v) else None
    return v


def bed_height_from_density(rho: np.ndarray, grid: Grid) -> float:
    """Height where the laterally averaged cycle-mean density falls to half its maximum.

    Measured from the top down, so a dilute region under the bed after lift-off does not count;
    a box filled to the lid (continuum with a lid) returns the box height.
    """
    prof = np.nanmean(rho, axis=1)
    half = 0.5 * np.nanmax(prof)
    above = np.nonzero(prof >= half)[0]
    if above.size == 0:
        return grid.height
    k = above[-1]
    if k == grid.nz - 1:
        return grid.height
    z0, z1, p0, p1 = grid.z[k], grid.z[k + 1], prof[k], prof[k + 1]
    return float(z0 + (p0 - half) / (p0 - p1) * (z1 - z0)) if p0 != p1 else float(z0)


def correlated_noise(shape, grid: Grid, corr_std: float, rng) -> np.ndarray:
    """Unit-variance Gaussian noise with the spatial correlation of a coarse-graining kernel.

    A coarse-grained field is particle noise convolved with the kernel, so white noise
    filtered with a Gaussian of the kernel's standard deviation has the right correlation;
    it is rescaled to unit variance per cell so that the field's stderr stays the per-cell σ.
    """
    w = rng.standard_normal(shape)
    if not corr_std or corr_std <= 0:
        return w
    sig = (corr_std / grid.dz, corr_std / grid.dx)
    delta = np.zeros((2 * int(4 * sig[0]) + 3, 2 * int(4 * sig[1]) + 3))
    delta[delta.shape[0] // 2, delta.shape[1] // 2] = 1.0
    norm = float(np.sqrt(np.sum(ndimage.gaussian_filter(delta, sig, mode="constant") ** 2)))
    return ndimage.gaussian_filter(w, sig, mode="reflect") / norm


def psi_with_errors(jx, jz, jx_err, jz_err, grid: Grid, *, n_mc: int = 200, seed: int = 0,
                    corr_std: float = 0.0):
    """ψ, its standard error (Monte Carlo through the linear map), samples, family-wise k.

    The samples are ψ of (j + noise) minus ψ(j) added to ψ(j): the map is linear, so the
    noise part can be propagated on its own and re-used for the centre-position errors.
    """
    psi, div = stream_function(jx, jz, grid)
    ex = np.nan_to_num(np.asarray(jx_err, float)) if jx_err is not None else np.zeros_like(psi)
    ez = np.nan_to_num(np.asarray(jz_err, float)) if jz_err is not None else np.zeros_like(psi)
    if not (np.any(ex > 0) or np.any(ez > 0)) or n_mc <= 1:
        return psi, np.zeros_like(psi), div, None, 0.0
    rng = np.random.default_rng(seed)
    samples = np.empty((n_mc,) + psi.shape)
    for s in range(n_mc):
        noise, _ = stream_function(ex * correlated_noise(psi.shape, grid, corr_std, rng),
                                   ez * correlated_noise(psi.shape, grid, corr_std, rng), grid)
        samples[s] = psi + noise
    sd = samples.std(axis=0, ddof=1)
    ok = sd > 0
    zmax = np.array([np.max(np.abs(s - psi)[ok] / sd[ok]) for s in samples]) if ok.any() else np.zeros(1)
    return psi, sd, div, samples, float(np.quantile(zmax, 0.99))


def _local_extrema(a: np.ndarray) -> list[tuple[int, int]]:
    """Local maxima of a (8-neighbourhood, one cell per plateau), the walls counting as 0 (ψ = 0 there)."""
    p = np.pad(a, 1, constant_values=0.0)
    def nb(dz, dx):
        return p[1 + dz:p.shape[0] - 1 + dz, 1 + dx:p.shape[1] - 1 + dx]
    offs = [(dz, dx) for dz in (-1, 0, 1) for dx in (-1, 0, 1) if (dz, dx) != (0, 0)]
    # ties (a plateau, or a peak exactly between two cells) keep the first cell in raster order
    earlier = np.stack([nb(*o) for o in offs if o < (0, 0)]).max(axis=0)
    later = np.stack([nb(*o) for o in offs if o > (0, 0)]).max(axis=0)
    mask = (a > earlier) & (a >= later) & (a > 0)
    return [tuple(ix) for ix in np.argwhere(mask)]


def _prominence(a: np.ndarray, peak: tuple[int, int], higher: list[tuple[int, int]], levels: int = 64) -> float:
    """Drop from a peak of `a` (>0) to the highest saddle connecting it to a higher peak (or to 0)."""
    top = a[peak]
    if not higher:
        return float(top)
    for lev in np.linspace(top, 0.0, levels + 1)[1:]:
        lab, _ = ndimage.label(a >= lev, structure=np.ones((3, 3)))
        mine = lab[peak]
        if any(lab[h] == mine for h in higher):
            return float(top - lev)
    return float(top)


def _subcell(a: np.ndarray, iz: int, ix: int, grid: Grid) -> tuple[float, float]:
    """Centre refined by a parabola through the peak and its two neighbours in x and in z."""
    def off(m, c, p):
        d = m - 2 * c + p
        return 0.0 if d == 0 else float(np.clip(0.5 * (m - p) / d, -0.5, 0.5))
    pad = np.pad(a, 1, constant_values=0.0)
    c = pad[iz + 1, ix + 1]
    fx = off(pad[iz + 1, ix], c, pad[iz + 1, ix + 2])
    fz = off(pad[iz, ix + 1], c, pad[iz + 2, ix + 1])
    return grid.x[ix] + fx * grid.dx, grid.z[iz] + fz * grid.dz


def _band_flow(jz, rho, jz_err, cols: np.ndarray, rows: np.ndarray, k: float) -> dict:
    sub = np.ix_(rows, cols)
    jm = float(np.nanmean(jz[sub]))
    rm = float(np.nanmean(rho[sub]))
    err = float(np.sqrt(np.nansum(np.asarray(jz_err)[sub] ** 2)) / jz[sub].size) if jz_err is not None else 0.0
    vz = jm / rm if rm > 0 else float("nan")
    verr = err / rm if rm > 0 else float("nan")
    if err > 0 and abs(jm) < k * err:
        direction = "none"
    elif jm == 0:
        direction = "none"
    else:
        direction = "up" if jm > 0 else "down"
    return {"jz": _num(jm), "jz_err": _num(err), "vz": _num(vz), "vz_err": _num(verr), "direction": direction}


def _psi_and_errors(fs: FieldSet, n_mc: int, seed: int):
    """ψ, σψ, divergence, Monte-Carlo samples (or None), family-wise k and where σψ came from."""
    cm = fs.groups["cycle_mean"]
    corr = float(fs.attrs.get("kernel_std", 0.0) or 0.0)  # DEM fields: noise correlated over the kernel
    psi, psi_err, div, samples, k_fw = psi_with_errors(cm["jx"], cm["jz"], cm.get("jx_stderr"), cm.get("jz_stderr"),
                                                       fs.grid, n_mc=n_mc, seed=seed, corr_std=corr)
    direct = cm.get("psi_stderr")
    if direct is not None and np.any(np.nan_to_num(direct) > 0):
        return psi, np.nan_to_num(np.asarray(direct, float)), div, samples, k_fw, "psi_stderr"
    return psi, psi_err, div, samples, k_fw, "monte_carlo" if np.any(psi_err > 0) else "none"


def _centre_errors(a, pk, val, samples, sign, grid) -> tuple[float, float]:
    """Scatter of the refined centre over the Monte-Carlo samples, inside the roll's basin."""
    if samples is None:
        return 0.0, 0.0
    lab, _ = ndimage.label(a >= 0.5 * val, structure=np.ones((3, 3)))
    basin = lab == lab[pk]
    xs, zs = [], []
    for s in samples:
        b = np.where(basin, sign * s, -np.inf)
        iz, ix = np.unravel_index(np.argmax(b), b.shape)
        sx, sz = _subcell(np.where(basin, sign * s, 0.0), iz, ix, grid)
        xs.append(sx)
        zs.append(sz)
    return float(np.std(xs, ddof=1)), float(np.std(zs, ddof=1))


def _rejection(val, err, prom, k_sigma, floor) -> str | None:
    """Why a candidate is not a roll (None: it is one)."""
    if floor > 0 and val < floor:
        return f"|psi| below {REL_FLOOR:g} max|psi| (field without error bars)"
    if err > 0 and val < k_sigma * err:
        return f"|psi| = {val / err:.2f} sigma_psi < k = {k_sigma:.2f} sigma_psi (not significant)"
    if prom < max(k_sigma * err, floor):
        return (f"prominence {prom / err:.2f} sigma_psi < k = {k_sigma:.2f} sigma_psi: part of a stronger "
                "same-sense roll" if err > 0 else "no prominence over a stronger same-sense roll")
    return None


def _rolls_of_sign(psi, psi_err, samples, grid, sign, sense, k_sigma, floor, bed_height):
    """Accepted rolls of one sense, and the rejected candidates worth reporting."""
    a = sign * psi
    pmax = float(np.max(np.abs(psi))) if psi.size else 0.0
    peaks = sorted(_local_extrema(a), key=lambda ij: -a[ij])
    rolls, rejected = [], []
    for n, pk in enumerate(peaks):
        val, err = float(a[pk]), float(psi_err[pk])
        quick = _rejection(val, err, np.inf, k_sigma, floor)
        prom = _prominence(a, pk, peaks[:n]) if quick is None else 0.0
        why = quick or _rejection(val, err, prom, k_sigma, floor)
        x, z = _subcell(a, pk[0], pk[1], grid)
        if why is not None:
            if n == 0 or val >= 0.25 * pmax:
                rejected.append({"x": float(x), "z": float(z), "sense": sense, "strength": val, "strength_err": err,
                                 "significance": val / err if err > 0 else float("inf"), "reason": why})
            continue
        x_err, z_err = _centre_errors(a, pk, val, samples, sign, grid)
        dl, dr = x, grid.width - x
        rolls.append(Roll(
            x=float(x), z=float(z), sense=sense, strength=val, strength_err=err, x_err=x_err, z_err=z_err,
            height_over_bed=float(z / bed_height), height_over_bed_err=float(z_err / bed_height),
            wall_distance=float(min(dl, dr)), wall_distance_over_width=float(min(dl, dr) / grid.width),
            nearest_wall="left" if dl <= dr else "right",
            significance=float(val / err) if err > 0 else float("inf"), in_bed=bool(z <= bed_height)))
    return rolls, rejected


def _pair_status(rolls, rejected) -> dict:
    """Were both rolls of the dominant (ccw, cw) pair found? If not, why not."""
    found = {sense for sense in ("ccw", "cw") if any(r.sense == sense for r in rolls)}
    if len(found) == 2:
        return {"status": "both", "why": ""}
    def why_not(sense):
        cand = [r for r in rejected if r["sense"] == sense]
        if not cand:
            return f"no {sense} extremum of psi in the box"
        c = max(cand, key=lambda r: r["strength"])
        return f"the strongest {sense} candidate at x = {c['x']:.3g}, z = {c['z']:.3g}: {c['reason']}"
    if found:
        other = ({"ccw", "cw"} - found).pop()
        return {"status": "one", "why": why_not(other)}
    return {"status": "none", "why": "; ".join(why_not(s) for s in ("ccw", "cw"))}


def find_rolls(fs: FieldSet, *, bed_height: float | None = None, k_sigma: float = K_SIGMA,
               rel_floor: float = REL_FLOOR, n_mc: int = 200, seed: int = 0) -> RollResult:
    """Find the convection rolls of the cycle-averaged mass flux in a field file."""
    grid = fs.grid
    jz, rho = fs.get("cycle_mean", "jz"), fs.get("cycle_mean", "rho")
    fs.get("cycle_mean", "jx")
    jz_err = fs.groups["cycle_mean"].get("jz_stderr")
    psi, psi_err, div, samples, k_fw, source = _psi_and_errors(fs, n_mc, seed)
    k_sigma = max(k_sigma, k_fw)
    if bed_height is None:
        bed_height, bed_source = bed_height_from_density(rho, grid), "density"
    else:
        bed_source = "case"
    pmax = float(np.max(np.abs(psi))) if psi.size else 0.0
    floor = rel_floor * pmax if source == "none" else 0.0
    if pmax == 0:
        floor = np.inf
    rolls, rejected = [], []
    for sign, sense in ((1.0, "ccw"), (-1.0, "cw")):
        r, rej = _rolls_of_sign(psi, psi_err, samples, grid, sign, sense, k_sigma, floor, bed_height)
        rolls += r
        rejected += rej
    rolls.sort(key=lambda r: r.x)
    flow = _wall_flows(grid, jz, rho, jz_err, bed_height)
    corr = float(fs.attrs.get("kernel_std", 0.0) or 0.0)
    return RollResult(rolls, psi, psi_err, div, float(bed_height), bed_source, grid.width, flow, k_sigma, corr,
                      source, rejected, _pair_status(rolls, rejected))


def _wall_flows(grid, jz, rho, jz_err, bed_height) -> dict:
    """Mean vertical flow in the two wall bands and the middle band, below the bed height."""
    nb = max(1, int(round(WALL_BAND * grid.nx)))
    nm = max(1, int(round(MIDDLE_BAND * grid.nx)))
    rows = np.nonzero(grid.z <= bed_height)[0]
    if rows.size == 0:
        rows = np.arange(grid.nz)
    c0 = (grid.nx - nm) // 2
    return {
        "left_wall": _band_flow(jz, rho, jz_err, np.arange(nb), rows, 2.0),
        "middle": _band_flow(jz, rho, jz_err, np.arange(c0, c0 + nm), rows, 2.0),
        "right_wall": _band_flow(jz, rho, jz_err, np.arange(grid.nx - nb, grid.nx), rows, 2.0),
    }
