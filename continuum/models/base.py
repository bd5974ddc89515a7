"""What the generic solver asks of a model (`ModelBase`), and that object built from a declaration.

The solver integrates, for the conservative variables U = (ρ, ρvx, ρvz),

    ∂t U + ∇·F(U) = (0, ρ a(t)) + ρ ν [∇²v + χ ∇(∇·v)]  (+ the model's local stiff source)

with the flux F built from the model's pressure law P(ρ). A model object supplies:

- `eos(rho, p)`          → (P, c²): a module-level numba function; `eos_params` is the float array `p`;
- `body_force(t)`        → uniform acceleration (ax, az) added to the momentum as ρ a;
- `nu`, `chi`            → kinematic viscosity and bulk factor of the viscous operator
                           (velocity form: ∂t v = ν[∇²v + χ∇(∇·v)], no slip on the walls);
- `relax_momentum(rho, mx, mz, t, h)` (optional, `has_relax = True`) → exact/implicit update of the
                           momenta over a step h for a stiff local source, in place (model B); by default
                           through the velocity hook `relax(rho, vx, vz, t, h)`;
- `rest_acceleration(rho)` → acceleration of the state at rest (for the initial profile);
- `rho_max`              → the density the pressure law forbids reaching (inf if none);
- `validate_grid(grid)`  → InputError if the grid cannot resolve the model.

A model with an energy equation (`has_energy = True`, declared by `ENERGY = True`, model C) adds a
fourth conserved variable E = ρ(T + |v|²/2) and replaces the constant viscosity by laws of the state,
all module-level numba functions of (ρ, T, p) called by `continuum.fv.kernels_energy`:
`eos(ρ, T, p)` → (P, c²) (c² the adiabatic sound speed), `transport` → (μ, λ, κ), `cooling` → D,
`wall_loss` → the energy flux into a wall; `pressure_slope(ρ, T, p)` = ∂P/∂ρ|_T and
`initial_temperature(values)` give the initial bed at rest (isothermal, hydrostatic);
`temperature_floor(values)` the T the scheme keeps the state above (see `kernels_energy`).
Optional: `cold_energy(ρ, p)` → e_c, a temperature-independent part of the internal energy per unit
mass (E = ρ(T + e_c + |v|²/2); the work of a barotropic pressure P_c with de_c/dρ = P_c/ρ² goes into
e_c, not T); without it e_c = 0. It must take arrays as well as numbers (branch-free numpy).

`DeclaredModel(declaration, case)` is that object for a model file `continuum/models/<name>.py`
(see `continuum.models` for what a declaration holds). A model file declares its numba laws with
`@law` (below): plain Python until first used, so that reading a case never imports numba.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from granconv.errors import InputError
from granconv.schema import check_value


class Law:
    """A model's law: a plain Python function, compiled by numba (`njit(cache=True)`) on first use.

    Importing numba costs ~0.7 s of CPU a process; with `@law` a process that only reads a case, checks
    input or prints help never pays it. The first call from Python compiles (or loads from the disk
    cache) `dispatcher`; a kernel takes the law as an argument (`continuum.fv.jit.kernel_eos` compiles
    its own copy of `py_func`), and a law that calls another law is typed through `_numba_type_`
    (numba asks an unknown global for it), so laws call laws as numba dispatchers do.
    """

    def __init__(self, py_func):
        self.py_func = py_func
        self._dispatcher = None
        functools.update_wrapper(self, py_func)

    @property
    def dispatcher(self):
        """The law compiled by numba with the disk cache (made once, on first use)."""
        if self._dispatcher is None:
            from granconv.numba_import import numba

            self._dispatcher = numba.njit(cache=True)(self.py_func)
        return self._dispatcher

    @property
    def _numba_type_(self):
        return self.dispatcher._numba_type_

    def __call__(self, *args):
        return self.dispatcher(*args)

    def __repr__(self):
        return f"<law {self.py_func.__module__}.{self.py_func.__qualname__}>"


def law(py_func) -> Law:
    """Declare a model's numba law (see `Law`): `@law` above a function of floats and arrays."""
    return Law(py_func)


