"""Manufactured solutions for the full 2D model-A equations: observed order ≥ 1.9, both integrators."""
import pytest

from continuum.verification.mms import observed_orders, run_mms


@pytest.mark.parametrize("integrator,chi", [("explicit", 0.5), ("explicit-rk2", 0.5), ("imex", 0.5), ("imex", 0.0)])
def test_mms_second_order(integrator, chi):
    # χ = 0.5 exercises the mixed-derivative term (sparse-LU IMEX), χ = 0 the sine-transform IMEX
    errs = [run_mms(n, integrator, t_end=0.25, chi=chi)["L1"] for n in (8, 16, 32)]
    orders = observed_orders(errs)
    assert all(o >= 1.9 for o in orders), (errs, orders)  # (min() would pass a NaN from a blown-up run)


@pytest.mark.slow
@pytest.mark.parametrize("integrator", ["explicit", "imex"])
def test_mms_second_order_fine(integrator):
    res = [run_mms(n, integrator, t_end=0.5) for n in (16, 32, 64)]
    for norm in ("L1", "L2"):
        orders = observed_orders([r[norm] for r in res])
        assert all(o >= 1.9 for o in orders), (norm, orders)


def test_numba_and_numpy_kernels_agree():
    a = run_mms(8, "explicit", backend="numba", t_end=0.1)
    b = run_mms(8, "explicit", backend="numpy", t_end=0.1)
    assert abs(a["L1"] - b["L1"]) < 1e-12 * a["L1"] + 1e-15
