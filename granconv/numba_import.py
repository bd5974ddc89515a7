"""numba for the project's kernel modules, with its array support loaded without the BLAS probe.

numba loads its array support (`numba.np.arraymath`) when a process runs its first numba function, and
that module imports `scipy.linalg.cython_blas` once to learn whether a BLAS is there: 0.25–0.37 s of CPU
in every process (docs/continuum.md, "Start-up"), the one scipy import left on the explicit solve route.
The answer only chooses how `np.convolve` and `np.correlate` are compiled (through BLAS or a plain
loop); no kernel of the project calls either, and `np.dot` and `np.linalg` keep their BLAS (they import
it themselves when a kernel uses them). So the array support is loaded here with that one module
hidden, and scipy.linalg imports as usual afterwards (the Floquet and IMEX routes use it).

Kernel modules import numba from here (`from granconv.numba_import import numba` or `njit`) so that this runs
before any of their functions does; a process that imported scipy.linalg already gains nothing and
loses nothing.
"""
from __future__ import annotations

import sys

import numba

_PROBED = "scipy.linalg.cython_blas"


def _array_support_without_blas_probe() -> None:
    if "numba.np.arraymath" in sys.modules or _PROBED in sys.modules:
        return
    sys.modules[_PROBED] = None  # an ImportError for this one import, which numba catches
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        del sys.modules[_PROBED]


_array_support_without_blas_probe()

njit = numba.njit

__all__ = ["numba", "njit"]