class ModelBase:
    name = "?"
    eos = None  # the model's numba pressure law eos(rho, p) -> (P, c²)
    has_relax = False

    def __init__(self, case: dict):
        self.case = case
        self.eos_params = np.zeros(2)
        self.nu = 0.0
        self.chi = 0.0
        self.rho_max = math.inf

    # -- physics -------------------------------------------------------------------
    def body_force(self, t: float) -> tuple[float, float]:
        return 0.0, 0.0

    def rest_acceleration(self, rho):
        """Vertical acceleration acting on the bed at rest (before the drive starts)."""
        return -1.0 + 0.0 * rho

    def relax(self, rho, vx, vz, t: float, h: float) -> None:  # pragma: no cover - model B
        """Advance vx, vz in place over h for the stiff local source (no-op by default)."""

    def relax_momentum(self, rho, mx, mz, t: float, h: float) -> None:
        """Advance ρvx, ρvz in place over h for the stiff local source (the solver's entry): by default
        through `relax` on the velocities."""
        vx, vz = mx / rho, mz / rho
        self.relax(rho, vx, vz, t, h)
        np.multiply(rho, vx, out=mx)
        np.multiply(rho, vz, out=mz)

    has_energy = False
    nvar = 3

    def rest_c2(self, rho):
        """dP/dρ of the bed at rest (the hydrostatic initial profile solves dP/dz = ρ a_rest)."""
        return self.eos(rho, self.eos_params)[1]

    def pressure(self, rho):
        return self.eos(np.asarray(rho, float), self.eos_params)[0]

    def sound_speed(self, rho):
        return np.sqrt(self.eos(np.asarray(rho, float), self.eos_params)[1])

    # -- checks --------------------------------------------------------------------
    def stokes_layer(self) -> float:
        """Thickness δ = sqrt(2ν/ω) of the oscillating (Stokes) boundary layer, ω = 1."""
        return math.sqrt(2.0 * self.nu) if self.nu > 0 else math.inf

    def resolution_cells(self, width: float, height: float) -> tuple[int, int]:
        """The coarsest (nx, nz) that `validate_grid` accepts: one cell per Stokes layer (at least 3).

        "No more model than the scene needs": a fitted R ≈ 0.2 (δ ≈ 3 g/ω²) needs ~50× fewer
        cells than R = 10 (δ ≈ 0.45 g/ω²) in the same box.
        """
        d = self.stokes_layer()
        if not math.isfinite(d):
            return 3, 3
        def cells(L):
            n = max(3, math.ceil(L / d))
            return n if L / n <= d else n + 1  # rounding of L / d
        return cells(width), cells(height)

    def validate_grid(self, grid, periodic_x: bool = False, key_prefix: str = "continuum") -> None:
        """Grid criterion: the Stokes layer δ = sqrt(2ν/ω) must span at least one cell, max(dx, dz) ≤ δ.

        With fewer cells the no-slip layers at the walls (where the drive couples into
        the flow) are not represented at all; one cell per δ is the coarsest grid on
        which the second-order wall stencil still sees the layer.
        """
        d = self.stokes_layer()
        for key, n, h, L in (("nx", grid.nx, grid.dx, grid.width), ("nz", grid.nz, grid.dz, grid.height)):
            if key == "nx" and periodic_x:  # no side walls, no side-wall layer
                continue
            if h > d:
                need = math.ceil(L / d)
                raise InputError(f"{key_prefix}.{key} = {n} is too coarse for the viscous layer: "
                                 f"cell {h:.3g} > Stokes layer sqrt(2*nu) = {d:.3g}; allowed: {key} >= {need}")

    def check_initial(self, rho: np.ndarray) -> None:
        """The initial density must stay below rho_max (b·ρ < 1 for model A)."""

    def describe(self) -> dict:
        """Parameters recorded in the solution's attributes."""
        return {"model": self.name, "nu": self.nu, "chi": self.chi, "rho_max": self.rho_max,
                "eos_params": [float(v) for v in self.eos_params]}


def checked_values(decl, values: dict) -> dict:
    """The declared parameters' values, each checked against its range (`InputError` names the key)."""
    out = {}
    for name, fld in decl.PARAMETERS.items():
        v = values[name]
        key = f"{decl.SECTION}.{name}"
        out[name] = float(v) if (fld.inf_ok and v == math.inf) else check_value(key, v, fld)
    return out


