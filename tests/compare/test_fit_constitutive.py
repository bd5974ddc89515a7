"""The constitutive fit (compare.fit.constitutive): twins of the real solver, synthetic stress with blocks, CLI."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from compare.fit.constitutive import fit_constitutive, model_stress
from granconv.fields import Grid, read_fields

from tests.helpers.cli import assert_one_line_error, run_cli
from tests.helpers.synthetic_fields import small_case, twin_case, write_case_toml, write_fields



@pytest.mark.parametrize("model,truth", [("A", {"T": 10.0, "R": 1.0, "b": 0.5, "chi": 0.5}),
                                         ("B", {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0})])
def test_constitutive_twin_of_the_real_solver_within_1_percent(tmp_path, model, truth):
    """Solver fields + the stress of the model's own law; τ from the solution's own momentum balance."""
    from compare.fit.twin import constitutive_twin_file

    sec = {"continuum": {k: v for k, v in truth.items() if k in ("T", "R", "b", "chi")},
           "model_b": {k: v for k, v in truth.items() if k in ("c0_sq", "mu", "tau")}}
    case = twin_case(**sec)
    fs = constitutive_twin_file(tmp_path / "twin.h5", case, model)
    prior = twin_case(continuum={"T": 7.0, "R": 1.6, "b": 0.2, "chi": 0.0}, model_b={"c0_sq": 7.0, "mu": 1.5, "tau": 2.0})
    r = fit_constitutive([fs], prior, model, tuple(truth), n_boot=0)
    assert r.converged, r.message
    for n, v in truth.items():
        assert r.values[n] == pytest.approx(v, rel=1e-2), (n, r.values)
    for name, rel in r.extra["relations"].items():
        assert rel["fve"] > 0.99, (name, rel["fve"])
    assert r.method == "constitutive" and r.n_data > 1000


def _law(rho, vx, vz, grid, T, R):
    return model_stress(rho, vx, vz, grid, T * rho, 1.0 / R)


def synthetic_blocks(path, case, *, T=4.0, R=2.0, n_blocks=10, nph=8, noise=0.02, seed=0, break_bottom=False):
    """Blocks of cycles of a smooth flow whose stress obeys p = Tρ, η = ρ/R, with noise; phase means written."""
    rng = np.random.default_rng(seed)
    g = Grid(4.0, 4.0, 16, 16)
    ph = 2 * np.pi * np.arange(nph) / nph
    t = ph[:, None, None]
    X, Z = np.meshgrid(g.x, g.z)
    rho = 0.3 + 0.1 * np.cos(np.pi * Z / 4) * (1 + 0.5 * np.sin(t)) + 0.05 * np.sin(np.pi * X / 4)
    vx = 0.3 * np.sin(np.pi * X / 4) * np.cos(np.pi * Z / 4) * np.cos(t) + 0.1 * np.sin(2 * t) * Z / 4
    vz = -0.3 * np.cos(np.pi * X / 4) * np.sin(np.pi * Z / 4) * np.cos(t) + 0.2 * np.sin(t) * X / 4
    blocks = {k: [] for k in ("rho", "jx", "jz", "sigma_xx", "sigma_xz", "sigma_zz")}
    for _ in range(n_blocks):
        r = rho * (1 + 0.01 * rng.standard_normal(rho.shape))
        u = vx + 0.02 * rng.standard_normal(vx.shape)
        w = vz + 0.02 * rng.standard_normal(vz.shape)
        st = _law(r, u, w, g, T, R)
        if break_bottom:  # the law does not hold in the bottom third: a pressure that ignores ρ
            bottom = np.broadcast_to(Z < 4 / 3, r.shape)
            for c in ("sigma_xx", "sigma_zz"):
                st[c] = np.where(bottom, 2.0 + 0.5 * np.sin(3 * X + t), st[c])
        for c in ("sigma_xx", "sigma_xz", "sigma_zz"):
            st[c] = st[c] + noise * np.sqrt(np.mean(st[c] ** 2)) * rng.standard_normal(r.shape)
        for k, v in (("rho", r), ("jx", r * u), ("jz", r * w), *st.items()):
            blocks[k].append(v)
    mean = {k: np.mean(v, axis=0) for k, v in blocks.items()}
    err = {k: np.std(v, axis=0, ddof=1) / np.sqrt(n_blocks) for k, v in blocks.items()}
    phase = dict(mean, vx=mean["jx"] / mean["rho"], vz=mean["jz"] / mean["rho"],
                 p=0.5 * (mean["sigma_xx"] + mean["sigma_zz"]))
    p_blocks = 0.5 * (np.array(blocks["sigma_xx"]) + np.array(blocks["sigma_zz"]))
    perr = dict(err, vx=err["jx"] / mean["rho"], vz=err["jz"] / mean["rho"],
                p=np.std(p_blocks, axis=0, ddof=1) / np.sqrt(n_blocks))
    cm = {"rho": mean["rho"].mean(0), "jx": mean["jx"].mean(0), "jz": mean["jz"].mean(0), "p": phase["p"].mean(0)}
    cm["p_c"] = np.where(Z < 4 / 3, 0.95, 0.5) * cm["p"]
    write_fields(path, g, cm, phase=phase, phase_err=perr, phases=ph, case=case)
    with h5py.File(path, "a") as f:
        b = f.create_group("phase_blocks")
        for k, v in blocks.items():
            b[k] = np.array(v, dtype=np.float32)
        b["cycles_per_block"] = np.full(n_blocks, 5.0)
    return read_fields(path)


def _case():
    return twin_case(continuum={"T": 1.0, "R": 10.0})


def test_bootstrap_over_cycles_and_seeds_cover_the_truth(tmp_path):
    case = _case()
    fss = [synthetic_blocks(tmp_path / f"s{i}.h5", case, seed=i) for i in range(3)]
    r = fit_constitutive(fss, case, "A", ("T", "R"), n_boot=60, n_noise=8)
    assert r.converged, r.message
    ex = r.extra
    for n, truth in (("T", 4.0), ("R", 2.0)):
        sc, ss = ex["stderr_bootstrap_cycles"][n], ex["stderr_bootstrap_seeds"][n]
        assert np.isfinite(sc) and sc > 0 and np.isfinite(ss) and ss > 0
        err = max(sc, ss, r.stderr[n])
        assert abs(r.values[n] - truth) < 4 * err + 0.02 * truth, (n, r.values[n], sc, ss, r.stderr[n])
    assert ex["n_fields_files"] == 3 and ex["n_cycle_blocks"] == [10, 10, 10]
    assert len(ex["relations"]["pressure"]["per_phase"]) == 8
    assert ex["pressure_cycle_mean"]["T"] == pytest.approx(4.0, rel=0.02)


def test_region_where_the_law_fails_is_named(tmp_path):
    case = _case()
    fs = synthetic_blocks(tmp_path / "broken.h5", case, break_bottom=True)
    r = fit_constitutive([fs], case, "A", ("T", "R"), n_boot=0, n_noise=0)
    regs = {x["region"]: x for x in r.extra["relations"]["pressure"]["regions"]}
    assert not regs["bottom third of the bed"]["holds"]
    assert regs["top third of the bed"]["holds"] and regs["middle third of the bed"]["holds"]
    assert not regs["contact-dominated cells"]["holds"] and regs["contact-dominated cells"]["contact_share"] > 0.9
    if r.extra["relations"]["pressure"]["fve"] < 0.5:
        assert "bottom third of the bed" in r.message and not r.converged


def test_fit_cli_constitutive_several_fields_and_maps(tmp_path):
    case = _case()
    cpath = tmp_path / "case.toml"
    write_case_toml(cpath, case)
    files = [tmp_path / f"s{i}.h5" for i in range(2)]
    for i, p in enumerate(files):
        synthetic_blocks(p, case, seed=i)
    out = tmp_path / "fit_A.json"
    proc = run_cli("fit", "A", *files, "--case", cpath, "--out", out, "--method", "constitutive", "--boot", "20")
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    assert res["best_method"] == "constitutive" and set(res["methods"]) == {"constitutive"}
    m = res["methods"]["constitutive"]
    assert m["params"]["T"]["value"] == pytest.approx(4.0, rel=0.05)
    maps = read_fields(m["extra"]["residual_maps"])
    assert maps.get("cycle_mean", "pressure_resid_rel").shape == (16, 16)
    # several fields files are for the constitutive route only
    proc = run_cli("fit", "A", *files, "--case", cpath, "--out", tmp_path / "x.json", "--method", "equation")
    assert_one_line_error(proc, "--method constitutive")


def test_fields_without_stress_are_refused(tmp_path):
    case = _case()
    cpath = tmp_path / "case.toml"
    write_case_toml(cpath, case)
    g = Grid(4.0, 4.0, 8, 8)
    ph = 2 * np.pi * np.arange(4) / 4
    one = np.ones((4, 8, 8))
    write_fields(tmp_path / "f.h5", g, {"rho": one[0] * 0.3, "jx": 0 * one[0], "jz": 0 * one[0]},
                 phase={"rho": 0.3 * one, "vx": 0 * one, "vz": 0 * one}, phases=ph, case=case)
    proc = run_cli("fit", "A", tmp_path / "f.h5", "--case", cpath, "--out", tmp_path / "x.json", "--method", "constitutive")
    assert_one_line_error(proc, "phase/sigma_xx", "record_contacts")
