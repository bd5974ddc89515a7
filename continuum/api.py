"""Python API of the continuum solver (others code against exactly this).

    sol = solve_case(case, "A", overrides={"drive.gamma": 1.3}, nx=64, nz=64, cycles=40)
    sol.cycle_mean["psi"]; sol.phase["rho"]; sol.stats["wall_s"]; circulation(sol)
    sol.write(path, input_hash, case)    # solution_X.h5 in the shared field layout

`overrides` are dotted case keys re-validated through `granconv.case.validate`.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from granconv.artifacts import atomic_h5, canonical_json
from granconv.case import case_config, with_overrides as apply_overrides
from granconv.errors import InputError
from granconv.fields import Grid, stream_function, velocity, vorticity, write_array, write_grid, write_var

from continuum.fv.initial import initial_state
from continuum.fv.integrators import make_integrator
from continuum.models import get_model
from continuum.fv.accelerate import ACCELERATORS, make_accelerator
from continuum.fv.convergence import ConvergenceJudge, Criteria, sample_stderr
from continuum.fv.timeloop import integrate
from continuum.fv.scheme import Scheme

SOLVER_VERSION = "fv-muscl-mc-rusanov-ssprk3/2"  # /2: phase_sample group (states at 2πk/N)
UNIFORM_TOL = 1e-10  # relative horizontal non-uniformity below which a run "stayed horizontally uniform"


@dataclass
class Solution:
    """A continuum solution on the shared field grid (arrays [z, x], phase-resolved [phase, z, x])."""
    grid: Grid
    cycle_mean: dict
    phase: dict
    snapshots: dict
    stats: dict
    params: dict
    cycle_mean_stderr: dict = field(default_factory=dict)
    final_state: np.ndarray | None = None
    convergence: dict = field(default_factory=dict)
    history: dict = field(default_factory=dict)
    phase_sample: dict = field(default_factory=dict)  # states at the phases 2πk/N: sampled as the DEM is

    @property
    def converged(self) -> bool:
        """True when the run met a stated criterion (periodic or stationary)."""
        return bool(self.convergence.get("converged", False))
    provenance: dict = field(default_factory=dict)   # written as attributes (non-scalars as JSON)

    @property
    def horizontally_uniform(self) -> bool:
        return bool(self.stats.get("horizontally_uniform", False))

    def file_attrs(self, case: dict) -> dict:
        """Root attributes of solution_X.h5 beside the provenance: units, model, solver, run statistics."""
        attrs = {k: v for k, v in case["derived"].items() if k.startswith("unit") or k in
                 ("frequency_hz", "g_m_per_s2")}
        attrs.update({
            "model": self.params["model"], "integrator": self.params["integrator"],
            "solver": SOLVER_VERSION, "backend": self.params["backend"],
            "x_boundary": self.params["x_boundary"], "solved_as": self.params["solved_as"],
            "cycles": self.params["cycles"], "average_cycles": self.params["average_cycles"],
            "params_json": canonical_json(self.params), "stats_json": canonical_json(self.stats),
            "horizontally_uniform": int(self.horizontally_uniform),
            "nonuniformity_max": float(self.stats["nonuniformity_max"]),
            "mass_drift_max": float(self.stats["mass_drift_max"]),
            "density_floor": float(self.params["density_floor"]),
            "psi_divergence": float(self.stats.get("psi_divergence", math.nan)),
        })
        attrs.update(convergence_attrs(self.convergence))
        for k, v in self.provenance.items():
            attrs[k] = v if isinstance(v, (str, int, float)) and not isinstance(v, bool) else canonical_json(v)
        return attrs

    def write_layout(self, f) -> None:
        """The fields into an open HDF5 file, in the layout of fields.h5 (granconv.fields)."""
        write_grid(f, self.grid)
        for name, arr in self.cycle_mean.items():
            write_var(f, "cycle_mean", name, arr, stderr=self.cycle_mean_stderr.get(name))
        for group, fields in (("phase", self.phase), ("phase_sample", self.phase_sample)):
            for name, arr in fields.items():
                if name != "phase":
                    write_var(f, group, name, arr, phase=fields["phase"])
        tt = self.snapshots["time"]
        for name, arr in self.snapshots.items():
            if name != "time":
                write_var(f, "snapshots", name, arr, time=tt)
        f["snapshots"].attrs["phase"] = np.mod(tt, 2 * math.pi)
        for name, series in self.history.items():
            write_array(f, "convergence", name, np.asarray(series, np.float64), ("period",))

    def write(self, path, input_hash: str, case: dict) -> None:
        """Write solution_X.h5 atomically outside the solve stage (twin data, studies)."""
        with atomic_h5(path, input_hash=input_hash, case=case_config(case), stage="solve",
                       extra_attrs=self.file_attrs(case)) as f:
            self.write_layout(f)


def convergence_attrs(conv: dict) -> dict:
    """The convergence record as HDF5 root attributes (docs/formats.md, "Convergence")."""
    out = {}
    for k, v in conv.items():
        out[k] = int(v) if isinstance(v, bool) else v
    return out


def circulation(solution: Solution) -> float:
    """Amplitude of the cycle-averaged circulation: max |ψ| of the mean mass flux."""
    return float(np.max(np.abs(solution.cycle_mean["psi"])))


def _fields_from_U(U: np.ndarray, grid: Grid, floor: float) -> dict:
    """ρ, j, v of states or averages; with an energy equation also E and the granular temperature T_g.

    Averages of an energy model carry ⟨ρT⟩ as a fifth component (`Scheme.averaged`): T_g = ⟨ρT⟩/⟨ρ⟩, the
    coarse-graining's definition; a state (four components) gives T = (E − |j|²/2ρ)/ρ (no cold energy)."""
    rho, jx, jz = U[..., 0, :, :], U[..., 1, :, :], U[..., 2, :, :]
    out = {"rho": rho, "jx": jx, "jz": jz, "vx": velocity(rho, jx, floor), "vz": velocity(rho, jz, floor)}
    if U.shape[-3] >= 4:
        out["E"] = U[..., 3, :, :]
        internal = U[..., 4, :, :] if U.shape[-3] >= 5 else out["E"] - 0.5 * (jx**2 + jz**2) / rho
        out["T_g"] = velocity(rho, internal, floor)
    return out


