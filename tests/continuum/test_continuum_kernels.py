"""The compiled finite-volume kernels: cached on disk across processes, any model file's pressure law."""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from granconv.fields import Grid

from continuum.fv.scheme import Scheme
from continuum.verification.mms import mms_case

ROOT = Path(__file__).resolve().parents[2]

PROBE = textwrap.dedent("""
    import json, sys
    import numba
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    import law_c
    from continuum.fv import kernels_numba as kn
    from continuum.models.model_a import eos as eos_isothermal
    r = np.full((4, 5), 0.5); z = np.zeros((4, 5)); u, w, c = z.copy(), z.copy(), z.copy()
    out = {}
    for name, law in (("isothermal", eos_isothermal), ("new_law", getattr(law_c, sys.argv[2]))):
        kn.primitives(kn.kernel_eos(law), r, z, z, u, w, c, np.array([2.0, 0.5]))
        out[name] = float(c[0, 0])
    st = kn.primitives.stats
    print(json.dumps({"c": out, "hits": sum(st.cache_hits.values()), "misses": sum(st.cache_misses.values())}))
""")

LAW_C = textwrap.dedent("""
    import numba

    @numba.njit(cache=True)
    def slope(rho):
        return 2.0 * rho

    @numba.njit(cache=True)
    def eos(rho, p):
        return p[0] * rho * rho, p[0] * slope(rho)
""")


