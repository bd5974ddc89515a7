"""Slow model-B checks (`make validate`): finer manufactured-solution grids, stiff τ, the aspect-ratio sweep (cheap)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from granconv.case import load_case

from continuum.api import apply_overrides
from continuum.models import get_model
from continuum.verification import mms_b as mms

from tests.helpers.cli import EXAMPLES, ROOT, run_cli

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


def test_aspect_sweep_cheap(tmp_path):
    """The aspect-ratio study's cheap sweep (studies/aspect_ratio/quick.toml) run by `granconv sweep`, then
    its figure script, both as a user runs them: solves, measures with the one roll finder, draws, and a
    second sweep finds every solution up to date."""
    sweep, out, fig = ROOT / "studies" / "aspect_ratio" / "quick.toml", tmp_path / "aspect", tmp_path / "fig"
    proc = run_cli("sweep", sweep, "--out", out, "--workers", "2", timeout=1800)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    figures = subprocess.run([sys.executable, "-m", "studies.aspect_ratio.figures", "--runs", str(out),
                              "--out", str(fig)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert figures.returncode == 0, figures.stderr
    res = json.loads((fig / "aspect_results.json").read_text())["runs"]
    assert len(res) == 10 and {r["model"] for r in res} == {"A", "B"}
    assert {r["study"] for r in res} == {"vertical", "horizontal", "grid", "cycles"}
    for r in res:
        m = r["metrics"]
        assert m["circulation"] > 0 and m["n_rolls"] >= 2, (r["name"], m["n_rolls"])
        assert r["mass_drift_max"] < 1e-12
        # rolls come in mirror pairs of opposite sense in these left-right symmetric boxes
        assert m["n_ccw"] >= 1 and m["n_cw"] >= 1, r["name"]
    assert (fig / "aspect_vertical.png").stat().st_size > 10000
    assert "### Vertical aspect ratio" in figures.stdout
    again = run_cli("sweep", sweep, "--out", out, "--workers", "1", timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    state = json.loads((out / "sweep_state.json").read_text())
    statuses = [st["status"] for case in state["cases"].values() for st in case.values()]
    assert statuses and set(statuses) == {"up-to-date"}, statuses
