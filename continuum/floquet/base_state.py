"""1D horizontally uniform "bouncing" base state of model A: rho0(z,t), w0(z,t), time-periodic.

Model A restricted to fields that do not depend on x (paper units, box frame):
    d_t rho + d_z(rho w) = 0
    d_t w + w d_z w = Gamma sin t - 1 - d_z P / rho + (1+chi)/R d_zz w,   P = T rho/(1 - b rho)
with w = 0 on the floor z = 0 and on the rigid lid z = H.

Discretisation (why: conservative, second order, and simple enough that its exact
Jacobian is written by hand in `stability_kernels`, so the Floquet analysis
linearises exactly this discrete scheme):
  * staggered grid: rho in nz cells, w on the nz+1 faces (w = 0 on the two wall faces, exact no-slip);
  * mass: finite-volume flux F = w_f (rho_L + rho_R)/2 through each interior face (mass conserved
    to round-off); momentum: centred pressure gradient dP/(dz rho_f), centred d_z(w^2/2),
    three-point viscous term: all second order;
  * time: classical RK4 with a FIXED number of steps per period (the period map is then one fixed
    discrete map, which Newton can make periodic to round-off); the step obeys the acoustic limit
    (sound speed + |w|) and the viscous limit, checked every step.
Positivity is not imposed by a limiter: every step checks rho > 0 (and b rho < 1) and stops with
`SolverBlowUp` at the step where it fails. `min_cells` gives the resolution criterion that keeps
the centred scheme free of wiggles: cell Reynolds number (c_s + |w|) dz R/(1+chi) <= RE_CELL_MAX.

Periodicity: integrate periods from the hydrostatic state for as long as each one cuts the
residual by PLAIN_RATE or more (measured at T = R = 10: ~0.1 per period, 0.3 s to 1e-10; Newton from
1e-5 cost 17-130 s there, 80-240 GMRES matvecs per step, each as dear as a period), otherwise
from newton_from on Newton-Krylov (GMRES) on
the period map y -> Phi(y) - y, with the exact tangent-linear period map (q = 0 linearisation);
mass is conserved by Phi, so the Newton step stays in the zero-mass subspace. Converged when
|Phi(y) - y|_inf / |y|_inf < tol (default 1e-10, at least 1e-8).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, asdict, field

import numpy as np
from granconv.numba_import import njit

from granconv.errors import InputError, SolverBlowUp

from continuum.floquet.tangent import tangent_period_q0
from continuum.fv.kernels_numba import kernel_eos
from continuum.models import declaration
from continuum.models.base import body_force_of, checked_values

TWO_PI = 2.0 * math.pi
RK4_IMAG_LIMIT = 2.0      # |lambda dt| we allow on the imaginary axis (RK4 is stable to 2.83)
RK4_REAL_LIMIT = 2.0      # |lambda dt| on the negative real axis (RK4 is stable to 2.78)
RE_CELL_MAX = 3.0         # largest cell Reynolds number (c_s + |w|) dz R/(1+chi) accepted. Measured at
                          # Gamma = 1.2, T = R = 10: 100 cells lose positivity; 200 cells run but carry a
                          # spurious Floquet mode at q >= 0.6 (shock under-resolved); 300/400/600 agree.
MIN_NZ = 16
PLAIN_RATE = 0.5          # plain periods go on past newton_from while each cuts the residual at least this much


@dataclass(frozen=True)
class Column:
    """The 1D bouncing problem: a model (by name; its declaration gives the EOS, viscosity and the
    parameters' defaults and ranges), parameter values, the drive Γ, the lid height H, the mean density."""
    model: str = "A"
    params: tuple = ()          # (name, value) pairs; parameters not given take their declared defaults
    gamma: float = 1.2
    H: float = 10.0
    mean_density: float = 0.5

    @classmethod
    def of(cls, model: str = "A", *, gamma: float = 1.2, H: float = 10.0, mean_density: float = 0.5,
           **params) -> "Column":
        return cls(model, tuple(sorted((k, float(v)) for k, v in params.items())), float(gamma), float(H),
                   float(mean_density))

    @property
    def decl(self):
        return declaration(self.model)

    @property
    def values(self) -> dict:
        given = dict(self.params)
        unknown = set(given) - set(self.decl.PARAMETERS)
        if unknown:
            raise InputError(f"stability: {sorted(unknown)[0]!r} is not a parameter of model {self.model}; "
                             f"allowed: {', '.join(self.decl.PARAMETERS)}")
        return {n: given.get(n, f.default) for n, f in self.decl.PARAMETERS.items()}

    def __getattr__(self, name):  # parameter values as attributes: m.T, m.R
        if name.startswith("_") or name in ("model", "params"):
            raise AttributeError(name)
        values = self.values
        if name in values:
            return values[name]
        raise AttributeError(name)

    @property
    def eos(self):
        """The model's numba pressure law, with the stable identity that lets the kernels' disk cache hit."""
        return kernel_eos(self.decl.eos)

    @property
    def eos_params(self) -> np.ndarray:
        return np.asarray(self.decl.eos_parameters(self.values), dtype=np.float64)

    @property
    def nu(self) -> float:
        return float(self.decl.viscosity(self.values)[0])

    @property
    def chi(self) -> float:
        return float(self.decl.viscosity(self.values)[1])

    @property
    def rho_max(self) -> float:
        return float(self.decl.rho_max(self.values)) if hasattr(self.decl, "rho_max") else math.inf

    def c2(self, rho):
        """Sound speed squared c² = dP/dρ of the model's pressure law."""
        return self.decl.eos(rho, self.eos_params)[1]

    def check(self) -> "Column":
        """Parameters inside their declared ranges, a bouncing-column model, a sensible column."""
        decl = self.decl
        checked_values(decl, self.values)
        if hasattr(decl, "relax") or not _bounces(decl):
            raise InputError(f"stability: model = {self.model!r} is invalid; allowed: a model without relaxation "
                             "whose body force is the vibration Γ sin t − 1 (model A)")
        if not (self.gamma >= 0 and math.isfinite(self.gamma)):
            raise InputError(f"stability: gamma = {self.gamma!r} is invalid; allowed: gamma >= 0")
        if not (self.H > 0 and math.isfinite(self.H)):
            raise InputError(f"stability: height = {self.H!r} is invalid; allowed: height > 0")
        if not (0 < self.mean_density < 1):
            raise InputError(f"stability: mean_density = {self.mean_density!r} is invalid; allowed: 0 < mean_density < 1")
        check_case = getattr(decl, "check_case", None)
        if check_case is not None:
            check_case(self.values, {"derived": {"mean_density": self.mean_density}})
        return self

    def with_(self, **kw) -> "Column":
        values = {**dict(self.params), **{k: v for k, v in kw.items() if k not in ("gamma", "H", "mean_density")}}
        return Column.of(self.model, gamma=kw.get("gamma", self.gamma), H=kw.get("H", self.H),
                         mean_density=kw.get("mean_density", self.mean_density), **values)


def _bounces(decl) -> bool:
    """Is the model's body force the vibration of the bouncing column, (0, Γ sin t − 1)?"""
    return all(np.allclose(body_force_of(decl, t, 1.3), (0.0, 1.3 * math.sin(t) - 1.0), rtol=0, atol=1e-14)
               for t in (0.0, 0.7, 2.0))


# ----------------------------------------------------------------------------------------------
# numba kernels (the pressure law is the model's own numba `eos(rho, params)`, passed in)

@njit(cache=True)
def base_rhs(rho, w, t, dz, eos, p, nu, chi, gamma, drho, dw):
    """Semi-discrete RHS of the 1D model (see module doc). w has nz+1 faces, w[0] = w[nz] = 0."""
    n = rho.shape[0]
    g = gamma * math.sin(t) - 1.0
    inv = 1.0 / dz
    for i in range(n):
        drho[i] = 0.0
    for j in range(1, n):
        F = w[j] * 0.5 * (rho[j - 1] + rho[j]) * inv
        drho[j - 1] -= F
        drho[j] += F
    nuv = nu * (1.0 + chi) * inv * inv
    dw[0] = 0.0
    dw[n] = 0.0
    for j in range(1, n):
        rb = 0.5 * (rho[j - 1] + rho[j])
        dP = eos(rho[j], p)[0] - eos(rho[j - 1], p)[0]
        adv = (w[j + 1] * w[j + 1] - w[j - 1] * w[j - 1]) * 0.25 * inv
        dw[j] = g - dP * inv / rb - adv + nuv * (w[j + 1] - 2.0 * w[j] + w[j - 1])


@njit(cache=True)
def _check_state(rho, w, eos, p, rmax, dz, dt):
    """Return (code, index, cfl): code 0 ok, 1 nan, 2 rho<=0, 3 rho>=rho_max, 4 acoustic CFL broken."""
    n = rho.shape[0]
    cmax = 0.0
    for i in range(n):
        r = rho[i]
        if not (r == r):
            return 1, i, 0.0
        if r <= 0.0:
            return 2, i, 0.0
        if r >= rmax:
            return 3, i, 0.0
        c = math.sqrt(eos(r, p)[1])
        wa = 0.5 * (abs(w[i]) + abs(w[i + 1]))
        if not (wa == wa):
            return 1, i, 0.0
        if c + wa > cmax:
            cmax = c + wa
    cfl = cmax * dt / dz
    if cfl > 2.0:  # RK4 with centred differences: |lambda| dt <= cfl * (1 or 2); stop well before 2.83
        return 4, -1, cfl
    return 0, -1, cfl


@njit(cache=True)
def rk4_periods(rho, w, t0, dt, nsteps, dz, eos, p, rmax, nu, chi, gamma, stages, store):
    """Advance (rho, w) by nsteps RK4 steps in place from t0. If store, stages[k, s, :] gets the
    stage state (rho then w) of step k, stage s (what the tangent-linear integration needs).
    Returns (code, step, index, max_cfl)."""
    n = rho.shape[0]
    k1r = np.empty(n); k2r = np.empty(n); k3r = np.empty(n); k4r = np.empty(n)
    k1w = np.empty(n + 1); k2w = np.empty(n + 1); k3w = np.empty(n + 1); k4w = np.empty(n + 1)
    yr = np.empty(n); yw = np.empty(n + 1)
    maxcfl = 0.0
    for k in range(nsteps):
        t = t0 + k * dt
        code, idx, cfl = _check_state(rho, w, eos, p, rmax, dz, dt)
        if code != 0:
            return code, k, idx, cfl
        if cfl > maxcfl:
            maxcfl = cfl
        if store:
            stages[k, 0, :n] = rho; stages[k, 0, n:] = w
        base_rhs(rho, w, t, dz, eos, p, nu, chi, gamma, k1r, k1w)
        for i in range(n): yr[i] = rho[i] + 0.5 * dt * k1r[i]
        for i in range(n + 1): yw[i] = w[i] + 0.5 * dt * k1w[i]
        if store:
            stages[k, 1, :n] = yr; stages[k, 1, n:] = yw
        base_rhs(yr, yw, t + 0.5 * dt, dz, eos, p, nu, chi, gamma, k2r, k2w)
        for i in range(n): yr[i] = rho[i] + 0.5 * dt * k2r[i]
        for i in range(n + 1): yw[i] = w[i] + 0.5 * dt * k2w[i]
        if store:
            stages[k, 2, :n] = yr; stages[k, 2, n:] = yw
        base_rhs(yr, yw, t + 0.5 * dt, dz, eos, p, nu, chi, gamma, k3r, k3w)
        for i in range(n): yr[i] = rho[i] + dt * k3r[i]
        for i in range(n + 1): yw[i] = w[i] + dt * k3w[i]
        if store:
            stages[k, 3, :n] = yr; stages[k, 3, n:] = yw
        base_rhs(yr, yw, t + dt, dz, eos, p, nu, chi, gamma, k4r, k4w)
        for i in range(n):
            rho[i] += dt / 6.0 * (k1r[i] + 2.0 * k2r[i] + 2.0 * k3r[i] + k4r[i])
        for i in range(n + 1):
            w[i] += dt / 6.0 * (k1w[i] + 2.0 * k2w[i] + 2.0 * k3w[i] + k4w[i])
    code, idx, cfl = _check_state(rho, w, eos, p, rmax, dz, dt)
    if code != 0:
        return code, nsteps, idx, cfl
    return 0, nsteps, -1, max(maxcfl, cfl)


# ----------------------------------------------------------------------------------------------
# Python layer

_LIMITS = {1: "NaN in the state", 2: "density <= 0 (positivity)", 3: "density >= rho_max of the pressure law (b*rho >= 1 for model A)",
           4: "acoustic CFL > 2 (RK4 stability)"}


@dataclass
class Grid1D:
    nz: int
    H: float

    @property
    def dz(self) -> float:
        return self.H / self.nz

    @property
    def zc(self) -> np.ndarray:
        return (np.arange(self.nz) + 0.5) * self.dz

    @property
    def zf(self) -> np.ndarray:
        return np.arange(self.nz + 1) * self.dz


def min_cells(m: Column, wmax: float = 0.0) -> int:
    """Fewest cells that keep the cell Reynolds number (c_s + |w|) dz R/(1+chi) below RE_CELL_MAX.

    c_s is the sound speed at twice the mean density (below rho_max; sqrt(T) for model A with b = 0);
    wmax a velocity scale (default 2.5 (1 + Gamma): the largest |w0| measured in the T = R = 10 base
    states, Gamma <= 1.5). R/(1+chi) is 1/(nu (1+chi)) of the model's viscosity."""
    cs = math.sqrt(m.c2(min(0.999 * m.rho_max, 2 * m.mean_density)))
    u = cs + max(wmax, 2.5 * (1.0 + m.gamma))
    return max(MIN_NZ, int(math.ceil(m.H * u / (m.nu * (1.0 + m.chi) * RE_CELL_MAX))))


def check_grid(m: Column, nz: int) -> None:
    need = min_cells(m)
    if nz < need:
        raise InputError(f"stability: nz = {nz} is too coarse; allowed: nz >= {need} "
                         f"(cell Reynolds number (c_s + 2.5(1+Gamma)) dz R/(1+chi) <= {RE_CELL_MAX:g})")


def hydrostatic(m: Column, grid: Grid1D, g: float = 1.0) -> np.ndarray:
    """The discrete hydrostatic state of the scheme (steady when Gamma = 0) with the given mean density.

    Cell to cell: P(rho_{i+1}) + dz g rho_{i+1}/2 = P(rho_i) - dz g rho_i/2 (exact balance of the
    staggered pressure gradient against gravity)."""
    from scipy.optimize import brentq

    dz, n = grid.dz, grid.nz
    eos, p = m.eos, m.eos_params
    ideal = _ideal_gas_temperature(m)
    if ideal is not None:  # P = Tρ: closed form
        f = (ideal - 0.5 * dz * g) / (ideal + 0.5 * dz * g)
        rho = f ** np.arange(n)
        return rho * m.mean_density / rho.mean()

    def column(r0):
        r = np.empty(n)
        r[0] = r0
        for i in range(n - 1):
            rhs = eos(r[i], p)[0] - 0.5 * dz * g * r[i]
            r[i + 1] = brentq(lambda x: eos(x, p)[0] + 0.5 * dz * g * x - rhs, 0.0, r[i], xtol=1e-15, rtol=1e-15)
        return r

    rmax = (1.0 - 1e-12) * m.rho_max if math.isfinite(m.rho_max) else m.mean_density * n  # the whole mass in the bottom cell
    r0 = brentq(lambda r0: column(r0).mean() - m.mean_density, m.mean_density, rmax, xtol=1e-15, rtol=1e-15)
    return column(r0)


@dataclass
class BaseState:
    """A time-periodic base state on a fixed RK4 time grid, with its stage states stored."""
    model: Column
    grid: Grid1D
    nsteps: int                 # RK4 steps per period
    y0: np.ndarray              # state (rho[nz], w[nz+1]) at t = 0 (mod 2 pi)
    stages: np.ndarray | None   # (nsteps, 4, 2 nz + 1) stage states over one period, or None
    residual: float             # |Phi(y0) - y0|_inf / |y0|_inf
    max_cfl: float
    newton_iters: int = 0
    periods_integrated: int = 0
    history: list = field(default_factory=list)
    coef: np.ndarray | None = field(default=None, repr=False)   # tangent.coefficients, made on first use

    @property
    def dt(self) -> float:
        return TWO_PI / self.nsteps

    @property
    def rho0(self) -> np.ndarray:
        return self.y0[: self.grid.nz]

    @property
    def w0(self) -> np.ndarray:
        return self.y0[self.grid.nz:]

    def info(self) -> dict:
        return {"nz": self.grid.nz, "dz": self.grid.dz, "nsteps_per_period": self.nsteps, "dt": self.dt,
                "periodicity_residual": self.residual, "max_cfl": self.max_cfl,
                "newton_iterations": self.newton_iters, "periods_integrated": self.periods_integrated}

    def sample(self, nphase: int = 64):
        """(t, rho[nphase, nz], w[nphase, nz+1]) at nphase equally spaced times over one period."""
        if self.stages is None:
            raise ValueError("base state stored without stages")
        n = self.grid.nz
        idx = np.linspace(0, self.nsteps, nphase, endpoint=False).astype(int)
        t = idx * self.dt
        return t, self.stages[idx, 0, :n].copy(), self.stages[idx, 0, n:].copy()


def _args(m: Column, grid: Grid1D):
    return (grid.dz, m.eos, m.eos_params, m.rho_max, m.nu, m.chi, m.gamma)


def advance(m: Column, grid: Grid1D, y: np.ndarray, nsteps: int, periods: int = 1, store: bool = False,
            t0: float = 0.0):
    """Integrate `periods` periods from y (copy); returns (y_end, stages_of_last_period or None, max_cfl)."""
    n = grid.nz
    rho = np.array(y[:n], dtype=float)
    w = np.array(y[n:], dtype=float)
    dt = TWO_PI / nsteps
    stages = np.empty((nsteps, 4, 2 * n + 1)) if store else np.empty((1, 4, 2 * n + 1))
    maxcfl = 0.0
    for p in range(periods):
        st = store and p == periods - 1
        code, k, idx, cfl = rk4_periods(rho, w, t0 + p * TWO_PI, dt, nsteps, *_args(m, grid), stages, st)
        if code != 0:
            where = f"z = {grid.zc[idx]:.4g}" if idx >= 0 else "whole column"
            raise SolverBlowUp(f"1D base state: {_LIMITS[code]} at t = {t0 + p * TWO_PI + k * dt:.6g}, {where} "
                               f"(nz = {n}, {nsteps} steps/period, cfl = {cfl:.3g}); use more steps or cells")
        maxcfl = max(maxcfl, cfl)
    return np.concatenate([rho, w]), (stages if store else None), maxcfl


def steps_for(m: Column, grid: Grid1D, umax: float, cfl: float = 1.0) -> int:
    """RK4 steps per period from the acoustic (c_s+|w|) and viscous limits."""
    dz = grid.dz
    dt_a = cfl * dz / umax
    dt_v = RK4_REAL_LIMIT * 0.8 * dz * dz / (4.0 * m.nu * (1.0 + m.chi))
    return int(math.ceil(TWO_PI / min(dt_a, dt_v)))


def _speed(m: Column, y: np.ndarray, n: int) -> float:
    rho, w = y[:n], y[n:]
    return float(np.max(np.sqrt(m.c2(rho))) + np.max(np.abs(w)))


def base_state(m: Column, nz: int, *, nsteps: int | None = None, cfl: float = 1.0, tol: float = 1e-10,
               warm_periods: int = 60, max_newton: int = 12, newton_from: float = 1e-5, y_init: np.ndarray | None = None,
               store: bool = True, check_resolution: bool = True) -> BaseState:
    """Periodic base state: `warm_periods` periods of integration, then Newton-Krylov polish to `tol`.

    The step count per period is fixed from the largest c_s + |w| met while warming up (with `cfl`),
    unless `nsteps` is given."""
    from scipy.sparse.linalg import LinearOperator, gmres

    m.check()
    if nz < MIN_NZ:
        raise InputError(f"stability: nz = {nz} is too small; allowed: nz >= {MIN_NZ}")
    if check_resolution:
        check_grid(m, nz)
    grid = Grid1D(nz, m.H)
    y = hydrostatic(m, grid) if y_init is None else np.asarray(y_init, float).copy()
    y = np.concatenate([y, np.zeros(nz + 1)]) if y.size == nz else y
    history = []
    if nsteps is None:
        umax = _speed(m, y, nz) + m.gamma * 2.0
        nsteps = steps_for(m, grid, umax, cfl)
        for _ in range(3):  # adapt the fixed step count to the speeds actually met
            y1, st, _ = advance(m, grid, y, nsteps, 1, store=True)
            sp = max(_speed(m, st[k, 0], nz) for k in range(0, nsteps, max(1, nsteps // 64)))
            new = steps_for(m, grid, sp, cfl)
            y = y1
            if new <= nsteps:
                break
            nsteps = new
        periods = 1
    else:
        periods = 0
    # integrate until the period map has contracted the transient (or warm_periods is used up); while
    # it contracts fast (PLAIN_RATE per period) plain periods are cheaper than Newton (a tangent matvec
    # costs about a period, and GMRES needs 80-240 of them per Newton step where J - I is ill-conditioned)
    res = np.inf
    for _ in range(warm_periods):
        y1, _, _ = advance(m, grid, y, nsteps, 1)
        periods += 1
        res = float(np.max(np.abs(y1 - y)) / np.max(np.abs(y1)))
        history.append(res)
        y = y1
        rate = history[-1] / history[-2] if len(history) >= 2 and history[-2] > 0 else 1.0
        if res < 0.5 * tol or (res < newton_from and rate > PLAIN_RATE):
            break
    it = 0
    while True:
        y1, st, cflmax = advance(m, grid, y, nsteps, 1, store=True)
        periods += 1
        r = y1 - y
        res = float(np.max(np.abs(r)) / np.max(np.abs(y)))
        history.append(res)
        if res < tol or it >= max_newton:
            break
        # Newton: (J - I) dy = -(Phi(y) - y), J the exact tangent-linear period map at q = 0
        def mv(v, st=st):
            return tangent_period_q0(m, grid, nsteps, st, v) - v
        A = LinearOperator((r.size, r.size), matvec=mv, dtype=float)
        dy, info = gmres(A, -r, rtol=1e-2 * min(1.0, res), restart=80, maxiter=3)
        dy[nz] = 0.0
        dy[-1] = 0.0
        dy[:nz] -= dy[:nz].mean()  # J - I is singular along the orbit family (mass): stay at this mass
        lam = 1.0  # backtrack: keep the density positive (and below rho_max)
        while np.min(y[:nz] + lam * dy[:nz]) <= 0 or np.max(y[:nz] + lam * dy[:nz]) >= m.rho_max:
            lam *= 0.5
        y_try = y + lam * dy
        try:
            advance(m, grid, y_try, nsteps, 1)
            y = y_try
        except SolverBlowUp:  # the Newton step left the basin: fall back on plain integration
            y = y1
        it += 1
    if res > max(tol, 1e-8):
        raise SolverBlowUp(f"1D base state: Newton did not reach periodicity ({res:.3g} > {max(tol, 1e-8):g}) "
                           f"after {it} iterations (nz = {nz}, Gamma = {m.gamma})")
    return BaseState(m, grid, nsteps, y, st if store else None, res, cflmax, it, periods, history)


def _ideal_gas_temperature(m: Column) -> float | None:
    """T when the model's pressure law is P = Tρ (constant c² = P/ρ), else None."""
    rho = np.array([0.1, 0.3, 0.7]) * min(1.0, 0.999 * m.rho_max)
    P, c2 = m.eos(rho, m.eos_params)
    T = float(c2[0])
    return T if np.allclose(c2, T, rtol=1e-14, atol=0) and np.allclose(P, T * rho, rtol=1e-14, atol=0) else None
