"""What a stage may read and touch, and when (issue 14, items 2, 3, 6, 7): each probe is one line
on stderr, exit 2, and leaves every file as it was."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import pytest

from granconv.errors import InputError

from tests.helpers.cli import assert_one_line_error, run_cli
from tests.helpers.synthetic_fields import roll_run_dir, small_case
from tests.helpers.toy_stage import Toy, dem_artifact


def tree(d: Path) -> dict:
    """Every file below `d` (relative path → bytes) and every directory (→ None)."""
    return {str(p.relative_to(d)): (p.read_bytes() if p.is_file() else None) for p in sorted(d.rglob("*"))}


@pytest.fixture
def run_dir(tmp_path):
    """A compared run directory: case.toml, fields.h5, solution_A/B.h5 recording their model, compare.json."""
    from compare.comparison.stage import compare_run

    d = roll_run_dir(tmp_path / "run", small_case(), model_attr=True)
    compare_run(d, quiet=True)  # in this process: the tests are about what the CLI refuses afterwards
    return d


# ---- item 2: every reader checks the producing stage and model ---------------------------
@pytest.mark.parametrize("swap", ["A<->B", "fields over A"])
def test_compare_refuses_artifacts_that_are_not_what_their_name_says(run_dir, swap):
    d = run_dir
    if swap == "A<->B":
        (d / "solution_A.h5").rename(d / "tmp.h5")
        (d / "solution_B.h5").rename(d / "solution_A.h5")
        (d / "tmp.h5").rename(d / "solution_B.h5")
        want = ("solution A", "made for model B, not model A")
    else:
        shutil.copyfile(d / "fields.h5", d / "solution_A.h5")
        want = ("solution A", "made by the cg stage, not by solve")
    before = tree(d)
    assert_one_line_error(run_cli("compare", d, "--force"), *want)
    assert tree(d) == before


def test_report_refuses_a_solution_of_another_model(run_dir, tmp_path):
    d = run_dir
    with h5py.File(d / "solution_B.h5", "r+") as f:
        f.attrs["model"] = "A"
    assert_one_line_error(run_cli("report", d, "--out", tmp_path / "rep"), "solution B", "model A, not model B")
    assert not (tmp_path / "rep").exists()


def test_fit_refuses_a_fit_file_as_fields(run_dir, tmp_path):
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"stage": "fit", "model": "A", "input_hash": "x" * 64}))
    assert_one_line_error(run_cli("fit", "A", fit, "--case", run_dir / "case.toml", "--out", tmp_path / "f.json"),
                          "fields", "made by the fit stage")
    assert not (tmp_path / "f.json").exists()


# ---- item 6: set aside only what is recognisably the same kind of artifact ------------------
@pytest.fixture
def upstream(tmp_path):
    return dem_artifact(tmp_path / "up" / "particles.h5")


@pytest.mark.parametrize("what", ["directory", "unrelated file", "other stage", "file as parent"])
def test_out_that_is_not_this_stages_output_is_refused_untouched(tmp_path, upstream, what):
    out = tmp_path / "out"
    out.mkdir()
    if what == "directory":
        (out / "toy.h5").mkdir()
        (out / "toy.h5" / "keep.txt").write_text("mine")
        msg = "is a directory"
    elif what == "unrelated file":
        (out / "toy.h5").write_text("a case file, say")
        msg = "not a granconv toy artifact"
    elif what == "other stage":
        shutil.copyfile(upstream, out / "toy.h5")
        msg = "made by the dem stage, not toy"
    else:
        shutil.rmtree(out)
        out.write_text("a file where the directory should be")
        msg = "is a file, not a directory"
    before = tree(tmp_path)
    st = Toy(upstream, out)
    with pytest.raises(InputError, match=msg):
        st.run()
    assert st.computed == 0, "refused before any work"
    assert tree(tmp_path) == before


def test_cli_out_at_a_directory_or_a_file_is_one_line(run_dir, tmp_path):
    somedir = tmp_path / "somedir"
    somedir.mkdir()
    (somedir / "x").write_text("x")
    before = tree(tmp_path)
    assert_one_line_error(run_cli("fit", "A", run_dir / "fields.h5", "--case", run_dir / "case.toml", "--out", somedir,
                                  "--method", "equation"), "is a directory")
    assert_one_line_error(run_cli("fit", "A", run_dir / "fields.h5", "--case", run_dir / "case.toml", "--out",
                                  run_dir / "case.toml", "--method", "equation"), "not a granconv fit artifact")
    afile = tmp_path / "afile"
    afile.write_text("not a directory")
    before = tree(tmp_path)
    assert_one_line_error(run_cli("report", run_dir, "--out", afile), "is a file, not a directory")
    assert tree(tmp_path) == before


# ---- item 3: nothing touched before the new result is known good ----------------------------
class Scratchy(Toy):
    """A toy stage that works in a scratch directory of its own input hash, like the DEM."""

    scratch = "work"

    def scratch_hash(self, d):
        p = d / "hash"
        return p.read_text() if p.is_file() else None

    def _compute(self):
        w = self.work_dir()
        w.mkdir(parents=True, exist_ok=True)
        (w / "hash").write_text(self.input_hash())
        (w / "state").write_text(f"scale {self.scale}")
        return super()._compute()


def test_scratch_of_other_inputs_replaced_only_after_the_commit(tmp_path, upstream):
    out = tmp_path / "out"
    Scratchy(upstream, out).run()
    assert (out / "work" / "state").read_text() == "scale 1.0"
    before = tree(out)
    with pytest.raises(RuntimeError, match="write failed"):
        Scratchy(upstream, out, scale=2.0, fail="write").run()
    assert {k: v for k, v in tree(out).items() if not k.startswith(".")} == before, "old scratch and outputs untouched"
    Scratchy(upstream, out, scale=2.0).run()
    assert (out / "work" / "state").read_text() == "scale 2.0" and not list(out.glob(".work.*"))


TINY_DEM = """
name = "tiny"
[drive]
gamma = 3.0
frequency_hz = 25.0
[box]
width_mm = 20.0
height_mm = 30.0
gap_mm = 1.2
[grains]
diameter_mm = 1.0
[fill]
{fill}
[run]
settle_time_s = 0.05
cycles = 2
transient_cycles = 1
phases_per_cycle = 4
"""


@pytest.mark.skipif(shutil.which("liggghts") is None, reason="needs LIGGGHTS")
def test_dem_late_bad_input_leaves_the_completed_run_untouched_and_log_appended(tmp_path):
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    good.write_text(TINY_DEM.format(fill="n_grains = 100"))
    # 624 grains at a packing no random insertion reaches: LIGGGHTS finds out, late (issue 14's probe)
    bad.write_text(TINY_DEM.format(fill="layers = 27\npacking_fraction = 0.91"))
    out = tmp_path / "run"
    (out / "logs").mkdir(parents=True)
    (out / "logs" / "dem.log").write_text("earlier attempt, killed\n")
    p = run_cli("dem", good, "--out", out, "--quiet")
    assert p.returncode == 0, p.stderr
    log = (out / "logs" / "dem.log").read_text()
    assert log.startswith("earlier attempt, killed\n") and "grains" in log, "dem.log appended, not erased"
    before = {k: v for k, v in tree(out).items() if k.split("/")[0] in ("case.toml", "particles.h5", "dem", "logs")}
    p = run_cli("dem", bad, "--out", out, "--quiet")
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("granconv: error:")]
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert len(errors) == 1 and "fill" in errors[0] and "could be inserted" in errors[0], p.stderr
    assert not list(out.glob("*.superseded-*")), "nothing set aside"
    after = {k: v for k, v in tree(out).items() if k.split("/")[0] in ("case.toml", "particles.h5", "dem", "logs")}
    assert after == before, "case.toml, particles.h5, dem/ and logs/ exactly as they were"


# ---- item 7: another sweep's state is set aside, not replaced --------------------------------
def test_another_sweeps_state_file_is_set_aside(tmp_path):
    from compare.sweep.engine import _set_aside_other_sweep

    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.toml").write_text('name = "first"\n')
    (out / "sweep_state.json").write_text('{"sweep": "first"}')
    _set_aside_other_sweep(out, 'name = "first"\n')  # the same sweep resuming: nothing moves
    assert json.loads((out / "sweep_state.json").read_text()) == {"sweep": "first"}
    _set_aside_other_sweep(out, 'name = "second"\n')
    kept = list(out.glob("sweep_state.superseded-*.json"))
    assert len(kept) == 1 and json.loads(kept[0].read_text()) == {"sweep": "first"}
    assert list(out.glob("sweep.superseded-*.toml")) and (out / "sweep.toml").read_text() == 'name = "second"\n'
    assert not (out / "sweep_state.json").exists()
