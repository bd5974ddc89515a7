"""Time steppers: separate objects acting on a `Scheme`.

- `Explicit`: SSP-RK3 (Shu–Osher) on everything; the step obeys the advective limit
  Σ(|v|+c)/h · dt ≤ cfl and the viscous one (the SSP-RK3 real-axis bound 2.51, used as 2).
- `ExplicitRK2`: SSP-RK2 (Heun) on everything, two stages instead of three, the same limits
  (its SSP coefficient is 1 as well; its real-axis bound is exactly 2).
- `IMEX`: Strang splitting  V(dt/2) · H(dt) · V(dt/2), H = SSP-RK3 on the hyperbolic part
  and the body force, V = the L-stable SDIRK2 viscous step solved exactly (sine/Fourier
  transform for χ = 0, sparse LU otherwise). Only the advective limit remains. For a model with an
  energy equation the order is H(dt/2) · T(dt) · H(dt/2): H the explicit kernels without transport,
  T the implicit transport substep (`continuum.fv.implicit_energy`: conduction · viscosity · conduction,
  SDIRK2, coefficients at the step's extrapolated midpoint, energy in flux form), one solve per step.

- `Auto`: explicit SSP-RK3 steps, IMEX steps only where the explicit viscous limit binds
  (always explicit for a model with an energy equation: its transport depends on the state);
  `AutoRK2` the same with SSP-RK2 explicit steps (and its viscous bound).

A model with a stiff local source (`has_relax`) gets it as the outermost Strang
substeps R(dt/2) ... R(dt/2) in both steppers (exact/implicit update from the model).
Both are second order in time for smooth flow.
"""
from __future__ import annotations

import numpy as np

from granconv.errors import InputError

VISC_STABLE = 2.0  # |dt λ| allowed for SSP-RK3 on the negative real axis (true bound ≈ 2.51)
VISC_STABLE_RK2 = 1.5  # the same for SSP-RK2 (true real-axis bound 2, reached only in a cusp)


class _Base:
    name = "?"

    def __init__(self, scheme, cfl: float = 0.4):
        self.s = scheme
        self.cfl = float(cfl)
        shape = (scheme.nvar, scheme.grid.nz, scheme.grid.nx)
        self._U1 = np.empty(shape)
        self._U2 = np.empty(shape)
        self._Ur = np.empty(shape)

    def _relax(self, U, t, h, out=None, scan=False):
        """The model's stiff relaxation over h into out (in place without out); U itself if it has none."""
        if not self.s.model.has_relax or h == 0.0:
            return U
        return self.s.relax(U, U if out is None else out, t, h, scan=scan)

    def _runge_kutta(self, U, t, dt, viscous, scan=False, relax=None):
        """SSP-RK3 (Shu–Osher) from U over dt; a new array (U is not modified); `scan`, `relax` (the relaxation
        (t, h) applied to the result): see Scheme.stage (`relax_after`)."""
        s, U1, U2 = self.s, self._U1, self._U2
        out = np.empty_like(U)
        s.stage(U, U, U1, t, dt, 0.0, 1.0, 1.0, viscous)                 # U1 = U + dt L(U)
        s.stage(U, U1, U2, t + dt, dt, 0.75, 0.25, 1.0, viscous)         # U2 = ¾U + ¼(U1 + dt L(U1))
        # (U + 2 U3*)/3, not U/3 + (2/3) U3*: fl(1/3) + fl(2/3) = 1 − 2⁻⁵⁴ would drift the mass systematically
        s.stage(U, U2, out, t + 0.5 * dt, dt, 1.0, 2.0, 3.0, viscous, scan=scan, relax_after=relax)
        s.end_step()
        return out

    def limits(self, rate: float) -> tuple[float, float]:
        """(advective dt limit, viscous dt limit) for the current advective rate."""
        raise NotImplementedError

    def dt_allowed(self, rate: float) -> float:
        adv, visc = self.limits(rate)
        return min(adv, visc)


class Explicit(_Base):
    name = "explicit"
    stages = 3

    def limits(self, rate):
        adv = self.cfl / rate if rate > 0 else np.inf
        vr = self.s.viscous_rate()
        visc = VISC_STABLE / vr if vr > 0 else np.inf
        return adv, visc

    def step(self, U, t, dt):
        """One step; the last stage also relaxes (if the model has a relaxation) and scans the new state."""
        relax = self.s.model.has_relax and dt != 0.0
        if relax:
            U = self._relax(U, t, 0.5 * dt, out=self._Ur)
        return self._runge_kutta(U, t, dt, viscous=True, scan=True,
                                 relax=(t + 0.5 * dt, 0.5 * dt) if relax else None)


class ExplicitRK2(Explicit):
    name = "explicit-rk2"
    stages = 2

    def limits(self, rate):
        """As `Explicit`, but the viscous bound is 1.5: SSP-RK2's stability region reaches −2 on the real axis
        only in a cusp, and advection adds imaginary parts (at 2 the MMS run on 64 × 32 blows up)."""
        adv, visc = super().limits(rate)
        return adv, visc * (VISC_STABLE_RK2 / VISC_STABLE)

    def _runge_kutta(self, U, t, dt, viscous, scan=False, relax=None):
        """SSP-RK2 from U over dt; a new array."""
        s, U1 = self.s, self._U1
        out = np.empty_like(U)
        s.stage(U, U, U1, t, dt, 0.0, 1.0, 1.0, viscous)                  # U1 = U + dt L(U)
        s.stage(U, U1, out, t + dt, dt, 1.0, 1.0, 2.0, viscous, scan=scan,
                relax_after=relax)  # (U + U1 + dt L(U1)) / 2, relaxed
        s.end_step()
        return out


