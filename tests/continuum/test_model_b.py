"""Model B on the generic solver: manufactured solution, mass, τ → ∞ limit, V0 cut-off, locking, bad input."""
import json
import math

import numpy as np
import pytest

from tests.helpers.cli import EXAMPLES, assert_one_line_error, run_cli
from granconv.case import load_case
from granconv.fields import Grid, read_fields

from continuum.api import apply_overrides, solve_case
from continuum.fv.initial import initial_state
from continuum.fv.integrators import make_integrator
from continuum.models import get_model
from continuum.models.base import ModelBase
from continuum.models.model_a import eos as eos_isothermal
from continuum.models.model_b import relax_factors, relaxation_velocity
from continuum.fv.timeloop import integrate
from continuum.fv.scheme import Scheme
from continuum.verification import mms_b as mms

REF = EXAMPLES / "paper_reference.toml"


@pytest.fixture(scope="module")
def case():
    return load_case(REF)


def mms_model(case, tau):
    c = apply_overrides(case, {"model_b.tau": tau, "model_b.rho_c": 1.0, "model_b.c0_sq": 1.0,
                               "model_b.mu": 0.05, "model_b.beta": 0.5, "drive.gamma": 1.2})
    return get_model("B", c)


# ---------------------------------------------------------------- verification
@pytest.mark.parametrize("integrator", ["explicit", "imex"])
def test_mms_second_order_with_relaxation(case, integrator):
    """Full model-B equations incl. (V(ρ,t) − vz)/τ with τ = 0.5: observed L1 order ≥ 1.9 in ρ, vx, vz."""
    m = mms_model(case, 0.5)
    errs = [mms.run(m, n, integrator, t_end=0.5)[0] for n in (16, 32, 64)]
    orders = mms.orders(errs)
    assert orders.min() >= 1.9, (errs, orders)
    assert errs[-1].max() < 2e-4


def test_mms_relaxation_term_is_exercised(case):
    """The manufactured source must carry the relaxation: a model with another τ misses the exact solution."""
    m_ok, m_wrong = mms_model(case, 0.5), mms_model(case, 5.0)  # solver relaxes with τ = 5, the source assumes 0.5
    src = mms.sources(m_ok, *np.meshgrid(np.linspace(0.1, 0.9, 5), np.linspace(0.1, 0.9, 5)), 0.3, 1.0, 1.0)
    e_ok = mms.run(m_ok, 16, "explicit", t_end=0.5, source_model=m_ok)[0]
    e_bad = mms.run(m_wrong, 16, "explicit", t_end=0.5, source_model=m_ok)[0]
    assert np.abs(src[2]).max() > 0.1
    assert e_bad[2] > 20 * e_ok[2], (e_ok, e_bad)


@pytest.mark.parametrize("tau", [1e-3, 0.3, 1.0, 1e3])
def test_relax_update_is_the_exact_solution(tau):
    """relax_factors against a tight ODE integration of dvz/ds = (V0(−1 + Γ sin s) − vz)/τ."""
    from scipy.integrate import solve_ivp
    gamma, v0, vz0 = 1.3, 0.7, 0.25
    for t, h in ((0.2, 0.05), (2.0, 0.5), (5.0, 1e-4)):
        a, gain = relax_factors(t, h, tau, gamma)
        ref = solve_ivp(lambda s, y: [(v0 * (-1 + gamma * math.sin(s)) - y[0]) / tau], (t, t + h), [vz0],
                        method="Radau", rtol=1e-12, atol=1e-14).y[0, -1]
        assert a * vz0 + v0 * gain == pytest.approx(ref, abs=1e-10)


def test_relax_stiff_limit_follows_V():
    """τ ≪ h: vz lands on V(ρ, t+h) (the diffusing-void limit), whatever vz was."""
    a, gain = relax_factors(1.0, 0.1, 1e-8, 1.2)
    assert a == 0.0
    assert gain == pytest.approx(-1 + 1.2 * math.sin(1.1), abs=1e-7)


def test_V0_cutoff_and_kink(case):
    """V0 = (ρc − ρ)^β below ρc, exactly 0 at and above ρc; relax there only damps vz (locking)."""
    for beta in (0.2, 0.5, 1.0):
        m = get_model("B", apply_overrides(case, {"model_b.beta": beta, "model_b.rho_c": 0.6}))
        rho = np.array([0.0, 0.3, 0.59999, 0.6, 0.6000001, 0.9, 5.0])
        v0 = relaxation_velocity(rho, m.relax_params)
        assert np.all(np.isfinite(v0))
        assert np.all(v0[3:] == 0.0)
        assert v0[:3] == pytest.approx((0.6 - rho[:3]) ** beta)
        R = np.repeat(rho[None, 1:], 2, axis=0)  # relax acts on ρvz: a cell needs ρ > 0 (the scan's first check)
        mz = R * 0.4
        mx = np.full_like(R, 0.1)
        m.relax_momentum(R, mx, mz, 0.7, 0.3)
        a, gain = relax_factors(0.7, 0.3, m.tau, m.gamma)
        assert np.all(mz[:, 2:] == R[:, 2:] * (a * (R[:, 2:] * 0.4 / R[:, 2:])))  # V = 0: pure decay to the box
        assert mz[:, :2] / R[:, :2] == pytest.approx(np.broadcast_to(a * 0.4 + v0[1:3] * gain, (2, 2)))
        assert np.all(mx == 0.1)  # ρvx is not relaxed