def build(case: dict, model: str, *, nx=None, nz=None, integrator=None, backend: str = "numba"):
    """Model, grid, scheme and stepper for a validated case (used by solve_case and the tests)."""
    c, d = case["continuum"], case["derived"]
    m = get_model(model, case)
    nx = int(nx if nx is not None else c["nx"])
    nz = int(nz if nz is not None else c["nz"])
    periodic = c["x_boundary"] == "periodic"
    if nx < (1 if periodic else 3) or nz < 3:
        raise InputError(f"grid nx = {nx}, nz = {nz} is invalid; allowed: nz >= 3 and nx >= 3 "
                         "(nx >= 1 with continuum.x_boundary = 'periodic')")
    grid = Grid(float(d["continuum_width"]), float(d["continuum_height"]), nx, nz)
    m.validate_grid(grid, periodic_x=periodic)
    scheme = Scheme(m, grid, periodic=periodic, backend=backend)
    stepper = make_integrator(integrator or c["integrator"], scheme, cfl=c["cfl"])
    return m, grid, scheme, stepper


def resolution_grid(case: dict, model: str) -> tuple[int, int]:
    """The coarsest grid the model's own resolution criterion accepts at the case's parameters."""
    d = case["derived"]
    return get_model(model, case).resolution_cells(float(d["continuum_width"]), float(d["continuum_height"]))


@dataclass(frozen=True)
class RunOptions:
    """How long a solve runs: the criteria (continuum.fv.convergence) and the averaging of `off` runs."""
    criteria: Criteria
    cycles: int            # off: periods integrated; otherwise the fewest periods before a stop
    average_cycles: int    # off: last periods averaged
    accelerator: str

    @property
    def cap(self) -> int:
        return self.cycles if self.criteria.mode == "off" else self.criteria.max_cycles


def run_options(case: dict, *, cycles=None, average_cycles=None, converge=None, max_cycles=None,
                periodic_tol=None, stationary_tol=None, accelerator=None) -> RunOptions:
    """Solve options from the case's [continuum] section and explicit values (an explicit `cycles`
    without `converge` means a fixed-length run, converge = "off", as before the criteria existed)."""
    c = case["continuum"]
    mode = converge or ("off" if cycles is not None else c["converge"])
    cycles = int(cycles if cycles is not None else c["cycles"])
    avg = int(average_cycles if average_cycles is not None else min(c["average_cycles"], cycles))
    cap = int(max_cycles if max_cycles is not None else max(c["max_cycles"], cycles))
    if mode not in ("auto", "periodic", "stationary", "off"):
        raise InputError(f"converge = {mode!r} is invalid; allowed: one of 'auto', 'periodic', 'stationary', 'off'")
    if cycles < 1:
        raise InputError(f"cycles = {cycles} is invalid; allowed: cycles >= 1")
    if not 1 <= avg <= cycles:
        raise InputError(f"average_cycles = {avg} is invalid; allowed: 1 <= average_cycles <= cycles ({cycles})")
    if mode != "off" and cap < cycles:
        raise InputError(f"max_cycles = {cap} is invalid; allowed: max_cycles >= cycles ({cycles})")
    ptol = float(periodic_tol if periodic_tol is not None else c["periodic_tol"])
    stol = float(stationary_tol if stationary_tol is not None else c["stationary_tol"])
    for name, v in (("periodic_tol", ptol), ("stationary_tol", stol)):
        if not 0 < v <= 1:
            raise InputError(f"{name} = {v!r} is invalid; allowed: a number in (0, 1]")
    acc = accelerator or c["accelerator"]
    if acc not in ACCELERATORS:
        raise InputError(f"accelerator = {acc!r} is invalid; allowed: one of {', '.join(map(repr, ACCELERATORS))}")
    crit = Criteria(mode, cycles if mode != "off" else 1, cap, ptol, stol)
    return RunOptions(crit, cycles, avg, acc)


