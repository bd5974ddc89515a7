"""What a solve computes without scipy agrees with scipy: the bed at rest (quadrature against DOP853
shooting), Brent's method (line by line), the stream function's sine transform; and a solve imports no scipy
beyond what numba itself loads."""
import math
import subprocess
import sys

import numpy as np
import pytest

from granconv.case import load_case, with_overrides
from continuum.fv import initial as I
from continuum.models import get_model

from tests.helpers.cli import EXAMPLES, ROOT

PAPER = EXAMPLES / "paper_reference.toml"


def _bed(path, model, **over):
    case = with_overrides(load_case(path), over)
    return get_model(model, case), case["derived"]["continuum_height"], case["derived"]["mean_density"]


@pytest.mark.parametrize("path,model,over", [
    (PAPER, "A", {}), (PAPER, "A", {"continuum.b": 0.5}), (PAPER, "B", {}),
    (EXAMPLES / "default.toml", "A", {"continuum.b": 0.5}),
], ids=["A", "A-dense", "B", "A-default-dense"])
def test_quadrature_rest_profile_matches_the_reference_shooting(path, model, over):
    """The reference integrates ln ρ to rtol 1e-11 (|ln ρ| up to 9 here): the two agree to 2e-10."""
    m, H, md = _bed(path, model, **over)
    z, fast = I.fast_hydrostatic_profile(m, H, md)  # raises Uncertified if the quadrature cannot vouch
    _, ref = I.reference_hydrostatic_profile(m, H, md)
    assert np.max(np.abs(fast / ref - 1)) < 2e-10
    assert np.trapezoid(fast, z) / H == pytest.approx(md, rel=1e-13)


def test_quadrature_rest_profile_is_the_exponential_to_round_off():
    """Model A with b = 0: ρ = ρ0 exp(−z/T) exactly, ρ0 from the trapezoid mean (the reference's definition)."""
    m, H, md = _bed(PAPER, "A", **{"continuum.T": 3.0})
    z, fast = I.fast_hydrostatic_profile(m, H, md)
    shape = np.exp(-z / 3.0)
    exact = md * H / np.trapezoid(shape, z) * shape
    assert np.max(np.abs(fast / exact - 1)) < 1e-13


def test_profiles_the_quadrature_cannot_vouch_for_go_to_the_reference():
    """The default bed under model B rests with its foot at ρ_c (the slope vanishes there)."""
    m, H, md = _bed(EXAMPLES / "default.toml", "B")
    with pytest.raises(I.Uncertified):
        I.fast_hydrostatic_profile(m, H, md)
    z, prof = I.hydrostatic_profile(m, H, md)
    assert np.array_equal(prof, I.reference_hydrostatic_profile(m, H, md)[1])


def test_brent_is_scipys_brentq_bit_for_bit():
    from scipy.optimize import brentq
    for f, a, b in ((lambda x: x**3 - 2, 0.0, 3.0), (lambda x: math.exp(x) - 5, -10.0, 10.0),
                    (lambda x: math.cos(x) - x, 0.0, 1.0), (lambda x: math.tanh(50 * (x - 0.3)), -1.0, 2.0),
                    (lambda x: (x - 1e-3) ** 5, -1.0, 1.0)):
        assert I._brent(f, a, b) == brentq(f, a, b, xtol=1e-15, rtol=1e-14, maxiter=200)


@pytest.mark.parametrize("nz,nx", [(48, 32), (254, 169), (7, 1)])
def test_stream_function_sine_transform_is_scipys(nz, nx):
    import scipy.fft
    from granconv.fields import _sine_basis
    rng = np.random.default_rng(nz)
    rhs, lam = rng.standard_normal((nz, nx)), -1.0 - rng.random((nz, nx))
    ref = scipy.fft.idstn(scipy.fft.dstn(rhs, type=2) / lam, type=2)
    (sz, iz), (sx, ix) = _sine_basis(nz), _sine_basis(nx)
    assert np.max(np.abs(iz @ ((sz @ rhs @ sx.T) / lam) @ ix.T - ref)) < 1e-13 * np.max(np.abs(ref))


NO_SCIPY = r"""
import sys
from granconv.case import load_case
from continuum.api import solve_case
sol = solve_case(load_case(sys.argv[1]), "A", nx=32, nz=32, cycles=1, average_cycles=1, integrator="explicit",
                 overrides={"continuum.R": 0.5})
mods = sorted({m.split(".")[1] for m in sys.modules if m.startswith("scipy.") and m.count(".") >= 1})
print(" ".join(mods))
"""


def test_an_explicit_solve_imports_no_scipy():
    """No scipy module is loaded, not even scipy.linalg, which numba's BLAS probe would import
    (granconv.numba_import loads numba's array support without it)."""
    p = subprocess.run([sys.executable, "-c", NO_SCIPY, str(PAPER)], capture_output=True, text=True, cwd=ROOT,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    loaded = set(p.stdout.split())
    assert not loaded & {"integrate", "optimize", "fft", "special", "sparse", "interpolate", "linalg"}, loaded
