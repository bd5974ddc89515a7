"""Continuum solver benchmark (`make bench`): speeds side by side, speed vs accuracy, stability map.

Writes docs/bench/continuum.json, docs/figures/continuum_speed_accuracy.png and
docs/figures/continuum_stability_map.png. Everything is measured in this one run;
nothing here asserts a timing.
"""
import functools
import json
import math
import os
import time
from pathlib import Path

import numba
import numpy as np
import pytest

from granconv.case import load_case
from granconv.errors import SolverBlowUp
from granconv.fields import Grid

from continuum.api import solve_case
from continuum.fv.initial import initial_state
from continuum.fv.integrators import make_integrator
from continuum.models import get_model
from continuum.fv import timeloop
from continuum.fv.timeloop import integrate
from continuum.fv.scheme import Scheme

from tests.helpers.cli import EXAMPLES
from tests.helpers.git_module import module_at

ROOT = Path(__file__).resolve().parents[2]
REF = EXAMPLES / "paper_reference.toml"
OUT_JSON = ROOT / "docs/bench/continuum.json"
FIG = ROOT / "docs/figures"
pytestmark = pytest.mark.bench


def _best(f, reps=5, inner=None):
    """Best-of-reps wall time per call of f (seconds)."""
    f()
    if inner is None:
        t0 = time.perf_counter()
        f()
        inner = max(1, int(0.05 / max(time.perf_counter() - t0, 1e-7)))
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(inner):
            f()
        best = min(best, (time.perf_counter() - t0) / inner)
    return best


def load_average() -> str:
    """The 1, 5, 15 min load averages (the machine is shared: every speed is read with them)."""
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def triad_bandwidth(n=50_000_000) -> float:
    """Single-core streaming bandwidth (bytes/s) of a numba triad c = a + s·b (3 × 8 B per element)."""
    import numba

    @numba.njit(cache=False)
    def triad(a, b, c, s):
        for i in range(a.size):
            c[i] = a[i] + s * b[i]

    a, b = np.random.rand(n), np.random.rand(n)
    c = np.empty_like(a)
    t = _best(lambda: triad(a, b, c, 3.0), reps=7, inner=1)
    return 24.0 * n / t


def _tmin(f, reps):
    """Least wall time of `reps` single calls (the least disturbed call on a shared machine)."""
    f()
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def _moving_state(m, grid, case):
    U = initial_state(m, grid, float(case["derived"]["mean_density"]), 0.05)
    U[1] += 0.1 * U[0] * np.sin(np.linspace(0, 6, grid.nx))[None, :]
    U[2] += 0.05 * U[0]
    return U


STAGE_VARIANTS = (("fused", "numba", 1), ("fused 2 threads", "numba", 2), ("operators (old path)", "numba-ops", 1),
                  ("numpy reference", "numpy", 1))
BEFORE = "62cecce"  # main before the OpenMP bands, the vectorised scan and model B's folded relaxation


@functools.lru_cache(maxsize=1)
def previous_kernels():
    """The fused-stage module as it was at BEFORE, loaded from git, so the old path runs beside the new one
    (once per process: it compiles in a new directory)."""
    return module_at(BEFORE, "continuum/fv/kernels_fused.py", "kernels_fused_before")


def previous_stage(ko, sch, U0, Us, out, t, dt, a, b, d, scan=False):
    """One stage through the previous fused kernel (one thread; with `scan`, its previous row scan)."""
    g, m = sch.grid, sch.model
    ax, az = m.body_force(t)
    ko.fused_stage(sch.k.eos, U0, Us, out, sch._no_src, False, a, b, d, dt, g.dx, g.dz, float(ax), float(az),
                   sch.p, sch.rmax, m.nu, m.chi, sch.periodic, scan, sch._rowscan)
    return out


RK = {"explicit": ((0.0, 1.0, 1.0, 0.0), (0.75, 0.25, 1.0, 1.0), (1.0, 2.0, 3.0, 0.5)),
      "explicit-rk2": ((0.0, 1.0, 1.0, 0.0), (1.0, 1.0, 2.0, 1.0))}  # (a, b, d, stage time / dt)


