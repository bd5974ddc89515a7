"""Campaign summaries: seeds grouped with error bars, the onset fit, verdicts, the page — on synthetic sweeps."""
import json
import math

import numpy as np
import pytest

from compare.campaign.aggregate import mean_and_error
from compare.campaign.cli import run_campaign
from compare.campaign.onset import fit_onset, fit_onset_measured

CASE = """name = "{name}"
[drive]
gamma = {gamma}
[box]
width_mm = {width}
height_mm = {lid}
[fill]
layers = {layers}
[run]
seed = {seed}
"""


def roll(x, z, sense, strength, width, bed):
    return {"x": x, "z": z, "sense": sense, "strength": strength, "height_over_bed": z / bed,
            "wall_distance_over_width": min(x, width - x) / width, "in_bed": True}


def rolls(width, bed, height_frac, strength, walls="down"):
    """A symmetric pair at the given height; ψ max |ψ| = strength."""
    pair = [roll(0.25 * width, height_frac * bed, "cw", strength, width, bed),
            roll(0.75 * width, height_frac * bed, "ccw", strength, width, bed)] if strength > 0 else []
    flow = {k: {"direction": walls} for k in ("left_wall", "right_wall")} | {"middle": {"direction": "up"}}
    return {"rolls": pair, "psi_max_abs": strength, "psi_err_median": 0.01, "flow": flow}


def write_case(root, name, gamma, width, layers, seed, dem, a, b):
    d = root / name
    d.mkdir(parents=True)
    (d / "case.toml").write_text(CASE.format(name=name, gamma=gamma, width=width, lid=1.5 * layers,
                                             layers=layers, seed=seed))
    (d / "compare.json").write_text(json.dumps({"rolls": {"dem": dem, "A": a, "B": b}, "fits": {}}))


def test_mean_and_error_is_the_seed_standard_error():
    m = mean_and_error([1.0, 2.0, 3.0, None])
    assert m["n"] == 3 and m["mean"] == 2.0 and math.isclose(m["err"], 1 / math.sqrt(3))
    assert mean_and_error([None])["mean"] is None


def test_onset_fit_recovers_a_threshold_and_refuses_a_smooth_law():
    rng = np.random.default_rng(3)
    g = np.arange(1.0, 3.01, 0.25)
    sharp = {x: list(0.05 + 2 * np.clip(x - 1.6, 0, None) ** 0.5 + 0.05 * rng.standard_normal(3)) for x in g}
    r = fit_onset(sharp, n_boot=60)
    assert r["sharp_onset"] and abs(r["gamma_c"] - 1.6) < 3 * r["gamma_c_err"] + 0.05
    assert abs(r["beta"] - 0.5) < 3 * r["beta_err"] + 0.05
    smooth = {x: list(0.05 + 0.3 * x + 0.05 * rng.standard_normal(3)) for x in g}
    assert not fit_onset(smooth, n_boot=50)["sharp_onset"]


def test_onset_of_a_model_solved_once_per_bed_uses_its_error_bars():
    rng = np.random.default_rng(5)
    g = np.arange(1.0, 3.01, 0.25)
    err = 0.03
    sharp = {x: (0.05 + 2 * max(x - 1.9, 0.0) ** 0.5 + err * rng.standard_normal(), err) for x in g}
    r = fit_onset_measured(sharp, n_boot=60)
    assert r["sharp_onset"] and abs(r["gamma_c"] - 1.9) < 3 * r["gamma_c_err"] + 0.05 and r["gamma_c_err"] > 0
    smooth = {x: (0.05 + 0.3 * x + err * rng.standard_normal(), err) for x in g}
    assert not fit_onset_measured(smooth, n_boot=50)["sharp_onset"]
    few = fit_onset_measured({x: sharp[x] for x in g[-4:]})
    assert few["status"] == "too few Γ values" and few["gammas"] == [float(x) for x in g[-4:]]


def test_campaign_groups_seeds_and_answers_the_claims(tmp_path):
    sweep = tmp_path / "sweep"
    rng = np.random.default_rng(0)
    for ar, width in ((0.5, 40.0), (1.0, 20.0), (2.0, 14.0)):
        layers = ar * width
        for seed in (1, 2, 3):
            jit = 0.02 * rng.standard_normal()
            # DEM: rolls stay at mid-height; model B: rolls rise with the aspect ratio; A: no rolls
            write_case(sweep, f"ar{ar}_s{seed}", 3.0, width, layers, seed,
                       rolls(width, layers, 0.5 + jit, 1.0), rolls(width, layers, 0.5, 0.0, walls="none"),
                       rolls(width, layers, 0.3 + 0.3 * (ar - 0.5) + jit, 0.8, walls="up"))
    (sweep / "unfinished").mkdir()
    (sweep / "unfinished" / "case.toml").write_text(CASE.format(name="u", gamma=3.0, width=20.0, lid=30.0,
                                                                layers=20, seed=9))
    s = run_campaign([sweep], tmp_path / "out", n_boot=20)
    assert s["n_records"] == 9 and len(s["groups"]) == 3
    assert all(len(g["seeds"]) == 3 for g in s["groups"])
    v = {row["claim"].split(" (")[0]: row for row in s["verdicts"]}
    surface = v["rolls move to the surface when the bed is twice as tall"]
    assert surface["B"]["reading"] == "moves up"
    assert surface["dem"]["reading"].startswith("not resolved")
    assert surface["A"]["reading"] == "no rolls to measure"
    sense = v["grains sink along both side walls"]
    assert sense["dem"]["reading"] == "down at the walls" and sense["B"]["reading"] == "up at the walls"
    out = tmp_path / "out"
    assert (out / "aspect.png").stat().st_size > 10_000
    page = (out / "campaign.html").read_text()
    assert "moves up" in page and "$" not in page
    assert (out / "cases.csv").read_text().count("\n") == 10