def _probe(tmp_path, law="eos"):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    res = subprocess.run([sys.executable, "-c", PROBE, str(tmp_path), law], env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_kernels_load_from_the_disk_cache_in_a_new_process(tmp_path):
    """Dispatcher-typed pressure laws do not defeat cache=True: the second process compiles nothing."""
    (tmp_path / "law_c.py").write_text(LAW_C)
    first = _probe(tmp_path)
    second = _probe(tmp_path)
    assert first["misses"] == 2 and first["hits"] == 0, first
    assert second["misses"] == 0 and second["hits"] == 2, second
    # a law from a new file works without touching the kernels: c² = 2 p0 ρ; isothermal c² = T/(1 − bρ)²
    assert abs(second["c"]["new_law"] - (2 * 2.0 * 0.5) ** 0.5) < 1e-14
    assert abs(second["c"]["isothermal"] - (2.0 / (1 - 0.25) ** 2) ** 0.5) < 1e-14


def test_a_changed_law_recompiles(tmp_path):
    """The kernel's cache entry is keyed by the law's module source: editing only a helper the law calls
    (as model C's laws call g0) is not served the kernel compiled with the old helper inlined."""
    (tmp_path / "law_c.py").write_text(LAW_C)
    _probe(tmp_path)
    (tmp_path / "law_c.py").write_text(LAW_C.replace("2.0 * rho", "4.0 * rho"))
    again = _probe(tmp_path)
    assert again["misses"] == 1 and again["hits"] == 1, again
    assert abs(again["c"]["new_law"] - (4 * 2.0 * 0.5) ** 0.5) < 1e-14


# one xdist worker for all eight: they share one compilation of each kernel (fused serial and
# prange rows, operators, column), 90-110 s on cold caches, paid once instead of on both workers
@pytest.mark.xdist_group("fused_kernels")
@pytest.mark.parametrize("periodic,nx,nz", [(False, 7, 5), (False, 16, 13), (True, 9, 6), (True, 1, 9)])
@pytest.mark.parametrize("chi", [0.0, 0.7])
def test_fused_stage_equals_the_numpy_reference(periodic, nx, nz, chi):
    """One RK stage (fluxes, walls/periodic, body force, viscous incl. χ, source): fused = ops = numpy to round-off."""
    model, _, _ = mms_case(chi=chi)
    grid = Grid(2.0, 1.0, nx, nz)
    rng = np.random.default_rng(nx * nz)
    Us = np.stack([1 + 0.3 * rng.random((nz, nx)), rng.normal(size=(nz, nx)), rng.normal(size=(nz, nx))])
    U0 = Us + 0.1 * rng.normal(size=Us.shape)
    S = rng.normal(size=Us.shape)
    outs = {}
    for backend, threads in (("numpy", 1), ("numba-ops", 1), ("numba", 1), ("numba", 2)):
        sch = Scheme(model, grid, periodic=periodic, backend=backend, threads=threads)
        sch.forcing = lambda t, U, out: out.__iadd__(S * (1.0 + t))
        out = np.empty_like(Us)
        sch.stage(U0, Us, out, 0.3, 0.01, 1.0, 2.0, 3.0, True)
        outs[(backend, threads)] = out
    ref = outs[("numpy", 1)]
    for key, out in outs.items():
        assert np.max(np.abs(out - ref)) <= 1e-14 * np.max(np.abs(ref)), key


def test_fused_scan_matches_the_operator_scan():
    model, _, _ = mms_case()
    grid = Grid(2.0, 1.0, 8, 6)
    rng = np.random.default_rng(3)
    U = np.stack([0.5 + rng.random((6, 8)), rng.normal(size=(6, 8)), rng.normal(size=(6, 8))])
    fused, ops = Scheme(model, grid), Scheme(model, grid, backend="numba-ops")
    assert fused.scan(U)[1:] == ops.scan(U)[1:]
    assert abs(fused.scan(U)[0] - ops.scan(U)[0]) <= 1e-15 * ops.scan(U)[0]
    for k, i, value, code in ((2, 3, -0.1, 2), (4, 1, np.nan, 1), (1, 5, 1.0 / model.b, 3)):
        V = U.copy()
        V[0, k, i] = value
        assert fused.scan(V)[1:] == (k, i, code) == ops.scan(V)[1:]


def test_a_law_that_no_longer_exists_does_not_break_the_cache(tmp_path):
    """A plain-function law is pickled by name into the kernel's cache index; once that name is gone,
    numba could not read the index at all — the kernels must then recompile, not fail."""
    (tmp_path / "law_c.py").write_text("def eos(rho, p):\n    return p[0] * rho, p[0]\n")
    _probe(tmp_path)
    (tmp_path / "law_c.py").write_text("def renamed(rho, p):\n    return p[0] * rho, p[0]\n")
    again = _probe(tmp_path, law="renamed")
    assert abs(again["c"]["new_law"] - 2.0 ** 0.5) < 1e-14


def _moving(model, grid, rng):
    rho = 0.3 + 0.4 * rng.random((grid.nz, grid.nx))
    return np.stack([rho, rho * rng.normal(size=rho.shape), rho * rng.normal(size=rho.shape)])


@pytest.mark.parametrize("model_name", ["A", "B"])
@pytest.mark.parametrize("integrator", ["explicit", "explicit-rk2", "auto"])
def test_a_step_scanned_in_its_last_pass_equals_the_operator_step(model_name, integrator):
    """The fused step (the scan in its last stage or relaxation pass, the one-pass relaxation) gives the
    operator path's new state to round-off and the same scan as a fresh one, on 1 and 2 threads."""
    from granconv.case import load_case
    from continuum.fv.integrators import make_integrator
    from continuum.models import get_model
    from tests.helpers.cli import EXAMPLES
    model = get_model(model_name, load_case(EXAMPLES / "paper_reference.toml"))
    grid = Grid(10.0, 10.0, 12, 9)
    U = _moving(model, grid, np.random.default_rng(5))
    ops = Scheme(model, grid, backend="numba-ops")
    st = make_integrator(integrator, ops)
    dt = 0.5 * st.dt_allowed(ops.scan(U)[0])
    ref = st.step(U, 0.7, dt)
    for threads in (1, 2):
        fused = Scheme(model, grid, threads=threads)
        new = make_integrator(integrator, fused).step(U, 0.7, dt)
        assert np.max(np.abs(new - ref)) <= 1e-14 * np.max(np.abs(ref))
        got = fused.scan(new)  # the step's own scan
        assert got == fused.scan(new)  # a full scan of the same array
        assert got[1:] == ops.scan(ref)[1:]


def test_the_fused_scan_reports_the_first_bad_cell():
    """A bad density in the output of the one-pass relaxation (model B; scanned row by row as the last stage
    does) is found where the full scan finds it (the first in row order)."""
    from granconv.case import load_case
    from continuum.models import get_model
    from tests.helpers.cli import EXAMPLES
    model = get_model("B", load_case(EXAMPLES / "paper_reference.toml"))
    grid = Grid(2.0, 1.0, 8, 6)
    U = _moving(model, grid, np.random.default_rng(4))
    sch = Scheme(model, grid)
    for bad, first in (([(2, 3)], (2, 3)), ([(4, 1), (2, 6), (2, 7)], (2, 6))):
        V = U.copy()
        for k, i in bad:
            V[0, k, i] = -5.0
        out = sch.relax(V, np.empty_like(V), 0.3, 0.01, scan=True)
        assert sch.scan(out)[1:] == first + (2,) == Scheme(model, grid, backend="numba-ops").scan(out)[1:]


@pytest.mark.xdist_group("fused_kernels")
@pytest.mark.parametrize("periodic,nx,nz", [(False, 7, 9), (True, 16, 13)])
def test_two_bands_equal_one_thread_bit_for_bit(periodic, nx, nz):
    """The stage on two row bands (each recomputing its halo rows) is the one-thread stage bit for bit,
    its scan too, including which bad cell is reported first when there are bad cells in both bands."""
    model, _, _ = mms_case(chi=0.7)
    grid = Grid(2.0, 1.0, nx, nz)
    rng = np.random.default_rng(nx + nz)
    Us = np.stack([1 + 0.3 * rng.random((nz, nx)), rng.normal(size=(nz, nx)), rng.normal(size=(nz, nx))])
    U0 = Us + 0.1 * rng.normal(size=Us.shape)
    one, two = Scheme(model, grid, periodic=periodic, threads=1), Scheme(model, grid, periodic=periodic, threads=2)
    for bad in ([], [(nz - 2, 3)], [(nz - 1, 1), (1, nx - 1)]):
        V = Us.copy()
        for k, i in bad:
            V[2, k, i] = 1e300  # the stage's output is not finite there
        outs, scans = [], []
        for sch in (one, two):
            out = np.empty_like(V)
            sch.stage(U0, V, out, 0.3, 0.01, 1.0, 2.0, 3.0, True, scan=True)
            outs.append(out)
            scans.append(sch.scan(out))
        assert np.array_equal(outs[0], outs[1], equal_nan=True)
        assert scans[0] == scans[1]
        assert (scans[0][3] != 0) == bool(bad)


@pytest.mark.parametrize("threads", [1, 2])
def test_relaxation_folded_into_the_last_stage_is_bit_for_bit_the_separate_pass(threads):
    """Model B: the last stage relaxing each output row in cache = the stage, then the relaxation pass, then
    a scan (the route before the fold), bit for bit; the one-pass relaxation = the numpy-glue one to round-off."""
    from granconv.case import load_case
    from continuum.models import get_model
    from tests.helpers.cli import EXAMPLES
    model = get_model("B", load_case(EXAMPLES / "paper_reference.toml"))
    grid = Grid(10.0, 10.0, 12, 11)
    rng = np.random.default_rng(7)
    U, Us = _moving(model, grid, rng), _moving(model, grid, rng)
    fused, ops = Scheme(model, grid, threads=threads), Scheme(model, grid, backend="numba-ops")
    a, b = fused.relax(U, np.empty_like(U), 0.4, 0.02), ops.relax(U, np.empty_like(U), 0.4, 0.02)
    assert np.max(np.abs(a - b)) <= 1e-15 * np.max(np.abs(b)) and not np.array_equal(a, U)
    assert np.array_equal(a, Scheme(model, grid).relax(U, np.empty_like(U), 0.4, 0.02))  # bands = one thread
    folded = fused.stage(U, Us, np.empty_like(U), 0.4, 0.02, 1.0, 1.0, 2.0, True, scan=True, relax_after=(0.41, 0.01))
    scan = fused.scan(folded)
    apart = fused.stage(U, Us, np.empty_like(U), 0.4, 0.02, 1.0, 1.0, 2.0, True)
    fused.relax(apart, apart, 0.41, 0.01)
    assert not np.array_equal(folded, fused.stage(U, Us, np.empty_like(U), 0.4, 0.02, 1.0, 1.0, 2.0, True))
    assert np.array_equal(folded, apart)
    assert scan == fused.scan(apart)