class _ModelA0(ModelBase):
    """Test-local model A with the body force switched off: b = χ = 0, T = c0², 1/R = μ."""
    name = "A0"
    eos = staticmethod(eos_isothermal)

    def __init__(self, case, c0_sq, mu):
        super().__init__(case)
        self.eos_params = np.array([c0_sq, 0.0])
        self.nu, self.chi = mu, 0.0

    def body_force(self, t):
        return 0.0, 0.0

    def rest_acceleration(self, rho):
        return 0.0 * rho


def _run_same_grid(model, case, integrator, nx=16, nz=16):
    d = case["derived"]
    grid = Grid(d["continuum_width"], d["continuum_height"], nx, nz)
    scheme = Scheme(model, grid)
    stepper = make_integrator(integrator, scheme, cfl=0.4)
    U0 = initial_state(model, grid, 0.36, 0.2)
    # a sloshing start: a vertical velocity field, so advection and viscosity are exercised
    X, Z = np.meshgrid(grid.x / grid.width, grid.z / grid.height)
    U0[2] = U0[0] * 0.5 * np.sin(np.pi * X) * np.sin(np.pi * Z)
    U0[1] = U0[0] * 0.3 * np.sin(2 * np.pi * X) * np.sin(np.pi * Z)
    return integrate(scheme, stepper, U0, cycles=0.5, phase_bins=8, dt_fixed=0.01).U


@pytest.mark.parametrize("integrator", ["explicit", "imex"])
def test_tau_infinity_is_model_A_without_body_force(case, integrator):
    """τ = ∞: model B equals model A with b = χ = 0, T = c0², 1/R = μ and no body force, to round-off;
    finite large τ approaches it like 1/τ."""
    base = apply_overrides(case, {"model_b.c0_sq": 7.0, "model_b.mu": 0.15, "drive.gamma": 1.2})
    a0 = _run_same_grid(_ModelA0(base, 7.0, 0.15), base, integrator)
    diffs = {}
    for tau in (math.inf, 1e5, 1e6):
        cb = {**base, "model_b": {**base["model_b"], "tau": tau}}
        mb = get_model("B", cb)
        ub = _run_same_grid(mb, cb, integrator)
        diffs[tau] = float(np.max(np.abs(ub - a0)) / np.max(np.abs(a0)))
    assert diffs[math.inf] < 1e-13, diffs
    assert diffs[1e5] / diffs[1e6] == pytest.approx(10.0, rel=0.05), diffs


def test_mass_conserved_and_locking_bounded_positive(case):
    """A dense bed driven hard: ρ reaches and passes ρc (V0 = 0, locked) and the scheme stays
    bounded and positive, with mass to 1e-12."""
    ov = {"continuum.mean_density": 0.55, "model_b.rho_c": 0.6, "model_b.beta": 0.5, "model_b.tau": 0.05,
          "drive.gamma": 3.0, "continuum.perturbation": 0.05, "continuum.phase_bins": 8}
    sol = solve_case(case, "B", overrides=ov, nx=24, nz=24, cycles=3, average_cycles=1)
    s = sol.stats
    assert s["mass_drift_max"] < 1e-12
    rho = np.concatenate([sol.snapshots["rho"].ravel(), sol.phase["rho"].ravel()])
    assert rho.max() > 0.6, "the test must reach the locking density"
    assert np.all(np.isfinite(rho)) and rho.min() > 0
    assert rho.max() < 1.0  # bounded (no pile-up blow-up at the kink)
    vz = sol.snapshots["vz"]
    # |v| stays of the order of the relaxation target max|V| = ρc^β (1 + Γ)
    assert np.nanmax(np.abs(vz)) < 3 * 0.6**0.5 * (1 + 3.0)
    locked = sol.snapshots["rho"] >= 0.6
    assert locked.any()


@pytest.mark.parametrize("beta", [0.2, 1.0])
def test_locking_other_exponents(case, beta):
    ov = {"continuum.mean_density": 0.54, "model_b.rho_c": 0.55, "model_b.beta": beta, "model_b.tau": 0.1,
          "drive.gamma": 2.5, "continuum.perturbation": 0.05, "continuum.phase_bins": 8}
    sol = solve_case(case, "B", overrides=ov, nx=24, nz=24, cycles=2, average_cycles=1)
    rho = sol.snapshots["rho"]
    assert rho.max() > 0.55 and rho.min() > 0 and np.all(np.isfinite(sol.snapshots["jz"]))
    assert sol.stats["mass_drift_max"] < 1e-12


