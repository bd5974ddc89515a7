"""Sweep files: expansion (products, zips, ranges), naming, validation, the shipped examples."""
from __future__ import annotations

import tomllib

import pytest

from granconv.case import NAME_RE, case_config, validate
from granconv.errors import InputError
from compare.sweep.file import load_sweep
from granconv.case_toml import case_toml

from tests.helpers.cli import ROOT, run_cli

SWEEPS = ROOT / "compare" / "examples"
BASE = ROOT / "dem_cases" / "examples" / "default.toml"


def sweep(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(f'base = "{BASE}"\n' + text)
    return p


def test_product_of_axes_and_zips(tmp_path):
    s = load_sweep(sweep(tmp_path, '[axes]\n"run.seed" = [1, 2, 3]\n"drive.gamma" = [2.0, 3.0]\n'
                                   '[[zip]]\n"box.width_mm" = [30.0, 60.0]\n"continuum.nx" = [32, 64]\n'))
    assert len(s.cases) == 3 * 2 * 2
    combos = {(c.case["run"]["seed"], c.case["drive"]["gamma"], c.case["box"]["width_mm"], c.case["continuum"]["nx"])
              for c in s.cases}
    assert len(combos) == 12
    assert all((w, nx) in {(30.0, 32), (60.0, 64)} for *_, w, nx in combos)  # zipped, not crossed
    assert s.varied_keys == ("run.seed", "drive.gamma", "box.width_mm", "continuum.nx")


def test_range_nested_keys_and_set(tmp_path):
    a = load_sweep(sweep(tmp_path, '[set]\n"run.cycles" = 30\n[axes]\n"drive.gamma" = {start = 1.0, stop = 2.0, num = 5}\n', "a.toml"))
    b = load_sweep(sweep(tmp_path, '[set.run]\ncycles = 30\n[axes.drive]\ngamma = [1.0, 1.25, 1.5, 1.75, 2.0]\n', "b.toml"))
    assert [c.case["drive"]["gamma"] for c in a.cases] == [1.0, 1.25, 1.5, 1.75, 2.0]
    assert all(c.case["run"]["cycles"] == 30 for c in a.cases)
    # the same configs under both spellings (names and descriptions differ only by the sweep name)
    blank = {"name": "", "description": ""}  # both name the sweep they come from
    assert [case_config(c.case) | blank for c in a.cases] == [case_config(c.case) | blank for c in b.cases]


def test_names_are_safe_readable_stable_and_follow_the_config(tmp_path):
    p = sweep(tmp_path, 'name = "g"\n[axes]\n"drive.gamma" = [1.5, 2.25]\n"run.seed" = [1, 2]\n')
    s1, s2 = load_sweep(p), load_sweep(p)
    names = [c.name for c in s1.cases]
    assert names == [c.name for c in s2.cases]
    assert len(set(names)) == 4
    assert names[0].startswith("g-gamma1.5-seed1-") and len(names[0].split("-")[-1]) == 8
    for n in names:
        assert NAME_RE.match(n) and "/" not in n and ".." not in n
    q = sweep(tmp_path, 'name = "g"\n[set]\n"run.cycles" = 99\n[axes]\n"drive.gamma" = [1.5, 2.25]\n"run.seed" = [1, 2]\n', "q.toml")
    other = [c.name for c in load_sweep(q).cases]
    assert all(a.rsplit("-", 1)[0] == b.rsplit("-", 1)[0] and a != b for a, b in zip(names, other))


def test_zip_labels_name_the_points(tmp_path):
    s = load_sweep(sweep(tmp_path, '[[zip]]\nlabel = ["sq", "tall"]\n"box.width_mm" = [30.0, 20.0]\n"fill.layers" = [30, 40]\n'))
    assert [c.name.split("-")[1] for c in s.cases] == ["sq", "tall"]
    # each case describes itself, not the base case it varies ("small square bed")
    tall = s.cases[1].case["description"]
    assert tall.startswith("tall case of sweep") and "box.width_mm = 20" in tall and "square" not in tall


def test_inline_base_table(tmp_path):
    p = tmp_path / "inline.toml"
    p.write_text('name = "inl"\n[base]\nname = "tiny"\n[base.fill]\nlayers = 5\n[base.box]\nwidth_mm = 10.0\n'
                 '[axes]\n"run.seed" = [4, 5]\n')
    s = load_sweep(p)
    assert [c.case["run"]["seed"] for c in s.cases] == [4, 5]
    assert all(c.case["box"]["width_mm"] == 10.0 and c.case["fill"]["layers"] == 5 for c in s.cases)


def test_case_toml_round_trips_every_example_case():
    for f in SWEEPS.glob("*.toml"):
        for c in load_sweep(f).cases:
            text = case_toml(case_config(c.case))
            assert case_config(validate(tomllib.loads(text))) == case_config(c.case)


def test_nothing_in_a_sweep_file_is_evaluated(tmp_path):
    flag = tmp_path / "evaluated"
    p = sweep(tmp_path, f'[axes]\n"drive.gamma" = ["__import__(\'os\').system(\'touch {flag}\')", "1+1"]\n')
    with pytest.raises(InputError, match="drive.gamma"):
        load_sweep(p)
    assert not flag.exists()


def test_aspect_ratio_example_spans_the_claims():
    s = load_sweep(SWEEPS / "aspect_ratio.toml")
    gammas = {c.case["drive"]["gamma"] for c in s.cases}
    assert len(gammas) == 1
    ar = {}
    for c in s.cases:
        ar.setdefault(round(c.case["derived"]["aspect_ratio_bed"], 2), set()).add(c.case["run"]["seed"])
    assert all(len(seeds) >= 3 for seeds in ar.values())
    tall = [a for a in ar if a >= 1]
    wide = [a for a in ar if a <= 1]
    assert min(tall) <= 1.05 and max(tall) >= 1.95                 # vertical 1 → 2
    assert max(wide) >= 0.95 and 1 / min(wide) >= 4.0              # horizontal 1 → 4+


def test_gamma_onset_example_spans_the_onset():
    s = load_sweep(SWEEPS / "gamma_onset.toml")
    by_gamma = {}
    for c in s.cases:
        by_gamma.setdefault(c.case["drive"]["gamma"], set()).add(c.case["run"]["seed"])
    assert min(by_gamma) <= 1.0 and max(by_gamma) >= 3.0 and len(by_gamma) >= 6
    assert all(len(v) >= 3 for v in by_gamma.values())
    assert len({c.case["box"]["width_mm"] for c in s.cases}) == 1


def test_default_example_is_small_and_complete():
    s = load_sweep(SWEEPS / "default.toml")
    assert 1 <= len(s.cases) <= 3
    assert s.stages[0] == "dem" and "compare" in s.stages and s.report
    assert sum(c.case["derived"]["n_grains"] * c.case["run"]["cycles"] for c in s.cases) < 3e5


def test_dry_run_lists_cases():
    p = run_cli("sweep", SWEEPS / "gamma_onset.toml", "--dry-run")
    assert p.returncode == 0 and "27 cases" in p.stdout, p.stderr


def test_solves_wait_for_the_fits_and_run_at_the_fitted_parameters(tmp_path):
    from compare.sweep.engine import _stage_spec, stage_depends

    s = load_sweep(sweep(tmp_path, 'stages = ["dem", "cg", "solve_A", "fit_A", "solve_B", "compare"]\n'))
    assert s.solve_at == "fit" and s.stages.index("fit_A") < s.stages.index("solve_A")
    assert stage_depends(s, "solve_A") == ("fit_A",)
    spec = _stage_spec(s, tmp_path, "c", "solve_A", False)
    assert spec["extra_args"] == ["--fit", "fit_A.json", "--grid", "auto"] and "fit_A.json" in spec["inputs"]
    spec_b = _stage_spec(s, tmp_path, "c", "solve_B", False)  # model B not fitted here: case values, own grid
    assert spec_b["extra_args"] == ["--grid", "auto"] and "inputs" not in spec_b
    c = load_sweep(sweep(tmp_path, 'solve_at = "case"\n', "c.toml"))
    assert stage_depends(c, "solve_A") == () and "extra_args" not in _stage_spec(c, tmp_path, "c", "solve_A", False)
    with pytest.raises(InputError, match="solve_at"):
        load_sweep(sweep(tmp_path, 'solve_at = "fitted"\n', "d.toml"))


def test_seeds_run_dem_and_cg_per_seed(tmp_path):
    from compare.sweep.engine import _stage_spec, stage_depends

    s = load_sweep(sweep(tmp_path, 'seeds = [4, 7]\nstages = ["dem", "cg", "fit_A", "solve_A", "compare"]\n'))
    assert s.task_stages() == ("dem_seed4", "dem_seed7", "cg_seed4", "cg_seed7", "seeds", "fit_A", "solve_A", "compare")
    assert all(c.case["run"]["seed"] == 4 for c in s.cases)
    assert stage_depends(s, "cg_seed7") == ("dem_seed7",) and stage_depends(s, "seeds") == ("cg_seed4", "cg_seed7")
    assert stage_depends(s, "fit_A") == ("seeds",) and "seeds" in stage_depends(s, "compare")
    dem = _stage_spec(s, tmp_path, "c", "dem_seed7", False)
    assert dem["argv"][:2] == ["dem", "seed_7/case.toml"] and dem["outputs"] == ["seed_7/particles.h5"]
    comb = _stage_spec(s, tmp_path, "c", "seeds", False)
    assert comb["argv"][:3] == ["seeds", "seed_4/fields.h5", "seed_7/fields.h5"] and comb["outputs"] == ["fields.h5"]
    for bad, why in (('seeds = [1, 1]\n', "distinct"), ('seeds = [1, 2]\n[axes]\n"run.seed" = [3, 4]\n', "run.seed"),
                     ('seeds = [1, 2]\nstages = ["dem"]\n', "cg stage")):
        with pytest.raises(InputError, match=why):
            load_sweep(sweep(tmp_path, bad, "bad.toml"))
