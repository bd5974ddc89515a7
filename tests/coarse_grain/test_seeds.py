"""`granconv seeds`: the fields of several DEM seeds of one case combined, with seed-to-seed error bars."""
import json

import h5py
import numpy as np

from granconv.case import case_config, validate
from granconv.fields import read_fields, stream_function, velocity, write_var

from tests.helpers.cli import assert_one_line_error, run_cli
from tests.helpers.synthetic_fields import continuum_grid as _grid
from tests.helpers.synthetic_fields import small_case, write_case_toml
from tests.helpers.synthetic_fields import write_roll_bed as _write


def _seed_fields(tmp_path, case, seeds, err=1e-3):
    cfg = case_config(case)
    paths = []
    for k in seeds:
        p = tmp_path / f"fields_{k}.h5"
        grid = _grid(case, 12, 16)
        _write(p, validate({**cfg, "run": {**cfg["run"], "seed": k}}), grid, err=err, seed=k)
        with h5py.File(p, "r+") as f:  # as granconv cg writes them: ψ (no error bar) beside ρ, j
            write_var(f, "cycle_mean", "psi", stream_function(f["cycle_mean/jx"][()], f["cycle_mean/jz"][()], grid)[0])
        paths.append(p)
    return paths


def test_seeds_are_combined_with_seed_to_seed_errors(tmp_path):
    case = small_case()
    write_case_toml(tmp_path / "case.toml", case)
    paths = _seed_fields(tmp_path, case, (1, 2, 3))
    out = tmp_path / "fields.h5"
    r = run_cli("seeds", *paths, "--case", tmp_path / "case.toml", "--out", out)
    assert r.returncode == 0, r.stderr
    fs, src = read_fields(out), [read_fields(p) for p in paths]
    cm = fs.groups["cycle_mean"]
    for q in ("rho", "jx", "jz"):
        a = np.stack([s.get("cycle_mean", q) for s in src])
        seed_se, pooled = a.std(axis=0, ddof=1) / np.sqrt(3), np.full(a.shape[1:], 1e-3 / np.sqrt(3))
        np.testing.assert_allclose(cm[q], a.mean(axis=0), rtol=1e-13)
        np.testing.assert_allclose(cm[f"{q}_stderr_seeds"], seed_se, rtol=1e-12)
        np.testing.assert_allclose(cm[f"{q}_stderr_cycles"], pooled, rtol=1e-12)
        np.testing.assert_allclose(cm[f"{q}_stderr"], np.fmax(seed_se, pooled), rtol=1e-12)
    np.testing.assert_allclose(cm["psi"], stream_function(cm["jx"], cm["jz"], fs.grid)[0], rtol=1e-12)  # recomputed
    assert not np.allclose(cm["psi"], src[0].get("cycle_mean", "psi"))
    if "vx" in cm:
        np.testing.assert_allclose(cm["vx"], velocity(cm["rho"], cm["jx"], float(case["cg"]["density_floor"])))
    assert json.loads(fs.attrs["seeds"]) == [1, 2, 3] and fs.attrs["n_seeds"] == 3
    assert json.loads(fs.attrs["case_json"]) == case_config(case)  # the combined fields belong to the case
    assert "phase" in fs.groups and fs.groups["phase"]["rho"].shape[0] > 1
    again = run_cli("seeds", *paths, "--case", tmp_path / "case.toml", "--out", out)
    assert again.returncode == 0 and "up to date" in again.stderr


def test_seeds_refuse_other_cases_and_repeated_seeds(tmp_path):
    case = small_case()
    write_case_toml(tmp_path / "case.toml", case)
    paths = _seed_fields(tmp_path, case, (1, 2))
    other = tmp_path / "other.h5"
    _write(other, small_case(drive={"gamma": 2.0}), _grid(case, 12, 16), err=1e-3, seed=4)
    out = tmp_path / "fields.h5"
    assert_one_line_error(run_cli("seeds", paths[0], other, "--case", tmp_path / "case.toml", "--out", out),
                          "differs in [drive]", "run.seed")
    assert_one_line_error(run_cli("seeds", paths[0], paths[0], "--case", tmp_path / "case.toml", "--out", out),
                          "distinct seeds")
    assert not out.exists()
