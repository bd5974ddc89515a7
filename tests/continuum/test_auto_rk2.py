"""`auto-rk2`: SSP-RK2 steps where the explicit viscous bound (1.5) allows, IMEX steps only where it binds."""
import numpy as np

from continuum.api import solve_case

from tests.helpers.synthetic_fields import twin_case


def _solve(integrator, **continuum):
    case = twin_case(cycles=1, continuum={"average_cycles": 1, **continuum})
    return solve_case(case, "A", integrator=integrator)


def test_auto_rk2_is_explicit_rk2_where_advection_binds():
    a, e = _solve("auto-rk2"), _solve("explicit-rk2")
    assert a.stats["imex_steps"] == 0 and a.stats["steps"] == e.stats["steps"]
    assert np.array_equal(a.phase["rho"], e.phase["rho"]) and np.array_equal(a.phase["jx"], e.phase["jx"])


def test_auto_rk2_takes_imex_steps_only_where_the_viscous_limit_binds():
    """At R = 0.05 every step is beyond the explicit bound: all IMEX, the same steps as `auto`."""
    a, b = _solve("auto-rk2", R=0.05), _solve("auto", R=0.05)
    assert a.stats["imex_steps"] == a.stats["steps"] == b.stats["imex_steps"] > 0
    assert np.array_equal(a.phase["rho"], b.phase["rho"])
    assert a.params["integrator"] == "auto-rk2" and b.params["integrator"] == "auto"
