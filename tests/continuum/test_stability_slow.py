"""Slow convergence checks at the paper's parameters (make validate): T = R = 10, H = 10, Gamma = 1.2."""
import numpy as np
import pytest

from continuum.floquet.base_state import Column, base_state
from continuum.floquet.monodromy import adaptive_scan, branch_of, scan_q

REF = Column.of("A", T=10.0, R=10.0, gamma=1.2, H=10.0)


@pytest.mark.slow
def test_sigma_converges_with_grid_and_step_and_stays_negative():
    qs = [0.05, 0.3172, 0.4, 0.6]                   # 0.3172: top of the harmonic tongue sqrt(T) q = 1
    out = {}
    for nz, cfl in ((300, 1.0), (300, 0.5), (400, 1.0)):
        bs = base_state(REF, nz, cfl=cfl)
        assert bs.residual < 1e-10
        out[(nz, cfl)] = scan_q(bs, qs)[0]
    a, a_dt, b = out[(300, 1.0)], out[(300, 0.5)], out[(400, 1.0)]
    assert np.max(np.abs(a - a_dt)) < 1e-4          # time step converged
    assert np.max(np.abs(a - b)) < 1e-3             # grid: 300 -> 400 within 1e-3 (second order)
    assert np.all(b < -0.015)                       # the bouncing state is stable at Gamma = 1.2
    assert b[1] > b[0] - 0.03 and b[1] > b[2] + 0.01  # the tongue stands above the pair at q = 0.4


@pytest.mark.slow
def test_interior_maximum_is_the_harmonic_tongue_on_two_grids():
    """The converged interior maximum of sigma_eff(q) (docs/model_a_stability.md): the real-multiplier
    tongue at sqrt(T) q = 1, the same on nz = 300 and 400."""
    found = {}
    for nz in (300, 400):
        s = adaptive_scan(base_state(REF, nz), 0.1, 1.0, 10)
        top = min(s.samples, key=lambda x: abs(x.q - s.q_interior))
        assert branch_of(top.mu) == 1 and abs(s.q_interior - 1 / np.sqrt(10.0)) < 0.005
        found[nz] = s.interior_max
    assert abs(found[300] - found[400]) < 1e-3 and found[400] < 0


@pytest.mark.slow
def test_no_sign_change_of_the_finite_q_maximum_between_1_05_and_1_2():
    for g in (1.05, 1.2):
        bs = base_state(REF.with_(gamma=g), 300)
        sig = scan_q(bs, [0.1, 0.3, 0.4, 0.5, 0.7, 1.0])[0]
        assert np.all(sig < 0), (g, sig)
