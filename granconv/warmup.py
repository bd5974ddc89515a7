"""Compile the numba kernels into their on-disk caches once, at install time (`make setup`).

Every kernel is `cache=True`, keyed by the source of its module, so a kernel compiled here is loaded,
not compiled, by the first solve, coarse-graining or test of a session that runs the same code. Without
this the first process of each kind pays numba's compiler (90–110 s for the fused stages of the three
models on a cold machine) and two test workers may pay it at once. What is warmed: each registered
model's solve on a tiny grid with every integrator it accepts, and the coarse-graining deposit with
each kernel shape. A kernel that changes later simply recompiles on first use.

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


def warm_solves() -> list[str]:
    """One short solve per model and integrator (a refused combination is skipped, not an error)."""
    from continuum.api import solve_case
    from continuum.models import model_names
    from granconv.case import validate
    from granconv.errors import InputError, SolverBlowUp

    case = validate(TINY_CASE)
    done = []
    for model in model_names():
        for integrator in INTEGRATORS:
            try:
                solve_case(case, model, cycles=1, average_cycles=1, integrator=integrator)
                done.append(f"solve {model} {integrator}")
            except (InputError, SolverBlowUp, ValueError) as e:
                done.append(f"solve {model} {integrator}: skipped ({str(e).splitlines()[0][:80]})")
            except Exception as e:  # noqa: BLE001 - a warm-up must not fail an install; say what broke
                done.append(f"solve {model} {integrator}: FAILED ({type(e).__name__}: {str(e)[:80]}); compiles on first use")
    return done


def warm_deposits() -> list[str]:
    """The coarse-graining deposit for each kernel kind, on a few random grains."""
    from coarse_grain.kernels import Depositor
    from granconv.fields import Grid

    rng = np.random.default_rng(0)
    x, z = rng.uniform(0, 10, 50), rng.uniform(0, 10, 50)
    done = []
    for kind in ("lucy", "gaussian"):
        for names in (("m", "jx", "jz"), ("m", "jx", "jz", "kxx", "kxz", "kzz")):
            dep = Depositor(Grid(10.0, 10.0, 16, 16), kind, 1.0, names)
            dep.deposit(x, z, np.ones((50, len(names))))
            dep.deposit_frames(x[None], z[None], np.ones((1, 50, len(names))))  # the stage's route
            done.append(f"deposit {kind} {len(names)} fields")
    return done


def main(argv=None) -> int:
    c0 = time.process_time()
    for line in warm_solves() + warm_deposits():
        print(f"warmup: {line}", flush=True)
    print(f"warmup: numba caches filled in {time.process_time() - c0:.1f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