def test_seeded_cases_give_seed_to_seed_dem_error_bars_and_one_model_record(tmp_path):
    """Seeded layout (sweep `seeds = [...]`): the DEM rolls of every seed_K/fields.h5, the models from
    the case's compare.json; DEM error bars seed-to-seed, a model's its roll finder's own."""
    from compare.campaign.collect import collect
    from compare.campaign.aggregate import aggregate
    from tests.helpers.synthetic_fields import continuum_grid, small_case, write_case_toml, write_roll_bed

    case_dir = tmp_path / "sweep" / "square"
    for seed, amp in ((1, 0.04), (2, 0.05), (3, 0.06)):
        case = small_case(run={"seed": seed})
        d = case_dir / f"seed_{seed}"
        d.mkdir(parents=True)
        write_case_toml(d / "case.toml", case)
        write_roll_bed(d / "fields.h5", case, continuum_grid(case), amp=amp, seed=seed)
    write_case_toml(case_dir / "case.toml", small_case())
    records = collect([tmp_path / "sweep"])
    assert sorted(r["seed"] for r in records) == [1, 2, 3]          # no compare yet: DEM only
    [g] = aggregate(records)
    circ = g["dem"]["circulation"]
    assert circ["n"] == 3 and circ["error_kind"] == "seed-to-seed"
    assert math.isclose(circ["mean"], 0.05, rel_tol=0.1) and circ["err"] > 0.003
    width, bed = 30.0, 25.0
    (case_dir / "compare.json").write_text(json.dumps({"rolls": {
        "dem": rolls(width, bed, 0.5, 0.05), "A": rolls(width, bed, 0.7, 0.02) | {"psi_err_median": 0.004}}, "fits": {}}))
    records = collect([tmp_path / "sweep"])
    assert len(records) == 4 and [r["seed"] for r in records].count(None) == 1
    [g] = aggregate(records)
    assert g["dem"]["circulation"]["n"] == 3 and g["seeds"] == [1, 2, 3]
    a = g["A"]["circulation"]
    assert a["n"] == 1 and a["error_kind"] == "roll finder" and math.isclose(a["err"], 0.004)
    assert g["B"]["circulation"]["n"] == 0 and g["dem_combined"]["circulation"]["mean"] == 0.05


def _fit_json(T, T_err, fve, converged=False):
    return json.dumps({"best_method": "constitutive", "converged": converged, "message": "pressure relation explains ...",
                       "best": {"T": {"value": T, "stderr": T_err}, "R": {"value": 1.0, "stderr": 0.1}},
                       "methods": {"constitutive": {"extra": {"relations": {"pressure": {"fve": fve},
                                                                            "deviatoric": {"fve": 0.05}}}}}})


def test_unusable_fits_make_the_models_not_judged_and_test_their_constants(tmp_path):
    """Cases with fits but no solutions: the verdicts say why each model is not judged, and the
    constants row measures how far the fitted T moves between cases against its error bars."""
    from compare.campaign.collect import collect
    from compare.campaign.aggregate import aggregate
    from compare.campaign.verdicts import verdict_table
    from tests.helpers.synthetic_fields import continuum_grid, small_case, write_case_toml, write_roll_bed

    for width, T, fve in ((30.0, 0.30, 0.25), (20.0, 0.60, 0.38)):
        case_dir = tmp_path / "sweep" / f"w{int(width)}"
        for seed in (1, 2):
            case = small_case(run={"seed": seed}, box={"width_mm": width})
            (case_dir / f"seed_{seed}").mkdir(parents=True)
            write_case_toml(case_dir / f"seed_{seed}" / "case.toml", case)
            write_roll_bed(case_dir / f"seed_{seed}" / "fields.h5", case, continuum_grid(case), amp=0.04 + 0.01 * seed)
        write_case_toml(case_dir / "case.toml", small_case(box={"width_mm": width}))
        (case_dir / "fit_A.json").write_text(_fit_json(T, 0.01, fve))
    groups = aggregate(collect([tmp_path / "sweep"]))
    assert len(groups) == 2 and all(g["fits"]["A"]["params"]["T"]["value"] for g in groups)
    rows = {r["claim"].split(" (")[0]: r for r in verdict_table(groups, [], None)}
    sense = rows["grains sink along both side walls"]
    assert sense["A"]["reading"].startswith("not judged: no usable fit in 2 of 2 cases (pressure law explains 25%–38%")
    assert sense["B"]["reading"] == "not solved in this campaign"
    const = next(r for k, r in rows.items() if k.startswith("one set of constants"))
    assert math.isclose(const["A"]["value"], 2.0) and const["A"]["z"] > 20
    assert "varies beyond its error bars" in const["A"]["reading"]


