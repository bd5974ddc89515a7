"""Method 3, constitutive: each coefficient from its own relation in the measured stress.

The way granular rheology is measured from coarse-grained DEM: the total stress σ = σᵏ + σᶜ
(compression positive, fields.h5 `sigma_xx/xz/zz`, `p` = tr σ/2) is set against the
measured density and strain rate, one relation per coefficient, instead of fitting the
momentum balance as a whole. With the model stress

    Π = P(ρ) I − η [(∇v + ∇vᵀ) + (χ − 1)(∇·v) I],   η = ρ/R (model A), ρμ (model B, χ = 0)

(the form whose divergence is the models' viscous force for uniform η) the relations are

    pressure     p = Tρ/(1 − bρ) − (χ/R) ρ ∇·v        (model A; model B: p = c0² ρ)
    deviatoric   σ_xz = −η (∂x v_z + ∂z v_x),  (σ_xx − σ_zz)/2 = −η (∂x v_x − ∂z v_z)
    relaxation   ρ Dv_z/Dt + (∇·σ)_z = ρ (V(ρ, t) − v_z)/τ      (model B; V as in compare.fit.terms)

The relaxation uses the measured stress divergence: what the relaxation term must supply
beside the stress (in DEM exactly the body force ρ(Γ sin t − 1)). Every relation is fitted
pooled over all phase bins (the headline value), per phase bin and, for the pressure, on the
cycle mean; each with its fraction of variance explained (FVE), a residual map, bootstrap
errors over blocks of cycles (`/phase_blocks`) and over seeds (several fields files), and the
regions (thirds of the bed height, contact-dominated cells) where it explains < 50 %.
Rows are weighted by 1/σ of the target where the fields carry error bars; noisy regressors
(strain rates) are de-attenuated by Monte-Carlo draws of the velocity noise.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import h5py
import numpy as np
from scipy import optimize

from granconv.errors import InputError
from granconv.fields import velocity

from compare.fit.common import MethodResult, case_value, parameters
from compare.fit.terms import dt_spectral, fit_mask, phase_data

CONSTITUTIVE_MODELS = ("A", "B")  # models whose stress relations this method writes out

FVE_MIN = 0.5          # a relation explaining less than this is flagged
N_BOOT = 200
N_NOISE = 16           # velocity-noise draws for the de-attenuation of the strain-rate regressors
STRESS = ("sigma_xx", "sigma_xz", "sigma_zz")
PROFILE_SCAN = 41      # scan points of a single outer parameter before the bounded refinement


@dataclass
class StressData:
    """Phase-resolved density, velocity and total stress of one fields file (arrays [phase, z, x])."""
    grid: object
    phase: np.ndarray
    rho: np.ndarray
    vx: np.ndarray
    vz: np.ndarray
    sxx: np.ndarray
    sxz: np.ndarray
    szz: np.ndarray
    err: dict            # stderr arrays of p, sigma_*, vx, vz (or None)
    contact_share: np.ndarray | None   # cycle-mean p_c / p  [z, x]
    cycle_mean: dict     # rho, p (and their stderr) [z, x]
    gamma: float
    floor: float
    path: str
    blocks: dict | None  # /phase_blocks arrays (block, phase, z, x) and cycles_per_block

    @property
    def p(self) -> np.ndarray:
        return 0.5 * (self.sxx + self.szz)


def stress_data(fs, case: dict) -> StressData:
    """The stress fields of a fields file; InputError when it has no total (or model) stress."""
    missing = [n for n in STRESS if not fs.has("phase", n)]
    if missing:
        raise InputError(f"{fs.path}: no phase/{missing[0]}: the constitutive fit needs the total stress per phase "
                         "(granconv dem with run.record_contacts = true, then granconv cg)")
    pd = phase_data(fs, case)
    ph = fs.groups["phase"]
    err = {n: ph.get(f"{n}_stderr") for n in STRESS + ("p",)}
    err.update(vx=pd.err.get("vx"), vz=pd.err.get("vz"))
    if err["vx"] is None and pd.err.get("jx") is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            err["vx"], err["vz"] = pd.err["jx"] / pd.rho, pd.err["jz"] / pd.rho
    cm = fs.groups.get("cycle_mean", {})
    share = None
    if "p_c" in cm and "p" in cm:
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(cm["p"] > 0, cm["p_c"] / cm["p"], np.nan)
    cycle = {n: cm.get(n) for n in ("rho", "p", "p_stderr")}
    return StressData(pd.grid, pd.phase, pd.rho, pd.vx, pd.vz, *(np.asarray(ph[n], float) for n in STRESS),
                      err, share, cycle, pd.gamma, pd.floor, str(fs.path), _read_blocks(fs.path))


def _read_blocks(path) -> dict | None:
    try:
        with h5py.File(path, "r") as f:
            if "phase_blocks" not in f:
                return None
            g = f["phase_blocks"]
            return {k: g[k][()].astype(float) for k in g}
    except OSError:
        return None


def resampled(sd: StressData, weights: np.ndarray) -> StressData:
    """The phase means rebuilt from the blocks of cycles with the given block weights."""
    b = sd.blocks
    w = weights * b["cycles_per_block"]
    mean = {k: np.tensordot(w, b[k], axes=(0, 0)) / w.sum() for k in ("rho", "jx", "jz") + STRESS}
    rho = mean["rho"]
    return replace(sd, rho=rho, vx=velocity(rho, mean["jx"], sd.floor), vz=velocity(rho, mean["jz"], sd.floor),
                   sxx=mean["sigma_xx"], sxz=mean["sigma_xz"], szz=mean["sigma_zz"])


def strain_rates(vx, vz, grid) -> dict:
    """∂x v_x, ∂z v_z, the shear rate ∂x v_z + ∂z v_x and ∇·v by central differences ([.., z, x] arrays)."""
    exx = np.gradient(vx, grid.dx, axis=-1)
    ezz = np.gradient(vz, grid.dz, axis=-2)
    exz = np.gradient(vz, grid.dx, axis=-1) + np.gradient(vx, grid.dz, axis=-2)
    return {"exx": exx, "ezz": ezz, "exz": exz, "div": exx + ezz}


def model_stress(rho, vx, vz, grid, pressure, viscosity, chi=0.0) -> dict:
    """Π of the model (compression positive) from its own constitutive law: P(ρ), η = viscosity·ρ, χ."""
    e = strain_rates(vx, vz, grid)
    eta = viscosity * rho
    iso = pressure - eta * (chi - 1.0) * e["div"]
    return {"sigma_xx": iso - 2 * eta * e["exx"], "sigma_zz": iso - 2 * eta * e["ezz"],
            "sigma_xz": -eta * e["exz"]}


@dataclass
class Rows:
    """Stacked regression rows of one relation over one or more data sets."""
    y: np.ndarray
    X: np.ndarray        # (n, k) linear regressors
    w: np.ndarray        # weights 1/σ_y (1 where the fields carry no error bars)
    where: np.ndarray    # (n, 4): data set, phase, z, x index of each row
    noise: tuple | None = None   # weighted noise products (Σ w² E[δx δxᵀ] (k, k), Σ w² E[δx δy] (k,))


def _weights(sig, y_abs):
    if sig is None:
        return np.ones_like(y_abs)
    s = np.nan_to_num(np.asarray(sig, float))
    pos = s[s > 0]
    floor = 1e-3 * np.median(pos) if pos.size else 1.0
    return 1.0 / np.maximum(s, floor)


def _stack(parts):
    return Rows(*(np.concatenate([p[i] for p in parts]) for i in range(4)))


def _flat(sd_index, arrays, mask, sig=None):
    """Rows of the masked cells: targets/regressors flattened, weights, (set, phase, z, x) indices."""
    idx = np.argwhere(mask)
    where = np.column_stack([np.full(len(idx), sd_index), idx])
    y = arrays[0][mask]
    X = np.stack([a[mask] for a in arrays[1:]], axis=1)
    return y, X, _weights(None if sig is None else sig[mask], np.abs(y)), where


def pressure_mask(sd, with_chi: bool) -> np.ndarray:
    mask = np.isfinite(sd.p) & np.isfinite(sd.rho) & (sd.rho >= sd.floor)
    return mask & fit_mask(_pd(sd)) if with_chi else mask


def pressure_rows(sds, model: str, b: float, with_chi: bool, masks=None) -> Rows:
    """p against ρ/(1 − bρ) (model A; with χ also −ρ∇·v) or ρ (model B), every dense cell and phase."""
    return pressure_builder(sds, model, with_chi, masks)(b)


def pressure_builder(sds, model: str, with_chi: bool, masks=None):
    """b → pressure Rows; the masked data are gathered once (the profile over b calls this often)."""
    parts = []
    for i, sd in enumerate(sds):
        mask = pressure_mask(sd, with_chi) if masks is None else masks[i]
        cols = [sd.p, sd.rho]
        if with_chi:
            cols.append(-sd.rho * np.nan_to_num(strain_rates(sd.vx, sd.vz, sd.grid)["div"]))
        parts.append(_flat(i, cols, mask, sd.err.get("p")))
    base = _stack(parts)
    rho = base.X[:, 0]

    def build(b: float) -> Rows:
        X = base.X.copy()
        if model == "A":
            X[:, 0] = rho / (1.0 - b * rho)
        return Rows(base.y, X, base.w, base.where)
    return build


def _pd(sd):
    from compare.fit.terms import PhaseData
    return PhaseData(sd.grid, sd.phase, sd.rho, sd.vx, sd.vz, {}, sd.gamma, sd.floor)


def _deviatoric_parts(sd, vx, vz):
    e = strain_rates(np.nan_to_num(vx), np.nan_to_num(vz), sd.grid)
    return [-sd.rho * e["exz"], -sd.rho * (e["exx"] - e["ezz"])]


def deviatoric_rows(sds, masks=None) -> Rows:
    """σ_xz and (σ_xx − σ_zz)/2 against −ρ × the matching strain rate: slope 1/R (A) or μ (B)."""
    parts = []
    for i, sd in enumerate(sds):
        mask = fit_mask(_pd(sd)) if masks is None else masks[i]
        xs = _deviatoric_parts(sd, sd.vx, sd.vz)
        e = sd.err
        s_xz = e.get("sigma_xz")
        s_n = None if e.get("sigma_xx") is None else 0.5 * np.hypot(e["sigma_xx"], e["sigma_zz"])
        for y, x, s in ((sd.sxz, xs[0], s_xz), (0.5 * (sd.sxx - sd.szz), xs[1], s_n)):
            parts.append(_flat(i, [y, x], mask, s))
    return _stack(parts)


def relaxation_drive(sd, rho_c: float, beta: float, vz=None) -> np.ndarray:
    """ρ (V(ρ,t) − v_z), V = (ρc − ρ)^β θ(ρc − ρ)(−1 + Γ sin t) (model B)."""
    vz = np.nan_to_num(sd.vz if vz is None else vz)
    forcing = (sd.gamma * np.sin(sd.phase) - 1.0)[:, None, None]
    v0 = np.where(sd.rho < rho_c, np.clip(rho_c - sd.rho, 0, None) ** beta, 0.0)
    return sd.rho * (v0 * forcing - vz)


def stress_balance(sd) -> np.ndarray:
    """ρ Dv_z/Dt + (∇·σ)_z: the force the relaxation term has to supply beside the measured stress."""
    vx, vz = np.nan_to_num(sd.vx), np.nan_to_num(sd.vz)
    g = sd.grid
    acc = dt_spectral(vz) + vx * np.gradient(vz, g.dx, axis=-1) + vz * np.gradient(vz, g.dz, axis=-2)
    return sd.rho * acc + np.gradient(sd.sxz, g.dx, axis=-1) + np.gradient(sd.szz, g.dz, axis=-2)


def relaxation_rows(sds, rho_c: float, beta: float, masks=None) -> Rows:
    parts = []
    for i, sd in enumerate(sds):
        mask = fit_mask(_pd(sd)) if masks is None else masks[i]
        sig = None
        if sd.err.get("vz") is not None and sd.err.get("sigma_zz") is not None:
            n = sd.phase.size
            k = np.fft.fftfreq(n, d=1.0 / n)
            krms = max(float(np.sqrt(np.mean(k**2))), 1.0)
            g = sd.grid
            sig = np.sqrt((sd.rho * krms * np.nan_to_num(sd.err["vz"])) ** 2
                          + (np.nan_to_num(sd.err["sigma_xz"]) / (np.sqrt(2) * g.dx)) ** 2
                          + (np.nan_to_num(sd.err["sigma_zz"]) / (np.sqrt(2) * g.dz)) ** 2)
        parts.append(_flat(i, [stress_balance(sd), relaxation_drive(sd, rho_c, beta)], mask, sig))
    return _stack(parts)


def _noise_products(sds, rows: Rows, build, n_draw: int, seed: int) -> np.ndarray | None:
    """Σ w² E[δx δxᵀ] of the regressors under the fields' velocity noise (Monte Carlo), or None."""
    if n_draw <= 0 or any(sd.err.get("vx") is None for sd in sds):
        return None
    rng = np.random.default_rng(seed)
    acc = np.zeros((rows.X.shape[1],) * 2)
    for _ in range(n_draw):
        noisy = [replace(sd, vx=sd.vx + np.nan_to_num(sd.err["vx"]) * rng.standard_normal(sd.vx.shape),
                         vz=sd.vz + np.nan_to_num(sd.err["vz"]) * rng.standard_normal(sd.vz.shape)) for sd in sds]
        d = (build(noisy).X - rows.X) * rows.w[:, None]
        acc += d.T @ d
    return acc / n_draw, np.zeros(rows.X.shape[1])