@functools.lru_cache(maxsize=1)
def previous_relax_law():
    """Model B's relaxation as BEFORE declared it, `relax(rho, vz, t, h, params)` on velocity rows (what its
    kernels call once per row), loaded from git as `previous_kernels` is."""
    from continuum.fv.jit import kernel_eos
    return kernel_eos(module_at(BEFORE, "continuum/models/model_b.py", "model_b_before").relax)


def previous_step(ko, sch, U, t, dt, integrator="explicit"):
    """A step + its scan as BEFORE's time loop did it: the previous stages (the scan in the last one), and for
    model B the previous three-sweep relaxation before and (with the scan) after."""
    m, vz, rs = sch.model, sch.w, sch._rowscan
    relax = m.has_relax
    old_relax = previous_relax_law() if relax else None

    def relaxed(V, out, tt, h, scan):
        ko.relax_state(old_relax, V, out, vz, tt, h, m.relax_params, sch.k.eos, scan, rs, sch.p, sch.rmax,
                       sch.idx, sch.idz)
        return out
    if relax:
        U = relaxed(U, np.empty_like(U), t, 0.5 * dt, False)
    Us, coeffs = U, RK[integrator]
    for j, (a, b, d, c) in enumerate(coeffs):
        out = np.empty_like(U)
        previous_stage(ko, sch, U, Us, out, t + c * dt, dt, a, b, d, scan=not relax and j == len(coeffs) - 1)
        Us = out
    if relax:
        relaxed(Us, Us, t + 0.5 * dt, 0.5 * dt, True)
    return ko.reduce_scan(rs)


@numba.njit(parallel=True, cache=False)
def _busy(n, out):
    """The compute-bound control: two independent chains of n sin() on up to two threads (no memory traffic)."""
    for q in numba.prange(2):
        x = 0.0
        for i in range(n):
            x = math.sin(x + i)
        out[q] = x


def control_calls(n=400_000):
    """The control as two timed calls (1 and 2 threads): its 2/1 ratio says whether two cores were free."""
    out = np.zeros(2)

    def run(threads):
        numba.set_num_threads(threads)
        _busy(n, out)
        numba.set_num_threads(2)
    return {"control 1 thread": lambda: run(1), "control 2 threads": lambda: run(2)}, 2 * n