def solve_case(case: dict, model: str, *, overrides: dict | None = None, nx=None, nz=None, cycles=None,
               average_cycles=None, integrator=None, progress: bool = False,
               backend: str = "numba", dt_fixed: float | None = None,
               column_shortcut: bool = True, **convergence) -> Solution:
    """Solve `model` ("A", "B", ...) for a validated case; returns the averaged fields and stats.

    Runs until the case's criterion (continuum.converge) is met or max_cycles is reached; keywords
    converge, max_cycles, periodic_tol, stationary_tol, accelerator override the case (see run_options)."""
    case = apply_overrides(case, overrides)
    c, d = case["continuum"], case["derived"]
    opts = run_options(case, cycles=cycles, average_cycles=average_cycles, **convergence)
    m, grid, scheme, stepper = build(case, model, nx=nx, nz=nz, integrator=integrator, backend=backend)
    nph = int(c["phase_bins"])
    # "no more model than the scene needs": a periodic box started horizontally uniform stays so
    # (tested to round-off), so a 1D column stands for it and is broadcast across the grid.
    column = (c["x_boundary"] == "periodic" and c["perturbation"] == 0.0 and grid.nx > 1 and column_shortcut)
    if column:
        _, _, run_scheme, run_stepper = build(case, model, nx=1, nz=grid.nz, integrator=integrator, backend=backend)
    else:
        run_scheme, run_stepper = scheme, stepper
    U0 = initial_state(m, run_scheme.grid, float(d["mean_density"]), float(c["perturbation"]),
                       periodic=run_scheme.periodic)
    judge = ConvergenceJudge(opts.criteria, run_scheme.grid, nph)
    off = opts.criteria.mode == "off"
    res = integrate(run_scheme, run_stepper, U0, cycles=opts.cap, average_cycles=opts.average_cycles if off else 0,
                    phase_bins=nph, dt_fixed=dt_fixed, progress=progress, judge=judge,
                    accelerator=make_accelerator(opts.accelerator, run_scheme))
    verdict = judge.verdict()
    floor = float(case["cg"]["density_floor"])
    mean_U, phase_U, point_U, samples, kind, conv = _averaged(res, verdict, opts)
    if run_scheme.has_energy and len(res.snaps):  # states → with ρT (a cold energy is not temperature)
        res.snaps = np.stack([run_scheme.averaged(u) for u in res.snaps])
    if column:
        widen = lambda a: np.repeat(a, grid.nx, axis=-1)  # noqa: E731
        res.U, res.snaps, mean_U, phase_U = widen(res.U), widen(res.snaps), widen(mean_U), widen(phase_U)
        point_U = None if point_U is None else widen(point_U)
        samples = [widen(a) for a in samples]
    cm, div = _mean_fields(mean_U, grid, floor)
    stderr = sample_stderr(samples, kind, lambda U: _mean_fields(U, grid, floor)[0])
    ph = _fields_from_U(phase_U, grid, floor)
    ph["phase"] = (np.arange(nph) + 0.5) * 2 * math.pi / nph
    pts = {}
    if point_U is not None:
        pts = _fields_from_U(point_U, grid, floor)
        pts["phase"] = np.arange(nph) * 2 * math.pi / nph
    sn = _fields_from_U(res.snaps, grid, floor)
    sn["time"] = res.snap_t

    stats = dict(res.stats)
    stats["psi_divergence"] = div
    stats["horizontally_uniform"] = bool(stats["nonuniformity_max"] < UNIFORM_TOL)
    stats["mass_drift"] = stats["mass_drift_max"]
    stats["circulation"] = float(np.max(np.abs(cm["psi"])))
    stats["imex_steps"] = int(getattr(run_stepper, "imex_steps", 0))  # auto: the steps the viscous limit made IMEX
    stats["convergence"] = conv
    params = {**m.describe(), "integrator": stepper.name, "backend": scheme.backend, "nx": grid.nx, "nz": grid.nz,
              "width": grid.width, "height": grid.height, "cycles": res.periods,
              "average_cycles": conv["window_end"] - conv["window_first"],
              "phase_bins": nph, "cfl": stepper.cfl, "x_boundary": c["x_boundary"],
              "perturbation": c["perturbation"], "mean_density": float(d["mean_density"]),
              "density_floor": floor, "dt_fixed": dt_fixed, "solver": SOLVER_VERSION,
              "solved_as": "1D column (horizontally uniform periodic scene)" if column else "2D"}
    return Solution(grid, cm, ph, sn, stats, params, stderr, res.U, conv, verdict.history, pts)


