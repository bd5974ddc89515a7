"""The time loop: adaptive steps that land on phase-bin edges, averaging, checks, statistics.

Steps are planned per phase bin: with τ the time left to the next bin edge and
dt_a the allowed step, n = ceil(τ/dt_a) and dt = τ/n, so the step lands exactly
on each edge and stays constant inside a bin unless the limit tightens.
Averages over the last `average_cycles` periods are trapezoid integrals in time
(second order), per phase bin and per cycle. After every step the new state is
checked: NaN/inf, ρ ≤ 0, ρ ≥ ρmax, and the Courant number the step actually had
on the new state (> `cfl_hard` means the step was unstable) → SolverBlowUp. With step rejection
(`max_halvings`, on by default for a model with an energy equation) such a step is first discarded and
redone from the saved state as two half steps, recursively (the rejected step of adaptive ODE
solvers, Hairer, Nørsett & Wanner, Solving ODEs I, §II.4), the scheme's energy budget rolled back;
only when the halvings run out does it raise. A step is also cut before it is taken when it would
exceed DIFF_HARD × the stepper's viscous number on the discrete operator's own diffusive rate (the
Gershgorin bound with face coefficients, `Scheme.operator_viscous_rate`), which the per-cell rate
misses in a dilute cell beside a hot dense one (model C's gas under the lid). Steps neither rule
touches are the same as before, so a run that passed before is the same bit for bit.

With a `judge` (continuum.fv.convergence) the loop runs whole periods up to the judge's cap and
stops as soon as its criterion is met; an `accelerator` may replace the state at the end of a
period (a periodic-orbit accelerator of the period map, continuum.fv.accelerate).
"""
from __future__ import annotations

import math
import time as _time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from continuum.fv.scheme import BAD

TWO_PI = 2.0 * math.pi


@dataclass
class RunResult:
    U: np.ndarray                  # final state
    t: float
    bins: np.ndarray               # (nph, 3, nz, nx) phase-bin means over the averaging cycles
    cycles_mean: np.ndarray        # (ncyc_avg, 3, nz, nx) per-cycle means
    snap_t: np.ndarray
    snaps: np.ndarray              # (nsnap, 3, nz, nx)
    stats: dict = field(default_factory=dict)
    periods: int = 0               # whole periods integrated
    points: np.ndarray | None = None  # (nph, ...) states at the phases 2πk/N, mean over the averaging cycles


class _Diagnostics:
    """Step statistics and the once-per-bin-edge checks of mass drift and horizontal uniformity."""

    def __init__(self, scheme, U):
        self.scheme = scheme
        self.mass0 = scheme.mass(U)
        self.uni_scale = max(float(np.mean(np.abs(U[0]))), 1e-300)
        self.st = {"steps": 0, "dt_min": math.inf, "dt_max": 0.0, "visc_limited_steps": 0, "max_cfl": 0.0,
                   "mass_drift_max": 0.0, "nonuniformity_max": 0.0,
                   "rejected_steps": 0, "face_diffusion_cut_steps": 0}
        self.rhs0 = scheme.rhs_calls

    def step(self, dt: float, cfl_now: float) -> None:
        st = self.st
        st["steps"] += 1
        st["dt_min"] = min(st["dt_min"], dt)
        st["dt_max"] = max(st["dt_max"], dt)
        st["max_cfl"] = max(st["max_cfl"], cfl_now)

    def edge(self, U) -> float:
        """Checks at a bin edge; returns max |j| of the state (the flux scale)."""
        st = self.st
        st["mass_drift_max"] = max(st["mass_drift_max"], abs(self.scheme.mass(U) - self.mass0) / self.mass0)
        dev = np.max(np.abs(U - U.mean(axis=2, keepdims=True)), axis=(1, 2))
        jmax = float(np.max(np.abs(U[1:3])))
        st["nonuniformity_max"] = max(st["nonuniformity_max"], float(dev[0] / self.uni_scale),
                                      float(max(dev[1], dev[2]) / max(jmax, 1e-300)))
        return jmax

    def final(self, U, t, t0, wall) -> dict:
        st, ncell = self.st, U.shape[1] * U.shape[2]
        st.update({"wall_s": wall, "cell_updates": st["steps"] * ncell,
                   "rhs_evaluations": self.scheme.rhs_calls - self.rhs0,
                   "cell_updates_per_s": st["steps"] * ncell / wall if wall > 0 else math.nan,
                   "dt_mean": (t - t0) / st["steps"] if st["steps"] else math.nan,
                   "mass_drift_final": abs(self.scheme.mass(U) - self.mass0) / self.mass0, "t_final": t})
        return st