def test_a_coarse_grid_check_adds_the_two_grid_error_to_a_models_error_bars(tmp_path):
    """`<case>/grid_check_C/compare.json` (the bed on the grid coarsened by 2): model C's metrics carry
    |f_h − f_2h| in quadrature with the roll finder's error; the check directory is not a case of its own."""
    from compare.campaign.collect import collect
    from compare.campaign.aggregate import aggregate

    width, bed = 30.0, 20.0
    root = tmp_path / "sweep"
    write_case(root, "square", 3.0, width, 10, 1, rolls(width, bed, 0.6, 0.2), None, None)
    d = root / "square"
    fine = {"dem": rolls(width, bed, 0.6, 0.2), "C": rolls(width, bed, 0.8, 0.9) | {"psi_err_median": 1e-6}}
    (d / "compare.json").write_text(json.dumps({"rolls": fine, "fits": {}}))
    [g0] = aggregate(collect([root]))
    assert g0["C"]["circulation"]["error_kind"] == "roll finder" and math.isclose(g0["C"]["circulation"]["err"], 1e-6)
    check = d / "grid_check_C"
    check.mkdir()
    (check / "case.toml").write_text((d / "case.toml").read_text())
    coarse = {"dem": rolls(width, bed, 0.6, 0.2), "C": rolls(width, bed, 0.7, 0.6) | {"psi_err_median": 1e-6}}
    (check / "compare.json").write_text(json.dumps({"rolls": coarse, "fits": {}}))
    records = collect([root])
    assert len(records) == 1                                   # the check is read with its case
    [g] = aggregate(records)
    circ, height = g["C"]["circulation"], g["C"]["strongest_height_over_bed"]
    assert circ["error_kind"] == "roll finder + two-grid"
    assert math.isclose(circ["mean"], 0.9) and math.isclose(circ["err"], math.hypot(1e-6, 0.3))
    assert math.isclose(height["err"], 0.1, rel_tol=1e-9)      # 0.8 − 0.7 of the bed
    assert g["dem"]["circulation"]["error_kind"] != "roll finder + two-grid"


def test_a_new_grid_check_makes_the_campaign_out_of_date(tmp_path):
    """The campaign stage hashes the grid checks it reads: adding one is not skipped as up to date."""
    from compare.campaign.stage import campaign_upstream
    from compare.campaign.collect import collect

    width, bed = 30.0, 20.0
    root = tmp_path / "sweep"
    write_case(root, "square", 3.0, width, 10, 1, rolls(width, bed, 0.6, 0.2), rolls(width, bed, 0.7, 0.3), None)
    before = campaign_upstream(collect([root]))
    check = root / "square" / "grid_check_C"
    check.mkdir()
    (check / "compare.json").write_text(json.dumps({"rolls": {}, "fits": {}}))
    after = campaign_upstream(collect([root]))
    assert check / "compare.json" in after.values() and check / "compare.json" not in before.values()


def test_a_rising_curve_without_plateau_is_not_called_an_onset():
    """Model C's circulations on the campaign's square beds (2026-12-21; periodic-residual error bars):
    they rise at every Γ solved; the threshold law beats the smooth one by AIC with Γc just above the
    lowest Γ (the free plateau S0 matches that one point), which is not an onset."""
    from compare.campaign.verdicts import _onset_reading

    circ = {1.5: 0.2377, 1.75: 0.2880, 2.0: 0.3806, 2.25: 0.5090, 2.5: 0.6704, 2.75: 0.8234, 3.0: 0.9624}
    r = fit_onset_measured({g: (v, 1e-7) for g, v in circ.items()}, n_boot=20)
    assert r["delta_aic"] > 2.0 and 1.5 < r["gamma_c"] < 1.75     # what used to be read as a sharp onset
    assert r["plateau_points"] == 1 and not r["bracketed"] and not r["sharp_onset"]
    assert _onset_reading(r, "")["reading"].startswith("threshold not bracketed")
    rng = np.random.default_rng(5)
    sharp = {g: (0.05 + 2 * max(g - 2.1, 0.0) ** 0.5 + 0.01 * rng.standard_normal(), 0.01) for g in circ}
    s = fit_onset_measured(sharp, n_boot=20)
    assert s["sharp_onset"] and s["plateau_points"] >= 2
