"""The spatial discretisation: model + grid + boundary rule → right-hand side and limits.

State U has shape (3, nz, nx): ρ, ρvx, ρvz (conservative finite-volume cell averages); a model that
declares an energy equation (`has_energy`) adds E = ρ(T + |v|²/2): U is (4, nz, nx), the right-hand side
is `kernels_energy` (state-dependent transport, cooling, wall losses) and the scheme keeps the discrete
energy budget of every step (`budget`: work of the body force, bulk dissipation, wall losses).
`stage` is one Runge–Kutta stage out = (a·U0 + b·(Us + dt·L(Us)))/d with L = −∇·F(U) + ρ a(t)
(+ the explicit viscous term when asked); `rhs` evaluates L alone. Backends:

- "numba": the fused stage (`kernels_fused`, one compiled pass per stage; rows on `threads`
  cores with prange when threads > 1, default from the environment variable GRANCONV_THREADS);
- "numba-ops": the operators one by one (`kernels_numba`) and numpy for the RK combination
  (the former path, kept for the benchmark);
- "numpy": the straightforward reference (`kernels_numpy`).
"""
from __future__ import annotations

import math
import os

import numpy as np

from granconv.errors import InputError, SolverBlowUp

from continuum.fv import kernels_numpy

BACKENDS = ("numba", "numba-ops", "numpy")

BAD = {1: "NaN/inf in the state", 2: "density rho <= 0", 3: "density rho >= 1/b (pressure law diverges)",
       4: "temperature T <= 0"}


