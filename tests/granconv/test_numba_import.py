"""granconv.numba_import: numba's array support without the BLAS probe, and nothing lost by it."""
from __future__ import annotations

import subprocess
import sys

from tests.helpers.cli import ROOT

PROBE = r"""
import sys
import numpy as np
from coarse_grain import kernels                   # a kernel module: numba comes from granconv.numba_import
from granconv.numba_import import numba

@numba.njit
def twice(x):
    return 2.0 * x

assert twice(1.5) == 3.0
print("after a numba call, scipy.linalg loaded:", "scipy.linalg" in sys.modules)

import scipy.linalg                                # imports as usual afterwards
a = np.array([[4.0, 1.0], [2.0, 3.0]])
assert np.allclose(sorted(scipy.linalg.eigvals(a).real), [2.0, 5.0])

@numba.njit
def blas_routes(m, v):                            # np.dot and np.linalg keep their BLAS
    return np.dot(m, v), np.linalg.solve(m, v)

d, s = blas_routes(a, np.array([1.0, 2.0]))
assert np.allclose(d, a @ [1.0, 2.0]) and np.allclose(a @ s, [1.0, 2.0])
print("ok")
"""


def test_numba_runs_without_loading_scipy_linalg_and_linalg_still_works():
    p = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=ROOT,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split("\n")[0].endswith("False"), p.stdout
    assert p.stdout.strip().endswith("ok"), p.stdout


def test_a_process_that_loaded_scipy_linalg_first_is_untouched():
    """Importing scipy.linalg before numba: the guard steps aside (numba probes BLAS as usual)."""
    code = ("import scipy.linalg\nfrom granconv.numba_import import numba\nfrom numba.np import arraymath\n"
            "print(arraymath._HAVE_BLAS)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip() == "True"