def _interleaved(calls, rounds, reps):
    """Least time of each call over `rounds` interleaved rounds of `reps` calls (numpy and controls fewer)."""
    best = {k: math.inf for k in calls}
    for _ in range(rounds):
        for k, f in calls.items():
            best[k] = min(best[k], _tmin(f, max(5, reps // 10) if ("numpy" in k or "control" in k) else reps))
    return best


def _control_row(best, work):
    one, two = work / best.pop("control 1 thread"), work / best.pop("control 2 threads")
    return {"control_it_per_s_1_thread": one, "control_it_per_s_2_threads": two, "control_two_over_one": two / one}


def stage_speeds(case, model="A", sizes=(128, 256, 512), rounds=3, reps=40):
    """One SSP-RK3 stage (fluxes + viscous + RK combination), cell-stages/s, all variants and the control
    interleaved: new on 1 and 2 threads, the previous stage, the operator path, numpy."""
    rows = []
    ko = previous_kernels()
    for n in sizes:
        m = get_model(model, case)
        grid = Grid(float(case["derived"]["continuum_width"]), float(case["derived"]["continuum_height"]), n, n)
        U = _moving_state(m, grid, case)
        out = np.empty_like(U)
        calls, work = control_calls()
        U1 = U * (1.0 + 1e-9)  # a second state: the step's later stages read U0 and Us from two arrays
        for label, backend, threads in STAGE_VARIANTS[:2] + (STAGE_VARIANTS[2:] if n <= 256 else ()):
            sch = Scheme(m, grid, backend=backend, threads=threads)
            calls[label] = (lambda sch=sch: sch.stage(U, U, out, 1.0, 1e-3, 0.75, 0.25, 1.0, True))
            if label == "fused":
                calls["fused, U0 != Us"] = (lambda sch=sch: sch.stage(U, U1, out, 1.0, 1e-3, 0.75, 0.25, 1.0, True))
                calls["previous fused"] = (lambda sch=sch: previous_stage(ko, sch, U, U, out, 1.0, 1e-3, 0.75, 0.25,
                                                                          1.0))
        best = _interleaved(calls, rounds, reps)
        row = {"model": model, "n": n, "load": load_average(), **_control_row(best, work)}
        sp = {k: n * n / t for k, t in best.items()}
        row.update({"cell_stages_per_s": sp, "fused_over_previous": sp["fused"] / sp["previous fused"],
                    "two_arrays_over_one": sp["fused, U0 != Us"] / sp["fused"],
                    "two_threads_over_one": sp["fused 2 threads"] / sp["fused"]})
        if "numpy reference" in sp:
            row.update({"fused_over_old": sp["fused"] / sp["operators (old path)"],
                        "fused_over_numpy": sp["fused"] / sp["numpy reference"]})
        rows.append(row)
    return rows


def step_speeds(case, model="A", sizes=(128, 256, 512), rounds=3, reps=20):
    """Whole explicit steps + the state scan (what the time loop does per step), cell-steps/s, interleaved with
    the control: SSP-RK3 and SSP-RK2, new on 1 and 2 threads, previous (BEFORE), and the operator path (RK3)."""
    rows = []
    ko = previous_kernels()
    for n in sizes:
        m = get_model(model, case)
        grid = Grid(float(case["derived"]["continuum_width"]), float(case["derived"]["continuum_height"]), n, n)
        U = _moving_state(m, grid, case)
        calls, work = control_calls()
        one = Scheme(m, grid)
        dt = 0.5 * make_integrator("explicit", one).dt_allowed(one.scan(U)[0])
        for integ, tag in (("explicit", "RK3"), ("explicit-rk2", "RK2")):
            for threads in (1, 2):
                sch = Scheme(m, grid, threads=threads)
                st = make_integrator(integ, sch)
                calls[f"{tag} {threads} thread{'s' if threads > 1 else ''}"] = (
                    lambda sch=sch, st=st: sch.scan(st.step(U, 1.0, dt)))
                calls[f"{tag} loop {threads}"] = _loop_step(sch, st, U, dt)
            calls[f"{tag} previous"] = (lambda sch=one, integ=integ: previous_step(ko, sch, U, 1.0, dt, integ))
        ops = Scheme(m, grid, backend="numba-ops")
        st_ops = make_integrator("explicit", ops)
        calls["RK3 operators (old path)"] = (lambda: ops.scan(st_ops.step(U, 1.0, dt)))
        calls.update(_integral_calls(one, U, dt))
        best = _interleaved(calls, rounds, reps)
        row = {"model": model, "n": n, "load": load_average(), **_control_row(best, work)}
        sp = {k: n * n / t for k, t in best.items()}
        row["cell_steps_per_s"] = sp
        for tag in ("RK3", "RK2"):
            row[f"{tag}_new_over_previous"] = sp[f"{tag} 1 thread"] / sp[f"{tag} previous"]
            row[f"{tag}_two_threads_over_one"] = sp[f"{tag} 2 threads"] / sp[f"{tag} 1 thread"]
            row[f"{tag}_loop_two_threads_over_one"] = sp[f"{tag} loop 2"] / sp[f"{tag} loop 1"]
            row[f"{tag}_loop_over_step"] = sp[f"{tag} loop 1"] / sp[f"{tag} 1 thread"]
        row["RK3_new_over_operators"] = sp["RK3 1 thread"] / sp["RK3 operators (old path)"]
        row["integral_kernel_over_numpy"] = sp["integral kernel"] / sp["integral previous expression"]
        rows.append(row)
    return rows


def _loop_step(sch, st, U, dt):
    """The time loop's step (`timeloop._step`): the stepper's step, the scan, the trapezoid integral of the
    phase averages, the step statistics."""
    diag, integral = timeloop._Diagnostics(sch, U), np.zeros_like(sch.averaged(U))
    return lambda: timeloop._step(sch, st, U, 1.0, dt, 1.0 + dt, diag, integral, 1.0, 0)


def _integral_calls(sch, U, dt):
    """The trapezoid integral of one step: the compiled pass (new) and the numpy expression it replaced."""
    Un, integral = U * (1.0 + 1e-9), np.zeros_like(U)

    def numpy_expression():
        integral[...] += (0.5 * dt) * (sch.averaged(U) + sch.averaged(Un))
    return {"integral kernel": lambda: sch.add_trapezoid(integral, U, Un, 0.5 * dt),
            "integral previous expression": numpy_expression}


LAYER_PROBE = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import numba
from granconv.case import load_case
from tests.continuum import bench_continuum as bc
rows = bc.stage_threads_only(load_case(bc.REF), [int(n) for n in sys.argv[2:]])
print(json.dumps({"layer": numba.threading_layer(), "rows": rows}))
"""


def stage_threads_only(case, sizes, rounds=3, reps=40):
    """Model A's fused stage on 1 and 2 threads with the control, interleaved (for `threading_layers`)."""
    rows = []
    for n in sizes:
        m = get_model("A", case)
        grid = Grid(float(case["derived"]["continuum_width"]), float(case["derived"]["continuum_height"]), n, n)
        U = _moving_state(m, grid, case)
        out = np.empty_like(U)
        calls, work = control_calls()
        for threads in (1, 2):
            sch = Scheme(m, grid, threads=threads)
            calls[f"{threads}"] = (lambda sch=sch: sch.stage(U, U, out, 1.0, 1e-3, 0.75, 0.25, 1.0, True))
        best = _interleaved(calls, rounds, reps)
        row = {"n": n, "load": load_average(), **_control_row(best, work)}
        row["two_threads_over_one"] = best["1"] / best["2"]
        rows.append(row)
    return rows


def threading_layers(sizes=(256, 512)):
    """The 2-thread stage in a new process per numba threading layer: TBB (numba's first choice, the previous
    route) against OpenMP (the scheme's choice now), each with its own control."""
    import subprocess
    import sys
    out = {}
    for layer in ("tbb", "omp"):
        env = dict(os.environ, NUMBA_THREADING_LAYER=layer,
                   PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        res = subprocess.run([sys.executable, "-c", LAYER_PROBE, str(ROOT), *map(str, sizes)], env=env,
                             capture_output=True, text=True)
        if res.returncode != 0:
            out[layer] = {"failure": res.stderr.strip().splitlines()[-1][:200] if res.stderr.strip() else "?"}
            continue
        out[layer] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


STARTUP = r"""
import sys, time
t0 = time.perf_counter()
from granconv.case import load_case
from continuum.api import build
from continuum.fv.initial import initial_state
t1 = time.perf_counter()
case = load_case(sys.argv[1])
m, grid, scheme, stepper = build(case, sys.argv[2], nx=32, nz=32, integrator="explicit")
U = initial_state(m, grid, float(case["derived"]["mean_density"]))
t2 = time.perf_counter()
rate = scheme.scan(U)[0]
U = stepper.step(U, 0.0, stepper.dt_allowed(rate))
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def startup(model="A", repeats=3):
    """A new process: imports, case + model + grid + initial state, first step (kernels from the disk cache)."""
    import subprocess
    import sys
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    best = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        r0 = os.times()
        res = subprocess.run([sys.executable, "-c", STARTUP, str(REF), model], env=env, capture_output=True,
                             text=True, check=True)
        r1 = os.times()
        wall = time.perf_counter() - t0
        imp, setup, first = map(float, res.stdout.split())
        row = {"process_wall_s": wall, "process_cpu_s": (r1.children_user - r0.children_user)
               + (r1.children_system - r0.children_system), "imports_s": imp, "setup_s": setup,
               "first_step_s": first}
        if best is None or row["process_cpu_s"] < best["process_cpu_s"]:
            best = row
    return best


def speed_accuracy(case):
    """Error against the finest run (192², explicit) vs wall time, first cycle of the paper case at Γ = 1.2."""
    kw = dict(cycles=1, average_cycles=1, converge="off", overrides={"continuum.phase_bins": 16})
    ref = solve_case(case, "A", nx=192, nz=192, integrator="explicit", **kw)

    def restrict(f, n):
        k = f.shape[-1] // n
        s = f.shape[:-2] + (n, k, n, k)
        return f.reshape(s).mean(axis=(-1, -3))

    rows = []
    for integ in ("explicit", "imex"):
        for n in (24, 48, 96):
            for cfl in ((0.4,) if integ == "explicit" else (0.4, 0.8)):
                o = dict(kw["overrides"], **{"continuum.cfl": cfl})
                sol = solve_case(case, "A", nx=n, nz=n, integrator=integ, cycles=1, average_cycles=1, converge="off",
                                 overrides=o)
                err = {}
                for var in ("rho", "jz", "jx"):
                    r = restrict(ref.phase[var], n)
                    err[var] = float(np.mean(np.abs(sol.phase[var] - r)) / np.mean(np.abs(ref.phase[var])))
                psi_r = float(np.max(np.abs(ref.cycle_mean["psi"])))
                rows.append({"integrator": integ, "n": n, "cfl": cfl, "wall_s": sol.stats["wall_s"],
                             "steps": sol.stats["steps"], "err_rho": err["rho"], "err_jz": err["jz"],
                             "err_jx": err["jx"],
                             "circulation": float(np.max(np.abs(sol.cycle_mean["psi"]))), "circulation_ref": psi_r})
    return rows, {"n": 192, "wall_s": ref.stats["wall_s"], "steps": ref.stats["steps"]}


STUDY_GRID = 48
STUDY_SCENES = [(model, gamma, R) for model in ("A", "B") for gamma in (1.2, 3.0) for R in (0.3, 10.0)]
STUDY_SETTINGS = [("explicit", 0.2), ("explicit", 0.4), ("explicit", 0.8), ("explicit-rk2", 0.4),
                  ("explicit-rk2", 0.8), ("imex", 0.2), ("imex", 0.4), ("imex", 0.8), ("auto", 0.4), ("auto", 0.8),
                  ("auto-rk2", 0.4)]


def _timed_solve(case, model, integrator, cfl, ov, n=STUDY_GRID, cycles=2):
    o = dict(ov, **{"continuum.cfl": cfl, "continuum.phase_bins": 16})
    c0 = time.process_time()
    try:
        sol = solve_case(case, model, nx=n, nz=n, cycles=cycles, average_cycles=1, integrator=integrator,
                         overrides=o, converge="off")
    except SolverBlowUp as e:
        return None, {"cpu_s": time.process_time() - c0, "failure": str(e)[:120]}
    return sol, {"cpu_s": time.process_time() - c0, "wall_s": sol.stats["wall_s"], "steps": sol.stats["steps"],
                 "visc_limited_steps": sol.stats["visc_limited_steps"], "imex_steps": sol.stats["imex_steps"]}


def integrator_study(case, scenes=STUDY_SCENES, settings=STUDY_SETTINGS):
    """Time-integration error against cost: each (model, Γ, R) at 48², 2 periods, vs explicit at CFL 0.05.

    The grid is the same for all runs of a scene, so the error is the integrator's alone (the
    spatial error, the same for every setting, is the speed_accuracy section's subject).
    Cost is process CPU time (one core; the machine is shared).
    """
    rows = []
    for model, gamma, R in scenes:
        ov = {"drive.gamma": gamma, "continuum.R": R}
        ref, ref_cost = _timed_solve(case, model, "explicit", 0.05, ov)
        if ref is None:
            rows.append({"model": model, "gamma": gamma, "R": R, "reference_failure": ref_cost["failure"]})
            continue
        psi_ref = float(np.max(np.abs(ref.cycle_mean["psi"])))
        for integ, cfl in settings:
            sol, cost = _timed_solve(case, model, integ, cfl, ov)
            row = {"model": model, "gamma": gamma, "R": R, "integrator": integ, "cfl": cfl, **cost,
                   "reference_cpu_s": ref_cost["cpu_s"]}
            if sol is not None:
                for var in ("rho", "jz", "jx"):
                    r = ref.phase[var]
                    row[f"err_{var}"] = float(np.mean(np.abs(sol.phase[var] - r)) / np.mean(np.abs(r)))
                row["err_psi"] = abs(float(np.max(np.abs(sol.cycle_mean["psi"]))) - psi_ref) / psi_ref
            rows.append(row)
    return rows


def largest_stable_dt(case, integrator, n=24, cycles=1.0, lo=1e-3, hi=0.3, iters=6):
    """Bisection (in log dt) for the largest fixed step that survives `cycles` without blow-up."""
    m = get_model("A", case)
    grid = Grid(case["derived"]["continuum_width"], case["derived"]["continuum_height"], n, n)
    sch = Scheme(m, grid)
    st = make_integrator(integrator, sch)
    U0 = initial_state(m, grid, case["derived"]["mean_density"])

    def stable(dt):
        try:
            r = integrate(sch, st, U0, cycles=cycles, average_cycles=0, phase_bins=4, dt_fixed=dt, cfl_hard=math.inf)
        except SolverBlowUp as e:
            return False, str(e)
        v = np.max(np.abs(r.U[1:] / r.U[0]))
        return bool(v < 50.0), f"max|v| = {v:.3g}"

    ok, _ = stable(lo)
    if not ok:
        return None, "unstable at the smallest step"
    why = ""
    for _ in range(iters):
        mid = math.sqrt(lo * hi)
        ok, msg = stable(mid)
        if ok:
            lo = mid
        else:
            hi, why = mid, msg
    return lo, why


def stability_map(case):
    from continuum.api import apply_overrides
    rows = []
    rho_top = None
    scans = [("T", "continuum.T", [2.0, 5.0, 10.0, 20.0, 50.0]),
             ("R", "continuum.R", [0.1, 0.3, 1.0, 3.0, 10.0, 100.0]),
             ("gamma", "drive.gamma", [0.0, 1.2, 3.0, 6.0]),
             ("b_rho_max", "continuum.b", [0.0, 0.5, 0.8, 0.9, 0.95])]
    for label, key, vals in scans:
        for v in vals:
            val = v
            if label == "b_rho_max":  # b chosen so that b·ρ_max(initial) = v
                if rho_top is None:
                    m0 = get_model("A", case)
                    g0 = Grid(case["derived"]["continuum_width"], case["derived"]["continuum_height"], 24, 24)
                    rho_top = float(initial_state(m0, g0, case["derived"]["mean_density"])[0].max())
                val = v / rho_top
            c = apply_overrides(case, {key: val})
            for integ in ("explicit", "imex"):
                dt, why = largest_stable_dt(c, integ)
                rows.append({"param": label, "value": v, "integrator": integ, "dt_max": dt, "failure": why})
    return rows


KNEE_TOL = 0.01  # the knee: the cheapest setting whose error against the finest run is within 1 %


def speed_accuracy_errors(rows):
    """Each row's errors against the 192² run: ρ and ρvz (relative L1 of the phase-resolved fields) and ψ
    (relative error of the cycle-mean circulation max|ψ|)."""
    return {"rho": [r["err_rho"] for r in rows], "jz": [r["err_jz"] for r in rows],
            "psi": [abs(r["circulation"] - r["circulation_ref"]) / r["circulation_ref"] for r in rows]}


def speed_accuracy_knees(rows, tol=KNEE_TOL):
    """Per error measure, the cheapest row (wall time) within tol of the finest run, or None if none is."""
    errs = speed_accuracy_errors(rows)
    knees = {}
    for var, e in errs.items():
        ok = [(r["wall_s"], i) for i, r in enumerate(rows) if e[i] <= tol]
        knees[var] = None if not ok else {**rows[min(ok)[1]], "error": e[min(ok)[1]]}
    return knees


def plot_speed_accuracy(rows, path):
    """Error against wall time per integrator, one panel per measure, the knee ringed (or 'none within 1 %')."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    errs, knees = speed_accuracy_errors(rows), speed_accuracy_knees(rows)
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4))
    names = {"rho": "relative L1 error of phase-resolved ρ", "jz": "relative L1 error of phase-resolved ρv_z",
             "psi": "relative error of the circulation max|ψ|"}
    for integ, cfl, mk in (("explicit", 0.4, "o-"), ("imex", 0.4, "s-"), ("imex", 0.8, "^-")):
        idx = [i for i, r in enumerate(rows) if r["integrator"] == integ and r["cfl"] == cfl]
        for a, var in zip(ax, names):
            a.loglog([rows[i]["wall_s"] for i in idx], [errs[var][i] for i in idx], mk, label=f"{integ}, cfl {cfl}")
            for i in idx:
                a.annotate(f"{rows[i]['n']}²", (rows[i]["wall_s"], errs[var][i]), fontsize=7, xytext=(3, 3),
                           textcoords="offset points")
    for a, var in zip(ax, names):
        a.axhline(KNEE_TOL, color="red", lw=0.8, ls=":")
        k = knees[var]
        if k is None:
            a.text(0.03, 0.25, f"no setting within {KNEE_TOL:.0%} (dotted): no knee", transform=a.transAxes,
                   color="red", fontsize=8)
        else:
            a.loglog(k["wall_s"], k["error"], "o", ms=15, mfc="none", mec="red", mew=1.5)
            lo, hi = np.log(a.get_xlim())
            left = (np.log(k["wall_s"]) - lo) / (hi - lo) < 0.5  # label on the side with room
            a.annotate(f"knee: {k['integrator']}, cfl {k['cfl']:g}, {k['n']}²", (k["wall_s"], k["error"]),
                       xytext=(10, -16) if left else (-14, 2), textcoords="offset points", color="red", fontsize=8,
                       ha="left" if left else "right")
        a.set_xlabel("wall time [s] (1 cycle, 1 core, shared machine)")
        a.set_ylabel(f"{names[var]} vs 192²")
        a.legend(fontsize=8, loc="upper right")
        a.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"Model A, paper case (T = R = 10, L = 10, Γ = 1.2): speed vs accuracy "
                 f"(knee: cheapest within {KNEE_TOL:.0%} of the 192² run, dotted)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_stability_map(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    params = ["T", "R", "gamma", "b_rho_max"]
    names = {"T": "T", "R": "R", "gamma": "Γ", "b_rho_max": "b·ρmax (initial)"}
    fig, ax = plt.subplots(1, 4, figsize=(15, 3.8))
    for a, p in zip(ax, params):
        for integ, mk in (("explicit", "o-"), ("imex", "s-")):
            sel = [r for r in rows if r["param"] == p and r["integrator"] == integ]
            x = [r["value"] for r in sel]
            y = [r["dt_max"] if r["dt_max"] else np.nan for r in sel]
            a.plot(x, y, mk, label=integ)
            for xi, yi, r in zip(x, y, sel):  # how the first unstable step failed
                f = r["failure"]
                code = ("ρ≤0" if "rho <= 0" in f else "ρ≥1/b" if "1/b" in f else "NaN" if "NaN" in f
                        else "CFL" if "CFL" in f else "|v|" if "max|v|" in f else "")
                a.annotate(code, (xi, yi), fontsize=6, xytext=(2, -9 if integ == "explicit" else 4),
                           textcoords="offset points")
        a.set_yscale("log")
        if p in ("T", "R"):
            a.set_xscale("log")
            vals = sorted({r["value"] for r in rows if r["param"] == p})
            a.set_xticks(vals, [f"{v:g}" for v in vals])
            a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        a.set_xlabel(names[p])
        a.set_ylabel("largest stable fixed dt (24², 1 cycle)")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Stability map: largest stable fixed step per integrator (others at the paper case); "
                 "labels: how the first unstable step failed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def roofline(stage_rows, bw):
    """Fraction of the streaming roofline: a fused stage moves ≥ 72 B per cell (read Us, U0; write out)."""
    bound = bw / 72.0
    return [{"model": r["model"], "n": r["n"], "roofline_cell_stages_per_s": bound,
             "fused_fraction_of_roofline": r["cell_stages_per_s"]["fused"] / bound} for r in stage_rows]


def _control_text(r):
    return (f"control (compute-bound prange) 2/1 threads {r['control_two_over_one']:.2f}x, load {r['load']}")


def print_side_by_side(res):
    mach = res["machine"]
    print(f"\nload average {mach['load_before']} -> {mach['load_after']}, triad {mach['triad_GB_s']:.2f} GB/s, "
          f"threading layer {mach['threading_layer']}")
    for r in res["stages"]:
        sp = r["cell_stages_per_s"]
        extra = (f", fused/old {r['fused_over_old']:.2f}x, fused/numpy {r['fused_over_numpy']:.1f}x"
                 if "fused_over_old" in r else "")
        print(f"  stage {r['model']} {r['n']}²: " + ", ".join(f"{k} {v:.3g}" for k, v in sp.items())
              + f" | new/previous {r['fused_over_previous']:.2f}x{extra}, 2 threads/1 {r['two_threads_over_one']:.2f}x"
              f", U0 != Us / U0 = Us {r['two_arrays_over_one']:.2f}x"
              f" | {_control_text(r)}")
    for r in res["roofline"]:
        print(f"  roofline {r['model']} {r['n']}²: fused at {100 * r['fused_fraction_of_roofline']:.0f} % of "
              f"{r['roofline_cell_stages_per_s']:.3g} cell-stages/s")
    for r in res["steps"]:
        sp = r["cell_steps_per_s"]
        print(f"  explicit step {r['model']} {r['n']}²: " + ", ".join(f"{k} {v:.3g}" for k, v in sp.items())
              + f" | new/previous RK3 {r['RK3_new_over_previous']:.2f}x RK2 {r['RK2_new_over_previous']:.2f}x, "
              f"2 threads/1 RK3 {r['RK3_two_threads_over_one']:.2f}x RK2 {r['RK2_two_threads_over_one']:.2f}x"
              f" | {_control_text(r)}")
        print(f"  time-loop step {r['model']} {r['n']}²: loop/step RK3 {r['RK3_loop_over_step']:.2f}x RK2 "
              f"{r['RK2_loop_over_step']:.2f}x, loop 2 threads/1 RK3 {r['RK3_loop_two_threads_over_one']:.2f}x RK2 "
              f"{r['RK2_loop_two_threads_over_one']:.2f}x; trapezoid integral kernel/numpy "
              f"{r['integral_kernel_over_numpy']:.2f}x")
    for layer, v in res.get("threading_layers", {}).items():
        if "rows" not in v:
            print(f"  layer {layer}: not measured ({v.get('failure')})")
            continue
        for r in v["rows"]:
            print(f"  stage A {r['n']}², new process, layer {v['layer']}: 2 threads/1 {r['two_threads_over_one']:.2f}x"
                  f" | {_control_text(r)}")
    for k, v in res["startup"].items():
        print(f"  start-up {k}: " + ", ".join(f"{a} {b:.2f}" for a, b in v.items()))


def speed_side_by_side(case):
    """Everything speed, in one interleaved run: stages, steps, 1 vs 2 threads with the control, threading
    layers, roofline, start-up."""
    from continuum.fv.kernels_fused import prefer_openmp
    prefer_openmp()  # as a Scheme on 2 threads does: the control and the stages share one thread pool
    machine = {"cpu_count": os.cpu_count(), "load_before": load_average()}
    bw = triad_bandwidth()
    machine["triad_GB_s"] = bw / 1e9
    stages = stage_speeds(case, "A") + stage_speeds(case, "B", sizes=(128, 256))
    steps = step_speeds(case, "A") + step_speeds(case, "B", sizes=(128, 256))
    machine["threading_layer"] = numba.threading_layer()
    layers = threading_layers()
    start = {"A": startup("A"), "B": startup("B")}
    machine["load_after"] = load_average()
    res = {"machine": machine, "stages": stages, "roofline": roofline(stages, bw), "steps": steps,
           "threading_layers": layers, "startup": start}
    print_side_by_side(res)
    return res


def _merge_json(part):
    """docs/bench/continuum.json updated with `part` (the speed and the study sections are written separately)."""
    old = json.loads(OUT_JSON.read_text()) if OUT_JSON.exists() else {}
    old.update(part)
    OUT_JSON.parent.mkdir(parents=True, exist_ok=True)
    OUT_JSON.write_text(json.dumps(old, indent=2) + "\n")


def test_bench_continuum_speed():
    """The speed section (`-k speed`, about 4 min): stages, steps, 1 vs 2 threads, control, start-up."""
    t0 = time.perf_counter()
    res = speed_side_by_side(load_case(REF))
    res["speed_wall_s"] = time.perf_counter() - t0
    _merge_json(res)


def test_bench_continuum_study():
    """Integrator study, speed against accuracy, stability map (and their figures)."""
    case = load_case(REF)
    t0 = time.perf_counter()
    study = integrator_study(case)
    for r in study:
        print(r)
    sa, sa_ref = speed_accuracy(case)
    smap = stability_map(case)
    _merge_json({"integrator_study": study, "speed_accuracy": sa, "speed_accuracy_ref": sa_ref,
                 "speed_accuracy_knees": speed_accuracy_knees(sa), "stability_map": smap,
                 "study_wall_s": time.perf_counter() - t0})
    FIG.mkdir(parents=True, exist_ok=True)
    plot_speed_accuracy(sa, FIG / "continuum_speed_accuracy.png")
    plot_stability_map(smap, FIG / "continuum_stability_map.png")
    for r in sa:
        print(r)
    for r in smap:
        print(r)