class Scheme:
    def __init__(self, model, grid, periodic: bool = False, backend: str = "numba", threads: int | None = None):
        if not periodic and grid.nx < 3:
            raise InputError(f"continuum.nx = {grid.nx} is too small for side walls; allowed: nx >= 3 (or periodic x)")
        if grid.nz < 3:
            raise InputError(f"continuum.nz = {grid.nz} is too small; allowed: nz >= 3")
        self.model, self.grid, self.periodic = model, grid, bool(periodic)
        self._trapezoid = None  # the time loop's trapezoid kernel (numba backends; numpy's expression otherwise)
        if backend in ("numba", "numba-ops"):
            from continuum.fv import kernels_numba
            from continuum.fv.kernels_fused import trapezoid_add, trapezoid_add_rows
            self.k = kernels_numba.NumbaKernels(model.eos)
            self._trapezoid, self._trapezoid_rows = trapezoid_add, trapezoid_add_rows
        elif backend == "numpy":
            self.k = kernels_numpy.NumpyKernels(model.eos)
        else:
            raise InputError(f"backend = {backend!r} is invalid; allowed: {', '.join(map(repr, BACKENDS))}")
        if threads is None:  # one run on several cores: GRANCONV_THREADS=2 (sweeps run one process per core)
            text = os.environ.get("GRANCONV_THREADS", "1")
            threads = int(text) if text.isdigit() else -1
        if not (isinstance(threads, int) and threads >= 1):
            raise InputError(f"threads (GRANCONV_THREADS) = {threads!r} is invalid; allowed: an integer >= 1")
        self.backend, self.threads = backend, threads
        self.has_energy = bool(getattr(model, "has_energy", False))
        self.nvar = 4 if self.has_energy else 3
        if self.has_energy:
            if backend == "numpy":
                raise InputError(f"backend = 'numpy' has no energy-equation kernels (model {model.name}); "
                                 "allowed: 'numba', 'numba-ops'")
            from continuum.fv.kernels_energy import EnergyKernels
            self.ek = EnergyKernels(model, grid)
            self._ek_inviscid = None
            self.stage_budget = np.zeros(3)   # the sources of the last L evaluation (work, dissipation, walls)
            self._b_last = np.zeros(4)        # the budget carried by the last stage's output (+ floor energy)
            self.budget = np.zeros(4)         # accumulated over the steps taken: work, dissipation, walls, floor
            self.floor_cells = 0              # cell-stages raised to the temperature floor
            self.t_min = float(model.temperature_floor)
            self._diff_rate = 0.0
            self._diff_face = 0.0
        # a 1D column (periodic, nx = 1) keeps the operator path: its dedicated column kernel is 7× faster
        # there than the row-sweeping fused stage (measured at nz = 1024: 44 against 297 µs per stage)
        self.fused = backend == "numba" and not (self.periodic and grid.nx == 1) and not self.has_energy
        self._L = None
        self._no_src = np.zeros((self.nvar, 1, 1))
        self.p = np.asarray(model.eos_params, dtype=np.float64)
        self.rmax = float(model.rho_max)
        shape = (grid.nz, grid.nx)
        self.u = np.zeros(shape)
        self.w = np.zeros(shape)
        self.c = np.zeros(shape)
        self.idx = 0.0 if (periodic and grid.nx == 1) else 1.0 / grid.dx
        self.idz = 1.0 / grid.dz
        self.forcing = None  # optional callable (t, U, out) adding a source (manufactured solutions)
        self.rhs_calls = 0
        self._rowscan = np.zeros((grid.nz, 3))  # the fused scan of a step's output, row by row
        self._scanned = None                    # (array, scan result) of the last fused scan, used once
        self._bands = None                      # row bands of the threaded fused stage (set on first use)
        self._relax_kernel = None               # the model's numba relaxation `relax_momentum`, for the one-pass kernels
        decl = getattr(model, "decl", None)
        if self.fused:
            from continuum.fv.jit import kernel_eos
            from continuum.fv import kernels_fused as kf
            if getattr(model, "has_relax", False) and hasattr(getattr(decl, "relax_momentum", None), "py_func"):
                self._relax_kernel = kernel_eos(decl.relax_momentum)
            # what the stage passes as its relaxation: the model's (always, so one compilation per model serves
            # stages with and without it), or a no-op for a model without one
            self._stage_relax = self._relax_kernel or kernel_eos(kf.no_relax)
            self._no_coef = np.zeros(1)

    # ------------------------------------------------------------------ operators
    def rhs(self, U: np.ndarray, t: float, out: np.ndarray, viscous: bool) -> np.ndarray:
        g, m = self.grid, self.model
        if self.has_energy:  # viscous=False: without transport (the implicit-transport stepper's explicit part)
            ax, az = m.body_force(t)
            ek = self.ek if viscous else self._inviscid_kernels()
            ek.rhs(U, out, self.stage_budget, g.dx, g.dz, float(ax), float(az), self.p, self.rmax, self.periodic)
            if self.forcing is not None:
                self.forcing(t, U, out)
            self.rhs_calls += 1
            return out
        self.k.primitives(U[0], U[1], U[2], self.u, self.w, self.c, self.p)
        ax, az = m.body_force(t)
        self.k.hyperbolic(U[0], self.u, self.w, self.c, out[0], out[1], out[2], g.dx, g.dz, float(ax), float(az),
                          self.p, self.rmax, self.periodic)
        if viscous and m.nu != 0.0:
            self.k.viscous(U[0], self.u, self.w, out[1], out[2], g.dx, g.dz, m.nu, m.chi, self.periodic)
        if self.forcing is not None:
            self.forcing(t, U, out)
        self.rhs_calls += 1
        return out

    def _inviscid_kernels(self):
        """The energy kernels with μ = λ = κ = 0 (`continuum.fv.inviscid_law`), built on first use."""
        if self._ek_inviscid is None:
            from continuum.fv.jit import kernel_eos
            from continuum.fv.kernels_energy import EnergyKernels
            from continuum.fv.inviscid_law import no_transport
            self._ek_inviscid = EnergyKernels(self.model, self.grid)
            self._ek_inviscid.transport = kernel_eos(no_transport)
        return self._ek_inviscid

    def stage(self, U0: np.ndarray, Us: np.ndarray, out: np.ndarray, t: float, dt: float,
              a: float, b: float, d: float, viscous: bool, scan: bool = False,
              relax_after: tuple[float, float] | None = None) -> np.ndarray:
        """out = (a·U0 + b·(Us + dt·L(Us, t))) / d, one Runge–Kutta stage (out must not alias Us).

        `relax_after` = (t_r, h): then out = the model's relaxation over [t_r, t_r + h] of that (as `relax`),
        done by the fused stage on each output row while it is in cache. With `scan` (a step's last stage),
        the fused stage also scans out row by row, and the next `scan(out)` returns that result instead of
        reading the grid again."""
        if relax_after is not None and not (self.fused and self._relax_kernel is not None):
            self.stage(U0, Us, out, t, dt, a, b, d, viscous)
            return self.relax(out, out, relax_after[0], relax_after[1], scan=scan)
        if not self.fused:
            if self._L is None:
                self._L = np.empty_like(Us)
            L = self.rhs(Us, t, self._L, viscous)
            np.divide(a * U0 + b * (Us + dt * L), d, out=out)
            if self.has_energy:  # the budget follows the same combination (U0 carries none)
                carried = 0.0 if Us is U0 else self._b_last
                b_out = np.zeros(4)
                b_out[:3] = dt * self.stage_budget
                self._b_last = b * (carried + b_out) / d
                added, count = self.ek.floor(out, self.t_min, self.p)
                self._b_last[3] += added * self.grid.dx * self.grid.dz
                self.floor_cells += count
            return out
        from continuum.fv import kernels_fused as kf
        g, m = self.grid, self.model
        ax, az = m.body_force(t)
        nu = m.nu if viscous else 0.0
        src = self._no_src
        if self.forcing is not None:
            if self._L is None:
                self._L = np.empty_like(Us)
            src = self._L
            src[...] = 0.0
            self.forcing(t, Us, src)
        coef = self._no_coef if relax_after is None else m.relax_coefficients(*relax_after)
        args = (self.k.eos, U0, Us, out, src, src is not self._no_src, float(a), float(b), float(d), float(dt),
                g.dx, g.dz, float(ax), float(az), self.p, self.rmax, nu, m.chi, self.periodic, bool(scan),
                self._rowscan, self._stage_relax, coef, relax_after is not None)
        if self.threads > 1:
            kf.fused_stage_rows(*args, self._threads_ready())
        else:
            kf.fused_stage(*args)
        self._scanned = (out, kf.reduce_scan(self._rowscan)) if scan else None
        self.rhs_calls += 1
        return out

    def _threads_ready(self) -> int:
        """The number of row bands of the threaded fused kernels, with numba's pool on that many threads
        (the first time: OpenMP's pool, see kernels_fused.prefer_openmp)."""
        from granconv.numba_import import numba
        if self._bands is None:
            from continuum.fv import kernels_fused as kf
            kf.prefer_openmp()
            self._bands = min(self.threads, numba.config.NUMBA_NUM_THREADS, self.grid.nz // 4 or 1)
        if numba.get_num_threads() != self._bands:
            numba.set_num_threads(self._bands)
        return self._bands

    def relax(self, U: np.ndarray, out: np.ndarray, t: float, h: float, scan: bool = False) -> np.ndarray:
        """out = U after the model's stiff relaxation over [t, t+h] (out may be U); `scan` as in `stage`."""
        m = self.model
        if self.fused and self._relax_kernel is not None:
            from continuum.fv import kernels_fused as kf
            args = (self._relax_kernel, U, out, m.relax_coefficients(t, h), out is not U, self.k.eos, bool(scan),
                    self._rowscan, self.p, self.rmax, self.idx, self.idz)
            if self.threads > 1:
                kf.relax_state_rows(*args, self._threads_ready())
            else:
                kf.relax_state(*args)
            self._scanned = (out, kf.reduce_scan(self._rowscan)) if scan else None
            return out
        if out is not U:
            out[...] = U
        m.relax_momentum(out[0], out[1], out[2], t, h)
        self._scanned = None
        return out

    def end_step(self) -> None:
        """A Runge–Kutta step is complete: add its energy budget (no-op without an energy equation)."""
        if self.has_energy:
            self.budget += self._b_last
            self._b_last = np.zeros(4)

    def total_energy(self, U: np.ndarray) -> float:
        return float(np.sum(U[3]) * self.grid.dx * self.grid.dz)

    def averaged(self, U: np.ndarray) -> np.ndarray:
        """What the time loop averages: U itself, or with an energy equation [ρ, ρvx, ρvz, E, ρT]
        (the thermal energy ρT = E − |ρv|²/2ρ − ρe_c(ρ), so that mean temperatures are ⟨ρT⟩/⟨ρ⟩ as in the
        coarse-graining, without the velocity variance within the averaging window)."""
        if not self.has_energy:
            return U
        cold = U[0] * self.model.cold_energy_of(U[0])
        return np.concatenate([U, (U[3] - 0.5 * (U[1] ** 2 + U[2] ** 2) / U[0] - cold)[None]])

    def add_trapezoid(self, integral: np.ndarray, U: np.ndarray, Un: np.ndarray, h: float) -> None:
        """integral += h·(averaged(U) + averaged(Un)), the time loop's trapezoid rule over one step: one
        compiled pass with a numba backend (`kernels_fused.trapezoid_add`, bitwise this numpy expression), on the
        scheme's threads with the fused stage."""
        A, An = self.averaged(U), self.averaged(Un)
        if self._trapezoid is None:
            integral += h * (A + An)
        elif self.threads > 1 and self.fused:
            self._trapezoid_rows(integral, A, An, float(h), self._threads_ready())
        else:
            self._trapezoid(integral, A, An, float(h))

    def viscous_rate(self) -> float:
        """Largest |eigenvalue| of the discrete viscous operator, ν(1+χ)·4(1/dx² + 1/dz²)
        (with state-dependent transport: that of the last scanned state)."""
        if self.has_energy:
            return self._diff_rate
        m = self.model
        return m.nu * (1.0 + m.chi) * 4.0 * (self.idx**2 + self.idz**2)

    def operator_viscous_rate(self) -> float:
        """The Gershgorin bound of the discrete diffusion of the last scanned state: `viscous_rate` with each
        cell's largest face coefficient (state-dependent transport; the same as `viscous_rate` otherwise)."""
        return self._diff_face if self.has_energy else self.viscous_rate()

    def velocities(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return U[1] / U[0], U[2] / U[0]

    # ------------------------------------------------------------------ checks
    def scan(self, U: np.ndarray) -> tuple[float, int, int, int]:
        """(advective rate Σ(|v|+c)/h, k, i of its max, bad code) — see `BAD`."""
        if self.has_energy:
            r, diff, face, k, i, code = self.ek.scan(U, self.p, self.rmax, self.idx, self.idz, self.periodic)
            self._diff_rate, self._diff_face = float(diff), float(face)
            return float(r), int(k), int(i), int(code)
        if self.fused:
            done, self._scanned = self._scanned, None
            if done is not None and done[0] is U:  # scanned by the stage (or relaxation) that made U
                r, k, i, code = done[1]
                return float(r), int(k), int(i), int(code)
            from continuum.fv.kernels_fused import scan_state
            r, k, i, code = scan_state(self.k.eos, U, self.p, self.rmax, self.idx, self.idz)
            return float(r), int(k), int(i), int(code)
        with np.errstate(all="ignore"):
            self.k.primitives(U[0], U[1], U[2], self.u, self.w, self.c, self.p)
        r, k, i, code = self.k.scan(U[0], self.u, self.w, self.c, self.p, self.rmax, self.idx, self.idz)
        return float(r), int(k), int(i), int(code)

    def where(self, k: int, i: int) -> str:
        g = self.grid
        return f"x = {(i + 0.5) * g.dx:.4g}, z = {(k + 0.5) * g.dz:.4g} (cell i={i}, k={k})"

    def blow_up(self, t: float, k: int, i: int, why: str) -> SolverBlowUp:
        return SolverBlowUp(f"t = {t:.6g} (cycle {t / (2 * math.pi):.3f}), at {self.where(k, i)}: {why}")

    def mass(self, U: np.ndarray) -> float:
        return float(np.sum(U[0]) * self.grid.dx * self.grid.dz)