class IMEX(_Base):
    name = "imex"
    stages = 3

    def __init__(self, scheme, cfl: float = 0.4):
        super().__init__(scheme, cfl)
        self.visc = self.transport = None
        if scheme.has_energy:  # state-dependent transport: the frozen-coefficient sparse substep
            from continuum.fv.implicit_energy import ImplicitTransport
            self.transport = ImplicitTransport(scheme)
            return
        from continuum.fv.viscous import make_viscous  # scipy.fft / sparse: imported only when needed
        m = scheme.model
        self.visc = make_viscous(scheme.grid, m.nu, m.chi, scheme.periodic)

    def limits(self, rate):
        return (self.cfl / rate if rate > 0 else np.inf), np.inf

    def _viscous(self, U, h):
        if self.visc is None:
            return U
        u, w = self.visc.step(U[1] / U[0], U[2] / U[0], h)
        U[1] = U[0] * u
        U[2] = U[0] * w
        return U

    def step(self, U, t, dt):
        h = 0.5 * dt
        if self.s.model.has_relax:
            U = self._relax(U, t, h, out=self._Ur)
        elif self.visc is not None:
            U = U.copy()
        if self.transport is not None:  # H(dt/2) T(dt) H(dt/2): one transport solve per step (module doc)
            U = self._runge_kutta(U, t, h, viscous=False)
            U = self.transport.midpoint_substep(U, dt)
            U = self._runge_kutta(U, t + h, h, viscous=False)
            return self._relax(U, t + h, h)
        U = self._viscous(U, h)
        U = self._runge_kutta(U, t, dt, viscous=False)
        U = self._viscous(U, h)
        return self._relax(U, t + h, h)


class Auto(_Base):
    """Explicit SSP-RK3 steps where they are stable, IMEX steps only where the viscous limit binds.

    The step size is the advective one alone (as IMEX); each step is explicit when dt is within
    the explicit viscous limit, otherwise IMEX. Both are the same SSP-RK3 for the hyperbolic part,
    so a switch between steps costs nothing in accuracy. IMEX's viscous solver is built on first use.
    """
    name = "auto"
    stages = 3
    explicit_cls, visc_bound = Explicit, VISC_STABLE

    def __init__(self, scheme, cfl: float = 0.4):
        super().__init__(scheme, cfl)
        self.explicit = self.explicit_cls(scheme, cfl)
        self._imex = None
        self.imex_steps = 0

    def limits(self, rate):
        if self.s.has_energy:  # state-dependent transport: no implicit step, the explicit limits
            return self.explicit.limits(rate)
        return (self.cfl / rate if rate > 0 else np.inf), np.inf

    def step(self, U, t, dt):
        if self.s.has_energy:
            return self.explicit.step(U, t, dt)
        vr = self.s.viscous_rate()
        if vr == 0.0 or dt * vr <= self.visc_bound:
            return self.explicit.step(U, t, dt)
        if self._imex is None:
            self._imex = IMEX(self.s, self.cfl)
        self.imex_steps += 1
        return self._imex.step(U, t, dt)


class AutoRK2(Auto):
    """As `Auto`, with SSP-RK2 explicit steps (2 stages; its viscous bound 1.5); IMEX steps stay SSP-RK3.
    Measured, not the default: on the model-B fit twin it moves the fitted μ by 9 % (docs/continuum.md)."""
    name = "auto-rk2"
    stages = 2
    explicit_cls, visc_bound = ExplicitRK2, VISC_STABLE_RK2


INTEGRATORS = {"auto": Auto, "explicit": Explicit, "explicit-rk2": ExplicitRK2, "imex": IMEX, "auto-rk2": AutoRK2}

# The step-choice policy of `auto` and `auto-rk2` (which step each takes where), versioned: a change of what
# they pick (e.g. implicit steps for a model with an energy equation) must rename the solve and fit stages
# that use them, or their outputs would be taken as up to date. Version 1 is the policy of every output
# hashed before versions existed; it adds nothing to a hash, so those outputs keep their names. Bump the
# entry (2, 3, ...) with the change of policy.
POLICY_VERSIONS = {"auto": 1, "auto-rk2": 1}
FIRST_POLICY = 1


def policy_settings(integrator: str) -> dict:
    """What a stage that steps with `integrator` adds to its hashed settings: {"integrator_policy": "NAME/V"} for
    a policy integrator past its first version, else nothing (the fixed steppers and version 1)."""
    version = POLICY_VERSIONS.get(integrator, FIRST_POLICY)
    return {} if version == FIRST_POLICY else {"integrator_policy": f"{integrator}/{version}"}


def make_integrator(name: str, scheme, cfl: float = 0.4):
    try:
        cls = INTEGRATORS[name]
    except KeyError:
        raise InputError(f"continuum.integrator = {name!r} is invalid; allowed: {', '.join(INTEGRATORS)}") from None
    return cls(scheme, cfl)
