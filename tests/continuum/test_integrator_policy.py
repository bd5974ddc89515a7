"""The step-choice policy of `auto` is part of what the solve and fit stages hash: a new policy renames them."""
from compare.fit.stage import FitStage
from continuum import stage as solve_stage
from continuum.fv import integrators

from tests.helpers.synthetic_fields import continuum_grid, twin_case, write_case_toml, write_roll_bed


def _hashes(tmp_path, case, cpath, fields):
    def solve(**kw):
        return solve_stage.SolveStage(case, "A", tmp_path / "solve", **kw).input_hash()

    def fit(method):
        return FitStage("A", fields, cpath, tmp_path / "fit_A.json", method=method).input_hash()
    return {"solve auto": solve(), "solve auto-rk2": solve(integrator="auto-rk2"),
            "solve explicit": solve(integrator="explicit"), "fit both": fit("both"), "fit forward": fit("forward"),
            "fit equation": fit("equation")}


def test_a_new_auto_policy_renames_solves_and_forward_fits(tmp_path, monkeypatch):
    case = twin_case()
    assert case["continuum"]["integrator"] == "auto"  # the forward fit steps with the case's integrator
    cpath, fields = tmp_path / "case.toml", tmp_path / "fields.h5"
    write_case_toml(cpath, case)
    write_roll_bed(fields, case, continuum_grid(case, 10, 10))
    monkeypatch.setitem(integrators.POLICY_VERSIONS, "auto", integrators.FIRST_POLICY)
    monkeypatch.setitem(integrators.POLICY_VERSIONS, "auto-rk2", integrators.FIRST_POLICY)
    first = _hashes(tmp_path, case, cpath, fields)
    # the first policy adds nothing to the hashed settings: outputs hashed before versions keep their names
    assert "integrator_policy" not in solve_stage.SolveStage(case, "A", tmp_path / "solve").declare().settings
    assert integrators.policy_settings("auto") == {} and integrators.policy_settings("explicit") == {}
    monkeypatch.setitem(integrators.POLICY_VERSIONS, "auto", integrators.FIRST_POLICY + 1)
    bumped = _hashes(tmp_path, case, cpath, fields)
    renamed = {k for k in first if first[k] != bumped[k]}
    assert renamed == {"solve auto", "fit both", "fit forward"}, renamed
    monkeypatch.setitem(integrators.POLICY_VERSIONS, "auto", integrators.FIRST_POLICY)
    assert _hashes(tmp_path, case, cpath, fields) == first  # back at the first policy: the first names
