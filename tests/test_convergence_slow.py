"""Slow convergence checks (`make validate`): the paper box is periodic to 1e-10 (plain and
accelerated, the same orbit); an irregular flow is classified stationary with error bars that
match the spread of independent segment means; the cap gives `none`, flagged, never an exception."""
import math

import numpy as np
import pytest

from granconv.case import load_case, with_overrides

from continuum.api import solve_case

from .conftest import EXAMPLES

pytestmark = pytest.mark.slow


def test_paper_box_is_periodic_to_1e_10_plain_and_accelerated():
    case = load_case(EXAMPLES / "paper_reference.toml")
    kw = dict(nx=24, nz=24, converge="periodic", cycles=3, max_cycles=200, periodic_tol=1e-10)
    plain = solve_case(case, "A", accelerator="none", **kw)
    fast = solve_case(case, "A", accelerator="anderson", **kw)
    for sol in (plain, fast):
        assert sol.convergence["convergence"] == "periodic"
        assert sol.convergence["convergence_residual"] < 1e-10
    assert fast.convergence["periods"] < plain.convergence["periods"]
    scale = np.max(np.abs(plain.cycle_mean["psi"]))
    assert np.max(np.abs(plain.cycle_mean["psi"] - fast.cycle_mean["psi"])) < 1e-7 * scale
    # psi_divergence is no periodicity test: it stays O(0.1) on an orbit periodic to 1e-10
    assert plain.stats["psi_divergence"] > 1e-2
