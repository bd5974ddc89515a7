"""Slow model-B checks (`make validate`): finer manufactured-solution grids, stiff τ, the aspect study (cheap)."""
import json

import numpy as np
import pytest

from granconv.case import load_case

from continuum.api import apply_overrides
from continuum.models import get_model
from continuum.verification import mms_b as mms

from .conftest import EXAMPLES

pytestmark = pytest.mark.slow


def _model(tau):
    case = load_case(EXAMPLES / "paper_reference.toml")
    c = apply_overrides(case, {"model_b.tau": tau, "model_b.rho_c": 1.0, "model_b.c0_sq": 1.0,
                               "model_b.mu": 0.05, "model_b.beta": 0.5, "drive.gamma": 1.2})
    return get_model("B", c)


@pytest.mark.parametrize("integrator", ["explicit", "imex"])
def test_mms_fine_grids(integrator):
    errs = [mms.run(_model(0.5), n, integrator, t_end=0.5)[0] for n in (32, 64, 128)]
    orders = mms.orders(errs)
    assert orders.min() >= 1.9, (errs, orders)


def test_mms_stiff_relaxation():
    """τ = 0.05 (h/τ ≈ 0.1–0.02): explicit keeps order 2; the Strang-split IMEX loses some order
    (splitting error of the wall-incompatible relaxation target against the no-slip viscous step,
    see docs/model_b.md) — recorded, bounded below at 1.5."""
    m = _model(0.05)
    e_ex = [mms.run(m, n, "explicit", t_end=0.5)[0] for n in (16, 32, 64)]
    e_im = [mms.run(m, n, "imex", t_end=0.5)[0] for n in (16, 32, 64)]
    assert mms.orders(e_ex).min() >= 1.9, e_ex
    assert mms.orders(e_im).min() >= 1.5, e_im
    assert np.all(np.array(e_im[-1]) < 2 * np.array(e_ex[-1]))


def test_aspect_study_cheap(tmp_path):
    """The aspect-ratio study end to end on coarse grids and few cycles: runs, measures, draws."""
    from studies.aspect_ratio.aspect_study import main
    out = tmp_path / "aspect"
    assert main(["--quick", "--out", str(out), "--figures", str(tmp_path / "fig")]) == 0
    res = json.loads((out / "results.json").read_text())
    runs = [r for r in res["runs"] if "metrics" in r]
    assert len(runs) == len(res["runs"])
    for r in runs:
        m = r["metrics"]
        assert m["circulation"] > 0 and m["n_rolls"] >= 2
        assert r["mass_drift_max"] < 1e-12
        # rolls come in mirror pairs of opposite sense in these left-right symmetric boxes
        assert m["n_ccw"] >= 1 and m["n_cw"] >= 1
    assert (tmp_path / "fig" / "aspect_vertical.png").stat().st_size > 10000
    # a second call reuses the stored solutions (skip if up to date)
    assert main(["--quick", "--out", str(out)]) == 0