class _EnergyLedger:
    """The discrete energy budget at every period end (cumulative from the start; models with energy)."""

    def __init__(self, scheme, U):
        self.scheme = scheme
        self.base = scheme.budget.copy()
        self.series = {"energy": [scheme.total_energy(U)], "potential": [self._potential(U)],
                       "work": [0.0], "dissipated": [0.0], "wall_loss": [0.0], "floor": [0.0], "floor_cells": [0]}

    def _potential(self, U) -> float:
        g = self.scheme.grid
        return float(np.sum(U[0] * g.z[:, None]) * g.dx * g.dz)

    def record(self, U) -> None:
        b = self.scheme.budget - self.base
        for key, v in (("energy", self.scheme.total_energy(U)), ("potential", self._potential(U)),
                       ("work", b[0]), ("dissipated", b[1]), ("wall_loss", b[2]), ("floor", b[3])):
            self.series[key].append(float(v))
        self.series["floor_cells"].append(int(self.scheme.floor_cells))


MAX_HALVINGS = 8  # step rejection: a bad step is redone as two half steps, at most this deep (dt/256)
DIFF_HARD = 2.0  # a step is cut when the operator's diffusive number would exceed twice the stepper's planned one


def _diffusion_cut(scheme, tau, n, visc, diag) -> int:
    """The number of steps over tau, raised when the planned step would exceed DIFF_HARD × the stepper's
    viscous bound (visc: its viscous dt limit) on the discrete operator's own diffusive rate (`Scheme.operator_viscous_rate`: face
    coefficients over a dilute cell's ρ, which the per-cell rate misses); else n itself (no change)."""
    cell, face = scheme.viscous_rate(), scheme.operator_viscous_rate()
    if not face > cell > 0.0:
        return n
    bound = visc * cell   # the stepper's viscous number (2 for SSP-RK3, 1.5 for SSP-RK2)
    if not (math.isfinite(bound) and (tau / n) * face > DIFF_HARD * bound):
        return n
    diag.st["face_diffusion_cut_steps"] += 1
    return max(n, math.ceil(tau * face / bound - 1e-9))


def advance_to(scheme, stepper, U, t, t_edge, rate, diag, *, dt_fixed=None, cfl_hard=1.0, want_integral=True,
               max_halvings=0):
    """Steps from t that land exactly on t_edge; returns (U, t_edge, rate, ∫U dt by the trapezoid rule)."""
    integral = np.zeros_like(scheme.averaged(U)) if want_integral else None
    while t < t_edge:
        tau = t_edge - t
        visc = math.inf
        if dt_fixed is not None:
            dt_a = dt_fixed
        else:
            adv, visc = stepper.limits(rate)
            dt_a = min(adv, visc)
            if visc < adv:
                diag.st["visc_limited_steps"] += 1
        n = max(1, math.ceil(tau / dt_a - 1e-9))
        if dt_fixed is None:
            n = _diffusion_cut(scheme, tau, n, visc, diag)
        dt = tau / n
        tn = t_edge if n == 1 else t + dt
        U, rate = _step(scheme, stepper, U, t, dt, tn, diag, integral, cfl_hard, max_halvings)
        t = tn
    return U, t, rate, integral


def _attempt(scheme, stepper, U, t, dt, tn, cfl_hard):
    """One step from (U, t) to tn: (new state, its rate, Courant number, None), or (…, the SolverBlowUp) when
    the new state is bad or the Courant number the step had on it exceeds cfl_hard."""
    Un = stepper.step(U, t, dt)
    rate, k, i, code = scheme.scan(Un)
    if code:
        return Un, rate, math.nan, scheme.blow_up(tn, k, i, BAD[code] + f" (step dt = {dt:.3g})")
    cfl_now = dt * rate
    if cfl_now > cfl_hard:
        return Un, rate, cfl_now, scheme.blow_up(tn, k, i, f"CFL violated: Courant number {cfl_now:.3g} > "
                                                 f"{cfl_hard:g} after a step dt = {dt:.3g} (unstable growth)")
    return Un, rate, cfl_now, None


def _step(scheme, stepper, U, t, dt, tn, diag, integral, cfl_hard, halvings_left, depth=0):
    """Advance U from t to tn = t + dt; returns (state, rate). Step rejection: a step whose new state is bad
    is discarded, the energy budget of the scheme rolled back, and [t, tn] redone as two half steps from
    the saved state (recursively, `halvings_left` deep); out of halvings, SolverBlowUp names the limit."""
    saved = (scheme.budget.copy(), scheme.floor_cells) if scheme.has_energy else None
    Un, rate, cfl_now, err = _attempt(scheme, stepper, U, t, dt, tn, cfl_hard)
    if err is not None:
        if halvings_left <= 0:
            if depth == 0:
                raise err
            raise type(err)(f"{err}; still so after {depth} halvings of the step (step rejection exhausted)")
        if saved is not None:
            scheme.budget[:], scheme.floor_cells = saved
        diag.st["rejected_steps"] += 1
        tm = t + 0.5 * dt
        U1, _ = _step(scheme, stepper, U, t, 0.5 * dt, tm, diag, integral, cfl_hard, halvings_left - 1, depth + 1)
        return _step(scheme, stepper, U1, tm, tn - tm, tn, diag, integral, cfl_hard, halvings_left - 1, depth + 1)
    if integral is not None:
        scheme.add_trapezoid(integral, U, Un, 0.5 * dt)
    diag.step(dt, cfl_now)
    return Un, rate


