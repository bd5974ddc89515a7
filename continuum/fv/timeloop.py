"""The time loop: adaptive steps that land on phase-bin edges, averaging, checks, statistics.

Steps are planned per phase bin: with τ the time left to the next bin edge and
dt_a the allowed step, n = ceil(τ/dt_a) and dt = τ/n, so the step lands exactly
on each edge and stays constant inside a bin unless the limit tightens.
Averages over the last `average_cycles` periods are trapezoid integrals in time
(second order), per phase bin and per cycle. After every step the new state is
checked: NaN/inf, ρ ≤ 0, ρ ≥ ρmax, and the Courant number the step actually had
on the new state (> `cfl_hard` means the step was unstable) → SolverBlowUp.
"""
from __future__ import annotations

import math
import time as _time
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


def integrate(scheme, stepper, U0: np.ndarray, *, cycles: float, average_cycles: int = 0,
              phase_bins: int = 16, dt_fixed: float | None = None, cfl_hard: float = 1.0,
              t0: float = 0.0, progress: bool = False, callback=None) -> RunResult:
    """Advance U0 from t0 over `cycles` periods (2π each); average the last `average_cycles`."""
    nph = int(phase_bins)
    edges_per_cycle = nph
    n_edges = int(round(cycles * edges_per_cycle))
    if abs(n_edges - cycles * edges_per_cycle) > 1e-9:
        raise ValueError("cycles must be a whole number of phase bins")
    first_avg = n_edges - int(average_cycles) * edges_per_cycle
    shape = U0.shape
    bins = np.zeros((nph,) + shape)
    n_avg = int(average_cycles)
    cyc = np.zeros((n_avg,) + shape)
    snap_t, snaps = [], []
    bw = TWO_PI / nph

    U = np.array(U0, dtype=np.float64, copy=True)
    t = float(t0)
    rate, k0, i0, code = scheme.scan(U)
    if code:
        raise scheme.blow_up(t, k0, i0, "initial state: " + BAD[code])
    mass0 = scheme.mass(U)
    st = {"steps": 0, "dt_min": math.inf, "dt_max": 0.0, "visc_limited_steps": 0, "max_cfl": 0.0,
          "mass_drift_max": 0.0, "nonuniformity_max": 0.0}
    uni_scale = (np.mean(np.abs(U[0])), 1e-300)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=int(math.ceil(cycles)), unit="period", desc=f"{scheme.model.name}/{stepper.name}",
                   leave=False)
    wall0 = _time.perf_counter()
    rhs0 = scheme.rhs_calls
    for e in range(n_edges):
        t_edge = t0 + (e + 1) * bw
        averaging = e >= first_avg
        jb = e % nph
        while t < t_edge:
            tau = t_edge - t
            if dt_fixed is not None:
                dt_a = dt_fixed
            else:
                adv, visc = stepper.limits(rate)
                dt_a = min(adv, visc)
                if visc < adv:
                    st["visc_limited_steps"] += 1
            n = max(1, math.ceil(tau / dt_a - 1e-9))
            dt = tau / n
            Un = stepper.step(U, t, dt)
            tn = t_edge if n == 1 else t + dt
            rate, k, i, code = scheme.scan(Un)
            if code:
                raise scheme.blow_up(tn, k, i, BAD[code] + f" (step dt = {dt:.3g})")
            cfl_now = dt * rate
            if cfl_now > cfl_hard:
                raise scheme.blow_up(tn, k, i, f"CFL violated: Courant number {cfl_now:.3g} > {cfl_hard:g} "
                                               f"after a step dt = {dt:.3g} (unstable growth)")
            if averaging:
                inc = (0.5 * dt) * (U + Un)
                bins[jb] += inc
                cyc[(e - first_avg) // nph] += inc
            st["steps"] += 1
            st["dt_min"] = min(st["dt_min"], dt)
            st["dt_max"] = max(st["dt_max"], dt)
            st["max_cfl"] = max(st["max_cfl"], cfl_now)
            U, t = Un, tn
        # once per bin edge: diagnostics and snapshots
        st["mass_drift_max"] = max(st["mass_drift_max"], abs(scheme.mass(U) - mass0) / mass0)
        dev = np.max(np.abs(U - U.mean(axis=2, keepdims=True)), axis=(1, 2))
        scale = max(uni_scale[0], 1e-300)
        mscale = max(float(np.max(np.abs(U[1:]))), 1e-300)
        st["nonuniformity_max"] = max(st["nonuniformity_max"], float(dev[0] / scale), float(max(dev[1], dev[2]) / mscale))
        if e >= n_edges - nph:  # last cycle: snapshots at its bin edges (phase 2π(j+1)/nph)
            snap_t.append(t)
            snaps.append(U.copy())
        if callback is not None:
            callback(e, t, U)
        if bar is not None and (e + 1) % nph == 0:
            bar.update(1)
    if bar is not None:
        bar.close()
    wall = _time.perf_counter() - wall0
    bins /= bw * max(n_avg, 1)
    cyc /= TWO_PI
    ncell = U.shape[1] * U.shape[2]
    st.update({
        "wall_s": wall,
        "cell_updates": st["steps"] * ncell,
        "rhs_evaluations": scheme.rhs_calls - rhs0,
        "cell_updates_per_s": st["steps"] * ncell / wall if wall > 0 else math.nan,
        "dt_mean": (t - t0) / st["steps"] if st["steps"] else math.nan,
        "mass_drift_final": abs(scheme.mass(U) - mass0) / mass0,
        "t_final": t,
    })
    return RunResult(U, t, bins, cyc, np.array(snap_t), np.array(snaps).reshape((-1,) + shape), st)
