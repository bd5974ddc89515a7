"""The deposit routes: the default ("auto": fixed window for Lucy, rows for Gaussian) and the row kernel
against the plain direct sum and against the fixed-window kernel (the reference route), and the
clipped stencil.

Particles inside the box, on its walls and corners, and outside it (where a window leaves the
padded grid and the clipped kernel takes over), on one and on two threads, one frame at a time and
many frames at once (frames split over the threads).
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


def _route(route, grid, kind, w, names, x, z, a, threads=1):
    try:
        Depositor.route = route
        return Depositor(grid, kind, w, names, threads=threads).deposit(x, z, a)
    finally:
        Depositor.route = "auto"


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("kind, w", [("lucy", 1.2), ("gaussian", 0.9), ("lucy", 2.6)])
def test_row_kernel_equals_direct_sum(kind, w, threads):
    grid = Grid(14.0, 11.0, 21, 17)
    x, z, a = _particles()
    fast = Depositor(grid, kind, w, NAMES, threads=threads).deposit(x, z, a)
    ref = direct_sum(grid, kind, w, x, z, a, [PARITY_X[n] for n in NAMES], [PARITY_Z[n] for n in NAMES])
    assert np.max(np.abs(fast - ref)) < 1e-12 * np.max(np.abs(ref))


@pytest.mark.parametrize("kind, w, nx", [("lucy", 1.2, 21), ("gaussian", 0.9, 21), ("lucy", 2.6, 21),
                                         ("gaussian", 0.3, 21), ("lucy", 1.9, 64), ("gaussian", 2.0, 9),
                                         ("lucy", 1.2, 6)])
@pytest.mark.parametrize("names", [NAMES[:3], NAMES])
def test_row_kernel_equals_window_kernel(kind, w, nx, names):
    """Windows 1-17 cells wide (rows padded to 8 and 16), grids with and without room for the padding."""
    grid = Grid(14.0, 11.0, nx, 17)
    x, z, a = _particles()
    a = a[:, :len(names)]
    ref = _route("window", grid, kind, w, names, x, z, a)
    new = _route("rows", grid, kind, w, names, x, z, a)
    assert np.abs(ref).max() > 0
    assert np.max(np.abs(new - ref)) <= 1e-13 * np.max(np.abs(ref))


@pytest.mark.parametrize("threads", [1, 2, 3])
@pytest.mark.parametrize("route, kind", [("auto", "lucy"), ("auto", "gaussian"), ("rows", "lucy")])
def test_frames_at_once_equal_frame_by_frame(threads, route, kind):
    """deposit_frames splits 5 frames over the threads (blocks of 1-3 frames); each equals the reference."""
    grid = Grid(14.0, 11.0, 21, 17)
    x, z, a = _particles()
    rng = np.random.default_rng(6)
    X = np.stack([rng.permutation(x) for _ in range(5)])
    Z = np.stack([rng.uniform(0, 11, x.size) for _ in range(5)])
    A = rng.normal(size=(5, x.size, 3))
    try:
        Depositor.route = route
        many = Depositor(grid, kind, 1.2, NAMES[:3], threads=threads).deposit_frames(X, Z, A)
    finally:
        Depositor.route = "auto"
    for f in range(5):
        ref = _route("window", grid, kind, 1.2, NAMES[:3], X[f], Z[f], A[f])
        assert np.max(np.abs(many[f] - ref)) <= 1e-13 * np.max(np.abs(ref))


def test_routes_equal_outside_the_box():
    grid = Grid(14.0, 11.0, 21, 17)
    x = np.array([-1.5, 15.2, -9.0, 7.0, 7.0])
    z = np.array([5.0, 5.0, 5.0, 12.9, -0.7])
    a = np.random.default_rng(5).normal(size=(5, 6))
    old = _route("clipped", grid, "lucy", 1.2, NAMES, x, z, a)
    assert np.abs(old).max() > 0
    for route in ("window", "rows"):
        new = _route(route, grid, "lucy", 1.2, NAMES, x, z, a)
        assert np.max(np.abs(new - old)) <= 1e-14 * np.max(np.abs(old))


def test_threads_from_the_environment(monkeypatch):
    monkeypatch.setenv("GRANCONV_THREADS", "2")
    assert env_threads() == 2
    monkeypatch.setenv("GRANCONV_THREADS", "0")
    with pytest.raises(InputError, match="GRANCONV_THREADS"):
        env_threads()
