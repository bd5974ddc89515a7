"""granconv cg against LIGGGHTS's own fix ave/euler cell averages on one real (tiny) run."""
import h5py
import numpy as np
import pytest

from coarse_grain.crosscheck import crosscheck, footprint_average, overlap_weights
from granconv.fields import Grid

from tests.helpers.cli import assert_one_line_error, run_cli
from tests.helpers.dem import tiny_case


def test_overlap_weights_cover_the_interval_once():
    centres = np.arange(10) + 0.5
    w = overlap_weights(centres, 1.0, 2.25, 6.5)
    assert np.isclose(w.sum(), 4.25)
    assert w[2] == 0.75 and w[6] == 0.5 and w[0] == 0 and w[9] == 0


def test_footprint_average_of_a_linear_field_is_its_value_at_the_footprint_centre():
    g = Grid(10.0, 8.0, 20, 16)
    field = 2.0 * g.x[None, :] - 3.0 * g.z[:, None]
    got = footprint_average(field, g, (2.0, 5.0, 1.0, 4.0))
    assert np.isclose(got, 2.0 * 3.5 - 3.0 * 2.5)


def test_euler_cells_of_a_real_run_agree_with_the_coarse_graining(tmp_path):
    case = tiny_case(tmp_path, cycles=5, name="tiny_euler")
    case.write_text(case.read_text() + "euler_check = true\n")
    run = tmp_path / "run"
    proc = run_cli("dem", case, "--out", run, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert not (run / "dem" / "euler").exists()          # VTK files removed after ingest
    with h5py.File(run / "particles.h5") as f:
        g = f["observables/liggghts_euler"]
        assert g["vz"].shape[0] == f["particles/all/position/value"].shape[0]
        assert np.all(np.isfinite(g["phi"][()])) and g["phi"][()].max() < 0.9
    proc = run_cli("cg", run / "particles.h5", "--out", run / "fields.h5", "--nx", "16", "--nz", "20")
    assert proc.returncode == 0, proc.stderr
    res = crosscheck(run / "particles.h5", run / "fields.h5")
    assert res["cells"] >= 4
    # the bed's oscillation (|vz| ~ 2 g/omega) is the same field on both routes
    assert res["phase/vz"]["rms_difference_over_signal"] < 0.15
    assert res["phase/vz"]["fraction_within_2sigma"] > 0.9
    assert res["phase/rho"]["rms_difference_over_signal"] < 0.2


def test_euler_check_is_refused_in_the_lab_frame(tmp_path):
    case = tiny_case(tmp_path, frame="lab", name="tiny_lab_euler")
    case.write_text(case.read_text() + "euler_check = true\n")
    proc = run_cli("dem", case, "--out", tmp_path / "o")
    assert_one_line_error(proc, "run.euler_check", "box")
    assert not (tmp_path / "o").exists()


def test_a_cell_ending_within_a_radius_of_a_wall_stands_for_the_strip_up_to_it():
    from coarse_grain.crosscheck import effective_footprint

    assert effective_footprint(0.6, 9.6, 55.0, 1.3) == (0.0, 9.6)      # snapped to the left wall
    assert effective_footprint(46.0, 54.5, 55.0, 1.3) == (46.0, 55.0)  # ... and to the right wall
    assert effective_footprint(-8.4, 0.6, 55.0, 1.3) is None           # holds no grain centre
    assert effective_footprint(10.0, 19.0, 55.0, 1.3) == (10.0, 19.0)
