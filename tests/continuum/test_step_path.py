"""The time loop's per-step work outside the stages: the same numbers as the numpy expressions it replaces."""
import numpy as np

from continuum.fv.kernels_fused import trapezoid_add, trapezoid_add_rows


def test_trapezoid_kernel_is_bitwise_the_numpy_expression():
    rng = np.random.default_rng(3)
    for shape in ((3, 17, 9), (5, 8, 12)):  # a state, and an energy model's averaged state (U and ρT)
        U, Un = rng.standard_normal(shape), rng.standard_normal(shape) * 1e3
        start = rng.standard_normal(shape)
        for h in (0.5e-3, 0.5 * 0.0123456789, 3.3):
            want = start.copy()
            want += h * (U + Un)
            for blocks in (None, 1, 2, 3):  # one pass, or bands of rows on threads
                got = start.copy()
                if blocks is None:
                    trapezoid_add(got, U, Un, h)
                else:
                    trapezoid_add_rows(got, U, Un, h, blocks)
                assert got.tobytes() == want.tobytes(), (shape, h, blocks)
