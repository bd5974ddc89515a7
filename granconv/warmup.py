"""Compile the numba kernels into their on-disk caches once, at install time (`make setup`).

Every kernel is `cache=True`, keyed by the source of its module, so a kernel compiled here is loaded,
not compiled, by the first solve, coarse-graining or test of a session that runs the same code. Without
this the first process of each kind pays numba's compiler (90–110 s for the fused stages of the three
models on a cold machine) and two test workers may pay it at once. What is warmed: each registered
model's solve on a tiny grid with every integrator it accepts, in the boxes and on the paths a case or
the environment can select (side walls, periodic box, periodic column, the operator backend, two
threads); the Floquet kernels of each bouncing-column model; the coarse-graining deposit with each
kernel shape, on one and two threads, and the running moments. A kernel that changes later simply
recompiles on first use.

    python -m granconv.warmup [--jobs 1|2]   # prints what was compiled and the CPU seconds it took

`--jobs 2` (the default on two cores or more) runs the parts in two processes at once (`SPLIT`).
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

UNIT_MM_5HZ = 9.80665 / (2 * np.pi * 5.0) ** 2 * 1e3  # g/ω² at 5 Hz, mm
# the fit twins' box: 4 × 4 paper units at 5 Hz, where 10 × 10 cells resolve the Stokes layer at R = 1
TINY_CASE = {"name": "warmup", "drive": {"gamma": 1.2, "frequency_hz": 5.0}, "fill": {"layers": 8},
             "box": {"width_mm": 4 * UNIT_MM_5HZ, "height_mm": 4 * UNIT_MM_5HZ, "gap_mm": 1.2},
             "continuum": {"T": 10.0, "R": 1.0, "mean_density": 0.3, "nx": 10, "nz": 10, "cycles": 1,
                           "average_cycles": 1, "converge": "off"},
             "model_b": {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0, "rho_c": 0.6, "beta": 0.5}}
INTEGRATORS = ("explicit", "explicit-rk2", "imex")


# the kernel variants a case or the environment selects: (label, continuum settings, backend, threads)
VARIANTS = (("walls", {}, "numba", "1"),
            ("periodic box", {"x_boundary": "periodic", "perturbation": 0.01}, "numba", "1"),
            ("periodic column", {"x_boundary": "periodic"}, "numba", "1"),
            ("operator backend", {}, "numba-ops", "1"),
            ("2 threads", {}, "numba", "2"))


def _attempt(label: str, fn) -> str:
    """Run one warm-up item; a refused combination is skipped, any other failure reported, never raised."""
    from granconv.errors import InputError, SolverBlowUp

    c0 = time.process_time()
    try:
        fn()
        return f"{label} ({time.process_time() - c0:.1f} s CPU)"
    except (InputError, SolverBlowUp, ValueError) as e:
        return f"{label}: skipped ({str(e).splitlines()[0][:80]})"
    except Exception as e:  # noqa: BLE001 - a warm-up must not fail an install; say what broke
        return f"{label}: FAILED ({type(e).__name__}: {str(e)[:80]}); compiles on first use"


def warm_solves(energy: bool) -> list[str]:
    """One short solve per model with (or without) an energy equation, integrator and kernel variant."""
    from continuum.api import solve_case
    from continuum.models import declarations
    from granconv.case import validate

    done = []
    saved = os.environ.get("GRANCONV_THREADS")
    try:
        for label, edits, backend, threads in VARIANTS:
            case = validate({**TINY_CASE, "continuum": {**TINY_CASE["continuum"], **edits}})
            os.environ["GRANCONV_THREADS"] = threads
            for model in [n for n, d in declarations().items() if bool(getattr(d, "ENERGY", False)) == energy]:
                for integrator in INTEGRATORS:
                    done.append(_attempt(f"solve {model} {integrator} ({label})", lambda: solve_case(
                        case, model, cycles=1, average_cycles=1, integrator=integrator, backend=backend)))
    finally:
        os.environ.pop("GRANCONV_THREADS") if saved is None else os.environ.__setitem__("GRANCONV_THREADS", saved)
    return done


def warm_floquet() -> list[str]:
    """The bouncing column's base state and tangent period map (row and column kernels) per model."""
    from continuum.floquet.base_state import Column, base_state
    from continuum.floquet.tangent import nvec, period_map, period_map_columns
    from continuum.models import model_names

    def one(model):
        bs = base_state(Column.of(model, T=10.0, R=1.0, gamma=1.2, H=4.0).check(), 16)
        V = np.random.default_rng(0).standard_normal((nvec(16), 2))
        period_map(bs, np.array([0.0, 0.5]), V)
        period_map_columns(bs, 0.5, V[:, 0])

    return [_attempt(f"floquet {model}", lambda: one(model)) for model in model_names()]