def solve(rows: Rows, sel=None) -> dict:
    """Weighted least squares (de-attenuated by rows.noise when that keeps the normal matrix positive)."""
    y, X, w = rows.y, rows.X, rows.w
    if sel is not None:
        y, X, w = y[sel], X[sel], w[sel]
    Xw, yw = X * w[:, None], y * w
    G = np.einsum("ri,rj->ij", Xw, Xw)  # einsum, not BLAS: 1-3 columns, and no thread pool on a shared machine
    rhs = np.einsum("ri,r->i", Xw, yw)
    corrected = False
    if rows.noise is not None and sel is None:
        Gc = G - rows.noise[0]
        if np.linalg.eigvalsh(Gc).min() > 1e-3 * np.linalg.eigvalsh(G).max():
            G, rhs, corrected = Gc, rhs - rows.noise[1], True
    if len(y) <= X.shape[1] or np.linalg.eigvalsh(G).min() <= 1e-14 * max(np.linalg.eigvalsh(G).max(), 1e-300):
        k = X.shape[1]
        return {"theta": np.full(k, np.nan), "cov": np.full((k, k), np.nan), "fve": np.nan, "rss": np.nan,
                "n": int(len(y)), "corrected": False}
    theta = np.linalg.solve(G, rhs)
    r = yw - np.einsum("ri,i->r", Xw, theta)
    ybar = np.sum(w * yw) / np.sum(w * w)
    tss = float(np.sum((yw - w * ybar) ** 2))
    rss = float(r @ r)
    s2 = rss / max(len(y) - X.shape[1], 1)
    return {"theta": theta, "cov": s2 * np.linalg.inv(G), "fve": 1.0 - rss / tss if tss > 0 else np.nan,
            "rss": rss, "n": int(len(y)), "corrected": corrected}


