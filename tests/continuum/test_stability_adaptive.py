"""Adaptive q refinement of sigma_eff(q): it finds the narrow resonance tongues a fixed grid misses,
agrees with a brute-force fine scan, and tracking the maxima across Gamma agrees with a full scan.
Small grid (R = 2, nz = 60: ~15 ms per q), the T = R = 10 numbers are in docs/model_a_stability.md."""
import math

import h5py
import numpy as np
import pytest

from continuum.floquet.base_state import Column, base_state
from continuum.floquet.monodromy import (adaptive_scan, branch_of, find_gamma_c, resonances, sample_q,
                                         scan_gamma, track_maxima)
from tests.helpers.cli import assert_one_line_error, run_cli

SOFT = Column.of("A", T=10.0, R=2.0, gamma=1.2, H=10.0)


@pytest.fixture(scope="module")
def soft():
    return base_state(SOFT, 60)


@pytest.fixture(scope="module")
def soft_scan(soft):
    return adaptive_scan(soft, 0.05, 2.0, 12)


def test_branch_and_resonances():
    assert branch_of(0.8 + 0j) == 1 and branch_of(-0.5 + 0j) == -1 and branch_of(0.5 + 0.1j) == 0
    q = resonances(SOFT, 0.1, 0.5)
    assert np.allclose(q, np.array([1, 2, 3]) / (2 * math.sqrt(10.0)))  # sqrt(T) q = n/2


def test_adaptive_scan_finds_the_tongues_a_fixed_grid_misses(soft, soft_scan):
    a = soft_scan
    fixed = [sample_q(soft, q).sigma for q in np.linspace(0.05, 2.0, 12)]
    interior_fixed = max(fixed[1:-1])
    # the harmonic (sqrt(T) q = 1, real positive multiplier) and subharmonic (1/2, real negative) tongues
    br = a.column("branch")
    q = a.column("q")
    assert np.any((br == 1) & (np.abs(q - 1 / math.sqrt(10)) < 0.03))
    assert np.any((br == -1) & (np.abs(q - 0.5 / math.sqrt(10)) < 0.03))
    assert a.interior_max > interior_fixed + 0.01
    assert branch_of(min(a.samples, key=lambda s: abs(s.q - a.q_interior)).mu) != 0


def test_adaptive_maximum_equals_a_brute_force_fine_scan(soft, soft_scan):
    qs = np.arange(0.30, 0.36, 1e-3)  # around the harmonic tongue sqrt(T) q = 1
    v, fine = None, []
    for q in qs:
        s = sample_q(soft, q, v0=v)
        v = s.vector
        fine.append(s.sigma)
    i = int(np.argmax(fine))
    inside = [x for x in soft_scan.samples if qs[0] <= x.q <= qs[-1]]
    top = max(inside, key=lambda x: x.sigma)
    assert abs(top.sigma - fine[i]) < 5e-4, (top.sigma, top.q, fine[i], qs[i])  # the tongue is not missed
    assert abs(top.q - qs[i]) < 3e-3
    assert soft_scan.interior_max >= fine[i] - 5e-4


def test_tracking_the_maxima_across_gamma_agrees_with_a_full_scan(soft, soft_scan):
    near = base_state(SOFT.with_(gamma=1.25), 60)
    full = adaptive_scan(near, 0.05, 2.0, 12)
    smax, qm, _ = track_maxima(near, soft_scan)
    assert abs(smax - full.sigma_max) < 2e-4 and abs(qm - full.q_max) < 5e-3
    inner = adaptive_scan(near, 0.2, 2.0, 12)   # without the q -> 0 bound: the tongue is the maximum
    prev = adaptive_scan(soft, 0.2, 2.0, 12)
    smax, qm, _ = track_maxima(near, prev)
    assert abs(smax - inner.sigma_max) < 2e-4 and abs(qm - inner.q_max) < 5e-3


def test_level_crossing_search_with_tracking_matches_the_scan_at_the_result():
    # max over q >= 0.2 (the tongue) falls with Gamma: find where it crosses a level between 1.1 and 1.3
    lo, hi = 1.1, 1.3
    s_lo = scan_gamma(SOFT, lo, 60, qmin=0.2, qmax=1.0, nq=6).sigma_max
    s_hi = scan_gamma(SOFT, hi, 60, qmin=0.2, qmax=1.0, nq=6).sigma_max
    level = 0.5 * (s_lo + s_hi)
    gc, qm, evals = find_gamma_c(SOFT, 60, lo, hi, qmin=0.2, qmax=1.0, nq=6, level=level, xtol=1e-3)
    assert gc is not None and lo < gc < hi and len(evals) <= 10
    at = scan_gamma(SOFT, gc, 60, qmin=0.2, qmax=1.0, nq=6)
    assert abs(at.sigma_max - level) < 5e-4


def test_cli_writes_the_refined_samples_and_rejects_a_bad_q_tol(tmp_path):
    assert_one_line_error(run_cli("stability", "A", "--q-tol", "0"), "--q-tol", "(0, 1]")
    p = run_cli("stability", "A", "--R", "2", "--nz", "60", "--gamma", "1.2", "--qmin", "0.25", "--qmax", "0.4",
                "--nq", "3", "--out", tmp_path)
    assert p.returncode == 0, p.stderr
    assert "adaptive refinement" in p.stdout and "interior maximum" in p.stdout
    with h5py.File(tmp_path / "stability_A.h5") as f:
        q, br = f["refined/0/q"][()], f["refined/0/branch"][()]
        assert q.size > 3 and np.all(np.diff(q) > 0) and np.any(br == 1)  # the harmonic tongue at R = 2
        assert f["sigma_max"][0] == pytest.approx(f["refined/0/sigma"][()].max())