def warm_deposits() -> list[str]:
    """The coarse-graining deposit for each kernel kind, on a few random grains."""
    from coarse_grain.kernels import Depositor
    from coarse_grain.stats import Moments
    from granconv.fields import Grid

    rng = np.random.default_rng(0)
    x, z = rng.uniform(0, 10, 50), rng.uniform(0, 10, 50)
    done = []
    for kind in ("lucy", "gaussian"):
        for names in (("m", "jx", "jz"), ("m", "jx", "jz", "kxx", "kxz", "kzz")):
            for threads in (1, 2):
                dep = Depositor(Grid(10.0, 10.0, 16, 16), kind, 1.0, names, threads=threads)
                dep.deposit(x, z, np.ones((50, len(names))))
                dep.deposit_frames(np.stack([x, z]), np.stack([z, x]), np.ones((2, 50, len(names))))  # the stage's
                # route; two frames, so 2 threads take the parallel kernel
                done.append(f"deposit {kind} {len(names)} fields, {threads} thread(s)")
    moments = Moments((3, 4, 4))
    for _ in range(2):
        moments.add(rng.uniform(size=(3, 4, 4)))
    done.append("running moments")
    return done


# the warm-up's parts, and how `--jobs 2` splits them over two processes. The two never compile into the
# same disk cache: numba picks a new cache entry's file name from the index it read, so two processes adding
# entries to one index at once could each take the same name. Apart are kernels_fused / kernels_numba with
# models A and B's laws and the Floquet kernels (which call those laws), and kernels_energy with model C's
# laws and coarse_grain. Each model's one- and two-thread fused stages compile in one process, one after the
# other, as before the split (a stage compiled against a cached `stage_block` can differ in the last bit).
GROUPS = {"solves": lambda: warm_solves(energy=False), "energy solves": lambda: warm_solves(energy=True),
          "floquet": lambda: warm_floquet(), "deposits": lambda: warm_deposits()}
SPLIT = (("solves", "floquet"), ("energy solves", "deposits"))


def run_groups(names) -> None:
    """Warm the named groups in this process, printing each item and each group's CPU seconds."""
    for name in names:
        c0 = time.process_time()
        for line in GROUPS[name]():
            print(f"warmup: {line}", flush=True)
        print(f"warmup: {name}: {time.process_time() - c0:.1f} s CPU", flush=True)


def run_split(parts) -> float:
    """Each part in its own process (`--groups`), all at once; returns their CPU seconds."""
    import resource
    import subprocess

    procs = [subprocess.Popen([sys.executable, "-m", "granconv.warmup", "--groups", ",".join(p)]) for p in parts]
    for p in procs:
        p.wait()
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _jobs(argv) -> int | None:
    """The value of `--jobs N` (1 or 2; default 2 on a machine with 2 cores or more), None when not valid."""
    text = argv[argv.index("--jobs") + 1] if "--jobs" in argv[:-1] else None
    if text is None:
        return 2 if (os.cpu_count() or 1) >= 2 else 1
    return int(text) if text in ("1", "2") else None


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--groups" in argv[:-1]:
        run_groups(argv[argv.index("--groups") + 1].split(","))
        return 0
    jobs = _jobs(argv)
    if jobs is None or any(a.startswith("-") and a != "--jobs" for a in argv):
        print(f"warmup: {' '.join(argv)} is invalid; allowed: --jobs 1 or --jobs 2", file=sys.stderr)
        return 2
    c0, w0 = time.process_time(), time.perf_counter()
    if jobs == 1:
        run_groups(GROUPS)
        cpu = time.process_time() - c0
    else:
        cpu = run_split(SPLIT)
    print(f"warmup: numba caches filled in {cpu:.1f} s CPU, {time.perf_counter() - w0:.1f} s wall ({jobs} process(es))")
    return 0


if __name__ == "__main__":
    sys.exit(main())