def profile(build, spec, x0, sel=None, local=False):
    """Best outer (non-linear) parameters by bounded minimisation of the weighted residual; linear ones inside.

    `local`: refine near x0 only (bootstrap replicates start from the full fit's optimum).
    """
    if not spec:
        rows = build({})
        return {}, rows, solve(rows, sel), True
    lo = np.array([s[1] for s in spec])
    hi = np.array([s[2] for s in spec])

    def cost(v):
        r = solve(build(dict(zip([s[0] for s in spec], v))), sel)
        return r["rss"] if np.isfinite(r["rss"]) else 1e300
    if len(spec) == 1:  # a coarse scan first (the residual need not be unimodal in b), then Brent in the best bracket
        if local:
            h = 0.1 * (hi[0] - lo[0])
            a, c = max(lo[0], x0[0] - h), min(hi[0], x0[0] + h)
        else:
            grid = np.linspace(lo[0], hi[0], PROFILE_SCAN)
            k = int(np.argmin([cost([v]) for v in grid]))
            a, c = grid[max(k - 1, 0)], grid[min(k + 1, PROFILE_SCAN - 1)]
        res = optimize.minimize_scalar(lambda v: cost([v]), bounds=(a, c), method="bounded",
                                       options={"xatol": 1e-7 * (hi[0] - lo[0])})
        best, ok = np.array([res.x]), bool(res.success)
    else:
        res = optimize.minimize(cost, np.clip(x0, lo, hi), method="L-BFGS-B", bounds=list(zip(lo, hi)))
        best, ok = res.x, bool(res.success)
    outer = {s[0]: float(v) for s, v in zip(spec, best)}
    rows = build(outer)
    return outer, rows, solve(rows, sel), ok


