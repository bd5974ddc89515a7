"""Step rejection and the diffusion cut of the time loop (continuum.fv.timeloop), on model C's small box:
a bad step is redone in halves with the energy budget rolled back; a dilute cell beside a hot dense one
gets the step its discrete diffusion needs."""
import math

import numpy as np
import pytest

from continuum.fv import timeloop
from continuum.fv.initial import initial_state
from continuum.fv.integrators import make_integrator
from continuum.fv.kernels_energy import face_diffusion
from continuum.fv.scheme import Scheme
from continuum.fv.timeloop import integrate
from continuum.verification.energy_checks import BOX_VALUES
from continuum.verification.mms_c import model_c
from granconv.errors import SolverBlowUp
from granconv.fields import Grid


def _box(n=8, gamma=2.0):
    m = model_c({**BOX_VALUES, "restitution": 0.8, "wall_restitution": 0.7}, gamma=gamma)
    grid = Grid(4.0, 4.0, n, n)
    sch = Scheme(m, grid)
    return sch, make_integrator("explicit", sch, cfl=0.4), initial_state(m, grid, 0.3, 0.05)


def _residual(res):
    b = {k: np.diff(np.asarray(v)) for k, v in res.stats["energy_budget"].items() if k != "floor_cells"}
    scale = max(abs(b["work"][0]), abs(b["dissipated"][0]), abs(b["energy"][0]))
    return abs(b["energy"][0] - (b["work"][0] - b["dissipated"][0] - b["wall_loss"][0] + b["floor"][0])) / scale


def test_a_rejected_step_is_redone_in_halves_and_the_budget_stays_closed():
    # steps planned at Courant 0.4 against a hard limit of 0.3: every advection-limited step fails once
    sch, st, U = _box()
    with pytest.raises(SolverBlowUp, match="CFL violated"):
        integrate(sch, st, U, cycles=1, phase_bins=4, cfl_hard=0.3, max_halvings=0)
    sch, st, U = _box()
    res = integrate(sch, st, U, cycles=1, phase_bins=4, cfl_hard=0.3)
    assert res.stats["rejected_steps"] > 0 and res.stats["max_cfl"] <= 0.3
    assert _residual(res) < 1e-12  # the discarded steps' work, dissipation and floor energy are not counted
    assert res.stats["energy_budget"]["floor_cells"][-1] == sch.floor_cells


def test_steps_that_pass_are_unchanged_bit_for_bit():
    a = [integrate(*_box(), cycles=1, phase_bins=4, max_halvings=h) for h in (0, 8)]
    assert a[1].stats["rejected_steps"] == 0 and np.array_equal(a[0].U, a[1].U)
    assert a[0].stats["energy_budget"] == a[1].stats["energy_budget"]


def test_exhausted_rejection_names_time_place_limit_and_halvings():
    sch, st, U = _box()
    with pytest.raises(SolverBlowUp) as e:
        integrate(sch, st, U, cycles=1, phase_bins=4, cfl_hard=1e-3, max_halvings=2)
    msg = str(e.value)
    assert "CFL violated" in msg and "x = " in msg and "t = " in msg and "after 2 halvings" in msg
    assert "\n" not in msg


@pytest.mark.parametrize("periodic", [False, True])
def test_face_diffusion_is_the_largest_face_coefficient_over_the_cell_density(periodic):
    rng = np.random.default_rng(3)
    C, rho = rng.uniform(0.1, 2.0, (5, 6)), rng.uniform(1e-3, 1.0, (5, 6))
    U = np.stack([rho, 0 * rho, 0 * rho, rho])
    f = C.copy()
    nb = [np.roll(C, s, axis=a) for a, s in ((0, 1), (0, -1), (1, 1), (1, -1))]
    mask = [np.arange(5)[:, None] > 0, np.arange(5)[:, None] < 4,
            np.arange(6)[None, :] > 0 if not periodic else True, np.arange(6)[None, :] < 5 if not periodic else True]
    for c, ok in zip(nb, mask):
        f = np.where(ok, np.maximum(f, 0.5 * (C + c)), f)
    assert math.isclose(face_diffusion(U, C, 3.0, periodic, False), float(np.max(3.0 * f / rho)), rel_tol=1e-14)


def _dilute_cell():
    """Hot, sheared gas at rest elsewhere; one cell 300× more dilute than its neighbours."""
    sch, st, U = _box(gamma=0.0)
    U[1:3] = 0.0
    U[0] = 0.02
    U[0, 3, 4] = 0.02 / 300
    T = np.full(U[0].shape, 2.0)
    T[4, :] *= 50.0
    U[1, 4, :] = U[0, 4, :]
    U[3] = U[0] * T + 0.5 * U[1] ** 2 / U[0]
    return sch, st, U


def test_a_dilute_cell_beside_a_hot_one_gets_the_step_its_diffusion_needs(monkeypatch):
    sch, st, U = _dilute_cell()
    sch.scan(U)
    face = sch.operator_viscous_rate()
    assert face > 50 * sch.viscous_rate()  # the per-cell rate misses the hot neighbour's face coefficient
    monkeypatch.setattr(timeloop, "DIFF_HARD", math.inf)  # the per-cell bound alone: steps 100× too long
    res = integrate(sch, st, U.copy(), cycles=0.25, phase_bins=4, max_halvings=0)
    assert res.stats["dt_max"] * face > 100.0 and res.stats["face_diffusion_cut_steps"] == 0
    monkeypatch.undo()
    sch, st, U = _dilute_cell()
    sch.scan(U)
    res = integrate(sch, st, U, cycles=0.25, phase_bins=4, max_halvings=0)
    assert res.stats["face_diffusion_cut_steps"] > 0 and res.stats["rejected_steps"] == 0
    assert res.stats["dt_min"] * face <= 2.0 * (1 + 1e-12)  # the first step: SSP-RK3's viscous number on the face rate
