"""The fixed-window deposit kernel (default) against the plain direct sum and the clipped-stencil kernel.

Particles inside the box, on its walls and corners, and outside it (where the window leaves the
padded grid and the clipped kernel takes over), on one and on two threads.
"""
import numpy as np
import pytest

from coarse_grain.kernels import PARITY_X, PARITY_Z, Depositor, env_threads
from granconv.errors import InputError
from granconv.fields import Grid

from tests.helpers.cg import direct_sum

NAMES = ("m", "jx", "jz", "kxx", "kxz", "kzz")


def _particles():
    rng = np.random.default_rng(4)
    x = np.r_[rng.uniform(0, 14, 50), 0.0, 14.0, 0.0, 14.0, 7.0]
    z = np.r_[rng.uniform(0, 11, 50), 0.0, 11.0, 11.0, 0.0, 1e-9]
    return x, z, rng.normal(size=(x.size, 6))


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("kind, w", [("lucy", 1.2), ("gaussian", 0.9), ("lucy", 2.6)])
def test_window_kernel_equals_direct_sum(kind, w, threads):
    grid = Grid(14.0, 11.0, 21, 17)
    x, z, a = _particles()
    fast = Depositor(grid, kind, w, NAMES, threads=threads).deposit(x, z, a)
    ref = direct_sum(grid, kind, w, x, z, a, [PARITY_X[n] for n in NAMES], [PARITY_Z[n] for n in NAMES])
    assert np.max(np.abs(fast - ref)) < 1e-12 * np.max(np.abs(ref))


def test_window_kernel_equals_clipped_kernel_outside_the_box():
    grid = Grid(14.0, 11.0, 21, 17)
    x = np.array([-1.5, 15.2, -9.0, 7.0, 7.0])
    z = np.array([5.0, 5.0, 5.0, 12.9, -0.7])
    a = np.random.default_rng(5).normal(size=(5, 6))
    new = Depositor(grid, "lucy", 1.2, NAMES).deposit(x, z, a)
    try:
        Depositor.window = False
        old = Depositor(grid, "lucy", 1.2, NAMES).deposit(x, z, a)
    finally:
        Depositor.window = True
    assert np.abs(old).max() > 0
    assert np.max(np.abs(new - old)) <= 1e-14 * np.max(np.abs(old))


def test_threads_from_the_environment(monkeypatch):
    monkeypatch.setenv("GRANCONV_THREADS", "2")
    assert env_threads() == 2
    monkeypatch.setenv("GRANCONV_THREADS", "0")
    with pytest.raises(InputError, match="GRANCONV_THREADS"):
        env_threads()