def _averaged(res, verdict, opts: RunOptions):
    """(mean state, phase bins, states at the phases 2πk/N, error samples, their kind, convergence
    record) of a finished run.

    A converging run averages the judge's window; an `off` run its last average_cycles periods and
    is called periodic when its last period meets periodic_tol, else none (never stationary)."""
    crit = opts.criteria
    conv = {**verdict.attrs(), "converge_mode": crit.mode, "max_cycles": opts.cap, "min_cycles": opts.cycles,
            "periodic_tol": crit.periodic_tol, "stationary_tol": crit.stationary_tol,
            "accelerator": opts.accelerator}
    if crit.mode != "off":
        conv["convergence_tol"] = {"periodic": crit.periodic_tol, "stationary": crit.stationary_tol}.get(
            verdict.criterion, math.nan)
        conv["converged"] = verdict.criterion != "none"
        return verdict.mean, verdict.phase, verdict.phase_points, verdict.samples, verdict.error_kind, conv
    n, avg = res.periods, opts.average_cycles
    periodic = verdict.criterion == "periodic"
    conv.update({"convergence": "periodic" if periodic else "none", "converged": periodic,
                 "convergence_residual": verdict.periodic_residual if periodic else math.nan,
                 "convergence_tol": crit.periodic_tol if periodic else math.nan,
                 "window_first": n - avg, "window_end": n, "phase_window_first": n - avg,
                 "error_bars": "cycle_means" if avg >= 2 else "none", "batches": avg if avg >= 2 else 0,
                 "batch_periods": 1})
    return res.bins.mean(axis=0), res.bins, res.points, list(res.cycles_mean), "batch_means", conv


def _mean_fields(mean_U, grid, floor):
    """Cycle-mean fields of a mean state (with ψ and vorticity) and the relative divergence of j."""
    cm = _fields_from_U(mean_U, grid, floor)
    if grid.nx >= 2:
        psi, div = stream_function(cm["jx"], cm["jz"], grid)
        cm["vorticity"] = vorticity(np.nan_to_num(cm["vx"]), np.nan_to_num(cm["vz"]), grid)
    else:  # a 1D column: no circulation; vorticity is −∂vx/∂z
        psi, div = np.zeros_like(cm["rho"]), 0.0
        cm["vorticity"] = -np.gradient(np.nan_to_num(cm["vx"]), grid.dz, axis=0)
    cm["psi"] = psi
    return cm, div


def solution_hash(case: dict, model: str, options: dict) -> str:
    """input_hash of solution_X.h5: case config + model + solver options + solver version."""
    from granconv.artifacts import config_hash
    return config_hash(case_config(case), {"model": model, "solver": SOLVER_VERSION, **options})


def describe_stats(sol: Solution) -> str:
    s = sol.stats
    return json.dumps({k: s[k] for k in ("wall_s", "steps", "dt_min", "dt_max", "mass_drift_max",
                                          "nonuniformity_max", "horizontally_uniform", "circulation")})


def box_overrides(case: dict, width: float | None = None, height: float | None = None) -> dict:
    """Overrides that give the continuum box this width/height in paper units (e.g. W = 2π/q).

    The box is defined in mm by the case (`box.width_mm`, `box.height_mm` with
    continuum.height = "lid"); this converts with the case's unit length.
    """
    mm = case["derived"]["unit_length_m"] * 1e3
    out = {}
    if width is not None:
        out["box.width_mm"] = float(width) * mm
    if height is not None:
        if case["continuum"]["height"] != "lid":
            raise InputError("box_overrides: height needs continuum.height = 'lid'")
        out["box.height_mm"] = float(height) * mm
    return out