def parameter_values(decl, case: dict) -> dict:
    """Values of a model's parameters in a case (defaults resolved by the model's `resolve`)."""
    section = case.get(decl.SECTION, {})
    values = {n: section.get(n, fld.default) for n, fld in decl.PARAMETERS.items()}
    resolve = getattr(decl, "resolve", None)
    return checked_values(decl, resolve(values, case) if resolve else values)


@law
def no_cold_energy(rho, p):
    """e_c = 0: all of the internal energy is thermal (a model without `cold_energy`)."""
    return 0.0 * rho


def body_force_of(decl, t: float, gamma: float) -> tuple[float, float]:
    """The model's body force (none declared: no body force)."""
    f = getattr(decl, "body_force", None)
    return (0.0, 0.0) if f is None else f(t, gamma)


class DeclaredModel(ModelBase):
    """The solver's model object made from a declaration module and a validated case."""

    def __init__(self, decl, case: dict):
        super().__init__(case)
        self.decl = decl
        self.name = decl.NAME
        self.eos = decl.eos
        self.gamma = float(case["drive"]["gamma"])
        self.values = parameter_values(decl, case)
        self.eos_params = np.asarray(decl.eos_parameters(self.values), dtype=np.float64)
        self.nu, self.chi = (float(v) for v in decl.viscosity(self.values))
        self.rho_max = float(decl.rho_max(self.values)) if hasattr(decl, "rho_max") else math.inf
        self.has_relax = hasattr(decl, "relax_momentum")
        self.relax_params = decl.relax_parameters(self.values, self.gamma) if self.has_relax else None
        self.has_energy = bool(getattr(decl, "ENERGY", False))
        if self.has_energy:
            self.nvar = 4
            self.transport, self.cooling, self.wall_loss = decl.transport, decl.cooling, decl.wall_loss
            self.T_initial = float(decl.initial_temperature(self.values))
            self.temperature_floor = float(decl.temperature_floor(self.values))
            self.cold_energy = getattr(decl, "cold_energy", no_cold_energy)

    def cold_energy_of(self, rho):
        """The model's cold energy per unit mass e_c(ρ) on an array (0 when the model declares none)."""
        f = getattr(self.cold_energy, "py_func", self.cold_energy)
        return f(np.asarray(rho, float), self.eos_params) + 0.0 * np.asarray(rho, float)

    def __getattr__(self, name):  # parameter values as attributes: m.T, m.tau
        values = self.__dict__.get("values", {})
        if name in values:
            return values[name]
        raise AttributeError(name)

    def body_force(self, t: float) -> tuple[float, float]:
        return body_force_of(self.decl, t, self.gamma)

    def rest_acceleration(self, rho):
        f = getattr(self.decl, "rest_acceleration", None)
        if f is not None:
            return f(rho, self.values, self.gamma)
        return self.body_force(0.0)[1] + 0.0 * rho

    def rest_c2(self, rho):
        if self.has_energy:  # isothermal at the initial temperature
            return self.decl.pressure_slope(rho, self.T_initial, self.eos_params)
        return super().rest_c2(rho)

    def relax_coefficients(self, t: float, h: float) -> np.ndarray:
        """The declaration's coefficients of the relaxation over [t, t+h] (what `relax_momentum` takes)."""
        return self.decl.relax_coefficients(float(t), float(h), self.relax_params)

    def relax_momentum(self, rho, mx, mz, t: float, h: float) -> None:
        """The declaration's `relax_momentum` (ρvx is not relaxed)."""
        self.decl.relax_momentum(rho, mz, self.relax_coefficients(t, h))

    def resolution_cells(self, width: float, height: float) -> tuple[int, int]:
        own = getattr(self.decl, "resolution", None)
        if own is None:
            return super().resolution_cells(width, height)
        return own(self, width, height)

    def validate_grid(self, grid, periodic_x: bool = False, key_prefix: str = "continuum") -> None:
        own = getattr(self.decl, "grid_criterion", None)
        if own is None:
            return super().validate_grid(grid, periodic_x, key_prefix)
        return own(self, grid, periodic_x, key_prefix)

    def check_initial(self, rho: np.ndarray) -> None:
        f = getattr(self.decl, "check_initial", None)
        if f is not None:
            f(rho, self.values)

    def describe(self) -> dict:
        return {**super().describe(), **self.values, "gamma": self.gamma}
