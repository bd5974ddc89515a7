"""The periodic base state is the same orbit whether reached by plain periods or by Newton-Krylov."""
import numpy as np

import continuum.floquet.base_state as B

SOFT = B.Column.of("A", T=10.0, R=2.0, gamma=1.2, H=10.0)


def test_plain_periods_and_newton_reach_the_same_orbit(monkeypatch):
    plain = B.base_state(SOFT, 60)
    assert plain.newton_iters == 0 and plain.residual < 1e-10  # contracts fast here: no Newton needed
    monkeypatch.setattr(B, "PLAIN_RATE", 0.0)  # every contraction counts as slow: Newton from 1e-5
    newton = B.base_state(SOFT, 60)
    assert newton.newton_iters >= 1 and newton.residual < 1e-10
    assert newton.nsteps == plain.nsteps
    assert abs(newton.rho0.sum() - plain.rho0.sum()) < 1e-10 * plain.rho0.sum()  # Newton kept the mass
    assert np.max(np.abs(newton.y0 - plain.y0)) < 1e-8 * np.max(np.abs(plain.y0))