def _fve(y, r, w):
    yw = y * w
    ybar = np.sum(w * yw) / np.sum(w * w)
    tss = np.sum((yw - w * ybar) ** 2)
    return float(1.0 - np.sum((r * w) ** 2) / tss) if tss > 0 else float("nan")


def regions(rows: Rows, theta, sds) -> list[dict]:
    """Does the relation hold within thirds of the bed height and in contact-dominated cells?

    Per region: the FVE of the law refitted there (its form; `holds` when ≥ FVE_MIN), its own
    coefficients and the FVE of the pooled fit (which a failing region elsewhere can spoil).
    """
    r = rows.y - rows.X @ theta
    iz = rows.where[:, 2]
    z = sds[0].grid.z
    lo, hi = z[iz.min()], z[iz.max()]
    cuts = lo + (hi - lo) * np.array([1 / 3, 2 / 3])
    zr = z[iz]
    share = None
    if all(sd.contact_share is not None for sd in sds):
        share = np.array([sds[s].contact_share[a, b] for s, a, b in rows.where[:, [0, 2, 3]]])
    out = []
    bands = (("bottom third of the bed", zr < cuts[0], f"z < {cuts[0]:.3g}"),
             ("middle third of the bed", (zr >= cuts[0]) & (zr < cuts[1]), f"{cuts[0]:.3g} <= z < {cuts[1]:.3g}"),
             ("top third of the bed", zr >= cuts[1], f"z >= {cuts[1]:.3g}"))
    if share is not None:
        bands += (("contact-dominated cells", share >= 0.9, "p_c/p >= 0.9 in the cycle mean"),
                  ("cells with a kinetic share >= 10 %", share < 0.9, "p_c/p < 0.9 in the cycle mean"))
    for name, sel, rule in bands:
        if sel.sum() < 10:
            continue
        own = solve(rows, sel)  # the law's form with the region's own coefficients
        d = {"region": name, "rule": rule, "n_rows": int(sel.sum()), "fve": own["fve"],
             "theta": [float(t) for t in own["theta"]], "fve_of_pooled_fit": _fve(rows.y[sel], r[sel], rows.w[sel]),
             "holds": bool(own["fve"] >= FVE_MIN)}
        if share is not None:
            d["contact_share"] = float(np.nanmean(share[sel]))
        out.append(d)
    return out