def integrate(scheme, stepper, U0: np.ndarray, *, cycles: float, average_cycles: int = 0,
              phase_bins: int = 16, dt_fixed: float | None = None, cfl_hard: float = 1.0,
              t0: float = 0.0, progress: bool = False, callback=None, judge=None, accelerator=None,
              max_halvings: int | None = None) -> RunResult:
    """Advance U0 from t0 over `cycles` periods (2π each); average the last `average_cycles`.

    With a `judge`, `cycles` is the cap: the run stops at the first period end the judge accepts.
    `max_halvings`: step rejection depth (`_step`); default MAX_HALVINGS for a model with an energy
    equation on adaptive steps (its wave speeds follow the evolving T), 0 otherwise (a bad step raises)."""
    if max_halvings is None:
        max_halvings = MAX_HALVINGS if scheme.has_energy and dt_fixed is None else 0
    nph = int(phase_bins)
    n_edges = int(round(cycles * nph))
    if abs(n_edges - cycles * nph) > 1e-9:
        raise ValueError("cycles must be a whole number of phase bins")
    first_avg = n_edges - int(average_cycles) * nph
    avg_shape = scheme.averaged(np.asarray(U0, dtype=np.float64)).shape  # U's, or U and ρT (energy models)
    bins = np.zeros((nph,) + avg_shape)
    cyc = np.zeros((int(average_cycles),) + avg_shape)
    period_bins = np.zeros_like(bins)
    points, period_points = np.zeros_like(bins), np.zeros_like(bins)  # point samples at phase 2πk/N (as DEM)
    snaps: deque = deque(maxlen=nph)
    bw = TWO_PI / nph
    U, t = np.array(U0, dtype=np.float64, copy=True), float(t0)
    rate, k0, i0, code = scheme.scan(U)
    if code:
        raise scheme.blow_up(t, k0, i0, "initial state: " + BAD[code])
    diag = _Diagnostics(scheme, U)
    bar = _progress_bar(scheme, stepper, cycles) if progress else None
    wall0, U_start, jmax, periods = _time.perf_counter(), U.copy(), 0.0, 0
    ledger = _EnergyLedger(scheme, U) if scheme.has_energy else None
    for e in range(n_edges):
        U, t, rate, integral = advance_to(scheme, stepper, U, t, t0 + (e + 1) * bw, rate, diag,
                                          dt_fixed=dt_fixed, cfl_hard=cfl_hard,
                                          want_integral=judge is not None or e >= first_avg,
                                          max_halvings=max_halvings)
        jb = e % nph
        kp = (jb + 1) % nph  # the edge reached is phase (jb + 1)·2π/N
        point = scheme.averaged(U) if judge is not None or e >= first_avg else None
        if judge is not None:
            period_bins[jb] = integral
            period_points[kp] = point
        if e >= first_avg:
            bins[jb] += integral
            cyc[(e - first_avg) // nph] += integral
            points[kp] += point
        jmax = max(jmax, diag.edge(U))
        snaps.append((t, U.copy()))
        if callback is not None:
            callback(e, t, U)
        if jb == nph - 1:
            periods += 1
            if ledger is not None:
                ledger.record(U)
            if bar is not None:
                bar.update(1)
            if judge is not None and judge.end_period(U_start, U, period_bins.sum(axis=0) / TWO_PI,
                                                      period_bins / bw, jmax, phase_points=period_points):
                break
            if accelerator is not None:
                U = accelerator(U_start, U)
                rate = scheme.scan(U)[0]
            U_start, jmax = U.copy(), 0.0
    if bar is not None:
        bar.close()
    bins /= bw * max(int(average_cycles), 1)
    points /= max(int(average_cycles), 1)
    cyc /= TWO_PI
    st = diag.final(U, t, t0, _time.perf_counter() - wall0)
    if ledger is not None:
        st["energy_budget"] = ledger.series
    snap_t = np.array([s[0] for s in snaps])
    snap_U = np.array([s[1] for s in snaps]).reshape((-1,) + U0.shape)
    return RunResult(U, t, bins, cyc, snap_t, snap_U, st, periods, points)


def _progress_bar(scheme, stepper, cycles):
    """A bar on a terminal, plain periodic lines in a log (granconv.progress)."""
    from granconv.progress import progress_bar
    return progress_bar(total=int(math.ceil(cycles)), unit="period", desc=f"{scheme.model.name}/{stepper.name}",
                        leave=False)
