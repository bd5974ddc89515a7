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

    python -m granconv.warmup        # prints what was compiled and the CPU seconds it took
"""
from __future__ import annotations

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

    try:
        fn()
        return label
    except (InputError, SolverBlowUp, ValueError) as e:
        return f"{label}: skipped ({str(e).splitlines()[0][:80]})"
    except Exception as e:  # noqa: BLE001 - a warm-up must not fail an install; say what broke
        return f"{label}: FAILED ({type(e).__name__}: {str(e)[:80]}); compiles on first use"


def warm_solves() -> list[str]:
    """One short solve per model, integrator and kernel variant."""
    import os

    from continuum.api import solve_case
    from continuum.models import model_names
    from granconv.case import validate

    done = []
    saved = os.environ.get("GRANCONV_THREADS")
    try:
        for label, edits, backend, threads in VARIANTS:
            case = validate({**TINY_CASE, "continuum": {**TINY_CASE["continuum"], **edits}})
            os.environ["GRANCONV_THREADS"] = threads
            for model in model_names():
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


def main(argv=None) -> int:
    c0 = time.process_time()
    for warm in (warm_solves, warm_floquet, warm_deposits):
        for line in warm():
            print(f"warmup: {line}", flush=True)
    print(f"warmup: numba caches filled in {time.process_time() - c0:.1f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