def residual_map(rows: Rows, theta, grid) -> dict:
    """Per cell over phases (and data sets): rms residual and rms residual / rms target."""
    r = rows.y - rows.X @ theta
    shape = (grid.nz, grid.nx)
    n, s_r, s_y = (np.zeros(shape) for _ in range(3))
    iz, ix = rows.where[:, 2], rows.where[:, 3]
    np.add.at(n, (iz, ix), 1.0)
    np.add.at(s_r, (iz, ix), r**2)
    np.add.at(s_y, (iz, ix), rows.y**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        rms = np.where(n > 0, np.sqrt(s_r / n), np.nan)
        rel = np.where(n > 0, np.sqrt(s_r / np.maximum(s_y, 1e-300)), np.nan)
    return {"rms": rms, "rel": rel}


@dataclass
class Relation:
    """One relation: `make(data sets)` gives `build(outer parameters) -> Rows`; fitted in place."""
    name: str
    make: object
    sds: list
    spec: list
    x0: list
    outer: dict = None
    rows: Rows = None
    sol: dict = None
    ok: bool = True

    def fit(self, noise_draws: int = 0, seed: int = 0, noise=None, local=False):
        """Profile the outer parameters; then de-attenuate with `noise` (given) or `noise_draws` new draws."""
        self.outer, self.rows, self.sol, self.ok = profile(self.make(self.sds), self.spec, self.x0, local=local)
        if noise is None and noise_draws:
            noise = _noise_products(self.sds, self.rows, lambda s: self.make(s)(self.outer), noise_draws, seed)
        if noise is not None:
            self.rows.noise = noise
            self.sol = solve(self.rows)
        return self

    def per_phase(self, n_phase: int) -> list[dict]:
        out = []
        build = self.make(self.sds)
        for k in range(n_phase):
            sel = self.rows.where[:, 1] == k
            if sel.sum() < 4:
                out.append({"phase_bin": k, "n": int(sel.sum())})
                continue
            outer, _, sol, _ = profile(build, self.spec, [self.outer[s[0]] for s in self.spec], sel)
            out.append({"phase_bin": k, "n": sol["n"], "theta": [float(t) for t in sol["theta"]],
                        "fve": sol["fve"], **outer})
        return out


def relations(sds, model: str, free, fixed: dict, rho_max: float) -> dict[str, Relation]:
    """The relations of `model` on data sets `sds` (pressure, deviatoric, and relaxation for model B)."""
    chi = model == "A" and "chi" in free
    b0 = fixed.get("b", 0.0)
    rho_c, beta = fixed.get("rho_c"), fixed.get("beta")
    b_spec = [("b", 0.0, 0.999 / max(rho_max, 1e-9))] if model == "A" and "b" in free else []
    def make_pressure(s, m=None):
        build = pressure_builder(s, model, chi, m)
        return lambda o: build(o.get("b", b0))
    rel = {"pressure": Relation("pressure", make_pressure, sds, b_spec, [0.5 / max(rho_max, 1e-9)]),
           "deviatoric": Relation("deviatoric", lambda s, m=None: (lambda o: deviatoric_rows(s, m)), sds, [], [])}
    if model == "B" and "tau" in free:
        spec = [s for s in (("rho_c", 0.05, 1.0), ("beta", 0.05, 1.0)) if s[0] in free]
        rel["relaxation"] = Relation(
            "relaxation", lambda s, m=None: (lambda o: relaxation_rows(s, o.get("rho_c", rho_c), o.get("beta", beta), m)),
            sds,
            spec, [fixed.get(n, 0.6 if n == "rho_c" else 0.5) for n, _, _ in spec])
    return rel


def _set_noise(rel: Relation, n_draw: int, seed: int) -> list:
    """Per data set noise products of a fitted relation's rows: from the blocks of cycles when the file
    has them (regressor and target noise with their covariance), else Monte-Carlo velocity noise."""
    out = []
    for i, sd in enumerate(rel.sds):
        rows = rel.make([sd])(rel.outer)
        if sd.blocks is not None and len(sd.blocks["cycles_per_block"]) >= 3:
            out.append(_block_noise(rel, sd, rows))
        else:
            out.append(_noise_products([sd], rows, lambda s: rel.make(s)(rel.outer), n_draw, seed + i))
    return out


def _block_noise(rel: Relation, sd, rows: Rows) -> tuple:
    """Σ w² Cov(x̄, x̄ᵀ), Σ w² Cov(x̄, ȳ) of the rows of one file, from its blocks' scatter (same cells)."""
    nb = len(sd.blocks["cycles_per_block"])
    masks = [_row_mask(rows, sd)]
    X, y = [], []
    for b in range(nb):
        one = np.zeros(nb)
        one[b] = 1.0
        rb = rel.make([resampled(sd, one)], masks)(rel.outer)
        X.append(rb.X)
        y.append(rb.y)
    X, y = np.array(X), np.array(y)
    dX, dy = X - np.nanmean(X, axis=0), y - np.nanmean(y, axis=0)
    dX, dy = np.nan_to_num(dX) * rows.w[None, :, None], np.nan_to_num(dy) * rows.w[None, :]
    norm = nb * (nb - 1)
    return np.einsum("bri,brj->ij", dX, dX) / norm, np.einsum("bri,br->i", dX, dy) / norm


def _row_mask(rows: Rows, sd) -> np.ndarray:
    m = np.zeros(sd.rho.shape, bool)
    m[tuple(rows.where[:, 1:].T)] = True
    return m


def _sum_noise(parts):
    if any(p is None for p in parts):
        return None
    return sum(p[0] for p in parts), sum(p[1] for p in parts)


def physical(model: str, rels: dict, free) -> tuple[dict, dict]:
    """Model coefficients and linearised standard errors from the fitted relations."""
    p, d = rels["pressure"].sol, rels["deviatoric"].sol
    vals, se = {}, {}
    slope, s_slope = d["theta"][0], np.sqrt(max(d["cov"][0, 0], 0))
    if model == "A":
        vals["T"], se["T"] = p["theta"][0], np.sqrt(max(p["cov"][0, 0], 0))
        vals["R"], se["R"] = 1.0 / slope, s_slope / slope**2
        if "b" in free:
            vals["b"], se["b"] = rels["pressure"].outer["b"], np.nan
        if "chi" in free:
            kappa, s_k = p["theta"][1], np.sqrt(max(p["cov"][1, 1], 0))
            vals["chi"] = kappa * vals["R"]
            se["chi"] = float(np.hypot(s_k * vals["R"], kappa * se["R"]))
    else:
        vals["c0_sq"], se["c0_sq"] = p["theta"][0], np.sqrt(max(p["cov"][0, 0], 0))
        vals["mu"], se["mu"] = slope, s_slope
        if "relaxation" in rels:
            r = rels["relaxation"]
            inv, s_inv = r.sol["theta"][0], np.sqrt(max(r.sol["cov"][0, 0], 0))
            vals["tau"], se["tau"] = 1.0 / inv, s_inv / inv**2
            for n in ("rho_c", "beta"):
                if n in r.outer:
                    vals[n], se[n] = r.outer[n], np.nan
    return {k: float(v) for k, v in vals.items()}, {k: float(v) for k, v in se.items()}


def _fit_all(sds, model, free, fixed, rho_max, noise_by_set=None, n_noise=0, seed=0, start=None):
    """Every relation fitted; `start` (outer values of a full fit) makes the outer search local."""
    rels = relations(sds, model, free, fixed, rho_max)
    for name, rel in rels.items():
        if start is not None:
            rel.x0 = [start[name][n] for n, _, _ in rel.spec]
        if noise_by_set is None:
            rel.fit(local=start is not None)
        else:
            rel.fit(noise=_sum_noise(noise_by_set[name]), local=start is not None)
    if noise_by_set is None and n_noise:
        noise_by_set = {name: _set_noise(rel, n_noise, seed) for name, rel in rels.items()}
        for name, rel in rels.items():
            rel.fit(noise=_sum_noise(noise_by_set[name]))
    return rels, noise_by_set


def bootstrap(sds, model, free, fixed, rho_max, noise_by_set, n_boot, seed, over: str, start=None) -> dict:
    """Standard deviations of the coefficients over resampled blocks of cycles or resampled seeds."""
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(n_boot):
        if over == "cycles":
            sets = [resampled(sd, np.bincount(rng.integers(0, len(sd.blocks["cycles_per_block"]),
                                                           len(sd.blocks["cycles_per_block"])),
                                              minlength=len(sd.blocks["cycles_per_block"])).astype(float))
                    if sd.blocks is not None else sd for sd in sds]
            noise = noise_by_set
        else:
            pick = rng.integers(0, len(sds), len(sds))
            sets = [sds[i] for i in pick]
            noise = None if noise_by_set is None else {k: [v[i] for i in pick] for k, v in noise_by_set.items()}
        rels, _ = _fit_all(sets, model, free, fixed, rho_max, noise, start=start)
        draws.append(physical(model, rels, free)[0])
    names = draws[0].keys() if draws else []
    return {n: float(np.nanstd([d[n] for d in draws], ddof=1)) for n in names} if len(draws) > 1 else {}


def cycle_mean_pressure(sds, model: str, b_free: bool, b0: float, rho_max: float) -> dict | None:
    """P(ρ) fitted to the cycle-mean pressure and density (T, b or c0²), with its FVE."""
    if any(sd.cycle_mean.get("p") is None for sd in sds):
        return None

    def build(o):
        parts = []
        for i, sd in enumerate(sds):
            rho, p = np.asarray(sd.cycle_mean["rho"], float), np.asarray(sd.cycle_mean["p"], float)
            mask = np.isfinite(p) & (rho >= sd.floor)
            b = o.get("b", b0)
            x = rho / (1.0 - b * rho) if model == "A" else rho
            y, X, w, wh = _flat(i, [p[None], x[None]], mask[None], sd.cycle_mean.get("p_stderr")[None]
                                if sd.cycle_mean.get("p_stderr") is not None else None)
            parts.append((y, X, w, wh))
        return _stack(parts)
    spec = [("b", 0.0, 0.999 / max(rho_max, 1e-9))] if model == "A" and b_free else []
    outer, rows, sol, _ = profile(build, spec, [0.5 / max(rho_max, 1e-9)])
    name = "T" if model == "A" else "c0_sq"
    return {name: float(sol["theta"][0]), **outer, "fve": sol["fve"], "n": sol["n"]}


def z_momentum_closure(sds) -> dict:
    """Data check: ρ Dv_z/Dt + (∇·σ)_z against the box-frame body force ρ(Γ sin t − 1) (slope 1 in DEM)."""
    ys, xs = [], []
    for sd in sds:
        m = fit_mask(_pd(sd))
        ys.append(stress_balance(sd)[m])
        xs.append((sd.rho * (sd.gamma * np.sin(sd.phase) - 1.0)[:, None, None])[m])
    y, x = np.concatenate(ys), np.concatenate(xs)
    slope = float(x @ y / (x @ x)) if x @ x > 0 else float("nan")
    return {"slope": slope, "fve_slope_1": _fve(y, y - x, np.ones_like(y)),
            "definition": "fraction of the variance of rho Dv_z/Dt + (div sigma)_z explained by rho (Gamma sin t - 1)"}


def write_maps(f, sd, rels: dict) -> None:
    """Residual maps of every relation (rms residual and relative) into an open HDF5 file, in the
    shared field layout, with the first data set's phase-averaged ρ and mass flux, so that
    granconv.fields.read_fields opens it."""
    from granconv.fields import write_grid, write_var
    grid = sd.grid
    write_grid(f, grid)
    write_var(f, "cycle_mean", "rho", sd.rho.mean(axis=0))
    write_var(f, "cycle_mean", "jx", np.nanmean(sd.rho * np.nan_to_num(sd.vx), axis=0))
    write_var(f, "cycle_mean", "jz", np.nanmean(sd.rho * np.nan_to_num(sd.vz), axis=0))
    for name, rel in rels.items():
        m = residual_map(rel.rows, rel.sol["theta"], grid)
        write_var(f, "cycle_mean", f"{name}_resid_rms", m["rms"],
                  attrs={"long_name": f"{name} relation: rms residual over phase bins (target units)"})
        write_var(f, "cycle_mean", f"{name}_resid_rel", m["rel"],
                  attrs={"long_name": f"{name} relation: rms residual / rms target per cell"})


def _keep_maps(path, maps: list | None, sd, rels: dict) -> None:
    import functools

    writer = functools.partial(write_maps, sd=sd, rels=rels)
    if maps is not None:
        maps.append(writer)
        return
    from granconv.artifacts import atomic_h5
    with atomic_h5(path, input_hash="", stage="fit") as f:
        writer(f)


def _check_sets(sds) -> None:
    g0, n0 = sds[0].grid, sds[0].phase.size
    for sd in sds[1:]:
        if sd.grid != g0 or sd.phase.size != n0:
            raise InputError(f"{sd.path}: grid {sd.grid.nx}x{sd.grid.nz} / {sd.phase.size} phase bins differ from "
                             f"{sds[0].path} ({g0.nx}x{g0.nz} / {n0}); allowed: fields files on one grid (seeds of one case)")


def _problems(model, rels, values, se, se_boot) -> list[str]:
    """Reasons not to trust the result: relations below FVE_MIN (with the regions), unphysical values."""
    out = []
    for name, rel in rels.items():
        f = rel.sol["fve"]
        if not np.isfinite(f) or f < FVE_MIN:
            bad = [r["region"] + (f" (contact share {r['contact_share']:.2f})" if "contact_share" in r else "")
                   for r in regions(rel.rows, rel.sol["theta"], rel.sds) if not r["holds"]]
            out.append(f"{name} relation explains {100 * f:.0f} % of the variance (< {100 * FVE_MIN:.0f} %)"
                       + (f"; does not hold in: {', '.join(bad)}" if bad else ""))
        if not rel.ok:
            out.append(f"{name} relation: the outer minimisation did not converge")
        for n, lo, hi in rel.spec:
            v = rel.outer[n]
            if min(v - lo, hi - v) <= 1e-3 * (hi - lo):
                out.append(f"{n} = {v:.4g} at the bound of its range [{lo:.4g}, {hi:.4g}]"
                           + (" (1/rho_max: the law would need a pressure that diverges inside the data)"
                              if n == "b" and hi - v <= 1e-3 * (hi - lo) else ""))
    for n, v in values.items():
        if not np.isfinite(v) or (v <= 0 and n not in ("chi", "b")):
            out.append(f"{n} = {v:.4g} outside its physical range")
        err = max(se.get(n, 0) or 0, se_boot.get(n, 0) or 0)
        if np.isfinite(v) and v != 0 and np.isfinite(err) and err > abs(v):
            out.append(f"{n} not determined by the data (error {err:.3g} > |value|)")
    return out


def _relation_report(rel: Relation, n_phase: int) -> dict:
    sol = rel.sol
    return {"fve": sol["fve"], "n_rows": sol["n"], "theta": [float(t) for t in sol["theta"]],
            "outer": rel.outer, "deattenuated": bool(sol["corrected"]),
            "regions": regions(rel.rows, sol["theta"], rel.sds), "per_phase": rel.per_phase(n_phase)}


def fit_constitutive(fss, case: dict, model: str, free: tuple[str, ...], *, n_boot: int = N_BOOT,
                     n_noise: int = N_NOISE, seed: int = 0, maps_path=None, maps: list | None = None) -> MethodResult:
    """Method 3 on one or more fields files (seeds of one case): values, errors, FVE, regions, maps.

    The residual maps go to `maps_path`: written there at once (through the atomic writer) unless
    `maps` is a list, which then receives the writer (a function of an open HDF5 file) for the
    fit stage to commit with its other outputs."""
    t0, c0 = time.perf_counter(), time.process_time()
    if model not in CONSTITUTIVE_MODELS:
        raise InputError(f"constitutive fit: model = {model!r} is invalid; allowed: "
                         f"{', '.join(CONSTITUTIVE_MODELS)} (the relations are written for their laws)")
    sds = [stress_data(fs, case) for fs in fss]
    _check_sets(sds)
    fixed = {n: case_value(case, model, n) for n in ("chi", "b", "tau", "rho_c", "beta")
             if n in parameters(model) and n not in free}
    rho_max = max(float(np.nanmax(sd.rho)) for sd in sds)
    rels, noise = _fit_all(sds, model, free, fixed, rho_max, n_noise=n_noise, seed=seed + 1)
    values, se = physical(model, rels, free)
    start = {name: rel.outer for name, rel in rels.items()}
    se_cycles = (bootstrap(sds, model, free, fixed, rho_max, noise, n_boot, seed, "cycles", start)
                 if n_boot > 1 and any(sd.blocks is not None for sd in sds) else {})
    se_seeds = (bootstrap(sds, model, free, fixed, rho_max, noise, n_boot, seed, "seeds", start)
                if len(sds) > 1 and n_boot > 1 else {})
    se_boot = {n: float(np.nanmax([d.get(n, np.nan) for d in (se_cycles, se_seeds)]))
               for n in values if n in se_cycles or n in se_seeds}
    for n in values:
        if not np.isfinite(se.get(n, np.nan)) and n in se_boot:
            se[n] = se_boot[n]
    problems = _problems(model, rels, values, se, se_boot)
    nph = sds[0].phase.size
    alt_b = "b" not in free and model == "A"
    extra = {
        "relations": {name: _relation_report(rel, nph) for name, rel in rels.items()},
        "pressure_cycle_mean": cycle_mean_pressure(sds, model, model == "A" and "b" in free, fixed.get("b", 0.0), rho_max),
        "pressure_with_b_free" if alt_b else "pressure_with_b_0": _alt_pressure(sds, model, free, fixed, rho_max, alt_b),
        "z_momentum_closure": z_momentum_closure(sds),
        "stderr_bootstrap_cycles": se_cycles, "stderr_bootstrap_seeds": se_seeds,
        "n_fields_files": len(sds), "fields_files": [sd.path for sd in sds],
        "n_cycle_blocks": [None if sd.blocks is None else int(len(sd.blocks["cycles_per_block"])) for sd in sds],
        "n_boot": int(n_boot), "noise_draws": int(n_noise), "fve_min": FVE_MIN,
        "bootstrap": "blocks of consecutive cycles resampled with replacement (phase means rebuilt); "
                     "fields files (seeds) resampled with replacement",
    }
    if maps_path is not None:
        _keep_maps(maps_path, maps, sds[0], rels)
        extra["residual_maps"] = str(maps_path)
    fves = [rel.sol["fve"] for rel in rels.values()]
    return MethodResult(
        method="constitutive", model=model, values=values, stderr=se, stderr_bootstrap=se_boot, fixed=fixed,
        misfit=float(1.0 - np.nanmin(fves)) if np.any(np.isfinite(fves)) else float("nan"),
        misfit_definition="1 - fraction of variance explained by the worst of the relations (pressure, deviatoric"
                          + (", relaxation)" if "relaxation" in rels else ")"),
        n_data=int(sum(rel.sol["n"] for rel in rels.values())), wall_time_s=time.perf_counter() - t0,
        cpu_time_s=time.process_time() - c0, converged=not problems, message="; ".join(problems) or "ok", extra=extra)


def _alt_pressure(sds, model, free, fixed, rho_max, b_free: bool) -> dict | None:
    """Model A's pressure fitted the other way round (b free when it is fixed, b = 0 when it is free)."""
    if model != "A":
        return None
    alt_free = tuple(free) + ("b",) if b_free else tuple(n for n in free if n != "b")
    alt_fixed = {k: v for k, v in fixed.items() if k != "b"} if b_free else {**fixed, "b": 0.0}
    rel = relations(sds, model, alt_free, alt_fixed, rho_max)["pressure"].fit()
    return {"T": float(rel.sol["theta"][0]), "b": rel.outer.get("b", 0.0), "fve": rel.sol["fve"]}