def test_stable_step_does_not_shrink_with_tau(case):
    """The step is the advective one for every τ (no relaxation limit); a stiff run (τ = 1e-3) at a
    fixed step 20 τ with the explicit stepper stays bounded (exact relaxation)."""
    dts = {}
    for tau in (1e-3, 1.0, 1e3):
        sol = solve_case(case, "B", overrides={"model_b.tau": tau, "continuum.phase_bins": 8}, nx=24, nz=24,
                         cycles=1, average_cycles=1)
        assert sol.stats["visc_limited_steps"] == 0
        dts[tau] = sol.stats["dt_min"]
        assert np.all(np.isfinite(sol.snapshots["jz"]))
        # the step is as large as the advective (|v| + c) limit allows: Courant number ≈ cfl = 0.4
        assert 0.3 < sol.stats["max_cfl"] <= 0.45, sol.stats
    # the small-τ flow is faster (vz follows V, |V| up to 1.7), which alone shortens the advective step
    assert dts[1e-3] >= 0.7 * dts[1e3], dts
    sol = solve_case(case, "B", overrides={"model_b.tau": 1e-3, "continuum.phase_bins": 8}, nx=24, nz=24,
                     cycles=1, average_cycles=1, integrator="explicit", dt_fixed=0.02)
    assert np.nanmax(np.abs(sol.snapshots["vz"])) < 0.6**0.5 * (1 + 1.2) * 1.5
    assert sol.snapshots["rho"].min() > 0


def test_rest_state_is_balanced(case):
    """Γ = 0: the hydrostatic start c0² ∂zρ/ρ = −V0(ρ)/τ stays at rest (up to the O(h²) imbalance of
    cell averages in a scheme that is not well balanced: |v| ~ 3e-5 against |V0| ~ 0.5)."""
    sol = solve_case(case, "B", overrides={"drive.gamma": 0.0, "continuum.phase_bins": 4}, nx=24, nz=24,
                     cycles=1, average_cycles=1)
    assert np.nanmax(np.abs(sol.snapshots["vz"])) < 5e-4
    assert np.nanmax(np.abs(sol.snapshots["vx"])) < 5e-4


# ---------------------------------------------------------------- CLI and bad input
def _write_case(tmp_path, extra_b="", mean=None):
    text = REF.read_text()
    if mean is not None:
        text = text.replace("[continuum]\n", f"[continuum]\nmean_density = {mean}\n")
    text += "\n[model_b]\n" + extra_b
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("extra,frag", [("beta = 1.5\n", "model_b.beta"), ("tau = 0.0\n", "model_b.tau"),
                                        ("tau = -1.0\n", "model_b.tau"), ("rho_c = 0.0\n", "model_b.rho_c"),
                                        ("mu = -0.1\n", "model_b.mu")])
def test_cli_bad_parameters(tmp_path, extra, frag):
    p = _write_case(tmp_path, extra)
    proc = run_cli("solve", "B", p, "--out", tmp_path / "out", "--nx", "24", "--nz", "24", "--cycles", "1", "--quiet")
    assert_one_line_error(proc, frag)


def test_cli_locked_initial_bed(tmp_path):
    p = _write_case(tmp_path, "rho_c = 0.5\n", mean=0.7)
    proc = run_cli("solve", "B", p, "--out", tmp_path / "out", "--nx", "24", "--nz", "24", "--cycles", "1", "--quiet")
    assert_one_line_error(proc, "model_b.rho_c", "rho_c everywhere")


def test_model_rejects_bad_values_directly(case):
    from granconv.errors import InputError
    for key, val, frag in (("beta", 1.2, "model_b.beta"), ("tau", -2.0, "model_b.tau"), ("tau", 0.0, "model_b.tau"),
                           ("rho_c", -0.1, "model_b.rho_c"), ("mu", -1.0, "model_b.mu")):
        c = {**case, "model_b": {**case["model_b"], key: val}}
        with pytest.raises(InputError, match=frag):
            get_model("B", c)


def test_cli_solve_b_writes_solution(tmp_path):
    p = _write_case(tmp_path)
    proc = run_cli("solve", "B", p, "--out", tmp_path, "--nx", "24", "--nz", "24", "--cycles", "1", "--quiet")
    assert proc.returncode == 0, proc.stderr
    fs = read_fields(tmp_path / "solution_B.h5")
    assert fs.attrs["model"] == "B"
    assert fs.get("cycle_mean", "rho").shape == (24, 24)
    assert json.loads(fs.attrs["params_json"])["tau"] == 1.0
