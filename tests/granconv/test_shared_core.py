"""The shared core: case schema, units, artifacts, field layout."""
import math

import h5py
import numpy as np
import pytest

from granconv.artifacts import atomic_h5, config_hash, set_aside, up_to_date
from granconv.case import load_case, validate
from granconv.errors import InputError
from granconv.fields import Grid, read_fields, stream_function, write_grid, write_var
from granconv.units import Units

from tests.helpers.cli import EXAMPLES, assert_one_line_error, run_cli


def test_examples_load():
    for p in EXAMPLES.glob("*.toml"):
        c = load_case(p)
        assert c["derived"]["n_grains"] > 0
        assert 0 < c["derived"]["mean_density"] < 1


def test_units_paper():
    u = Units(25.0)
    assert math.isclose(u.length_m, 9.81 / (2 * math.pi * 25) ** 2)
    assert math.isclose(u.length(u.length_m), 1.0)
    assert math.isclose(u.velocity_m_s, u.length_m / u.time_s)


@pytest.mark.parametrize("raw,frag", [
    ({"drive": {"gamma": -1.0}}, "drive.gamma"),
    ({"drive": {"gamma": float("nan")}}, "drive.gamma"),
    ({"drive": {"gammma": 1.0}}, "drive.gammma"),
    ({"box": {"width_mm": "wide"}}, "box.width_mm"),
    ({"fill": {"layers": 3, "n_grains": 100}}, "fill"),
    ({"grains": {"youngs_modulus_pa": 1e6}}, "grains.youngs_modulus_pa"),
    ({"name": "../evil"}, "name"),
    ({"model_b": {"beta": 1.5}}, "model_b.beta"),
    ({"continuum": {"T": 0.0}}, "continuum.T"),
])
def test_bad_values_name_the_key(raw, frag):
    raw.setdefault("fill", {"layers": 10})
    with pytest.raises(InputError) as e:
        validate(raw)
    assert frag in str(e.value) and "\n" not in str(e.value)


def test_bad_case_cli_one_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[drive]\ngamma = 50\n[fill]\nlayers = 5\n")
    assert_one_line_error(run_cli("case", p), "drive.gamma", "[0, 20]")
    ok = run_cli("case", EXAMPLES / "default.toml")
    assert ok.returncode == 0 and "continuum box" in ok.stdout


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    out = tmp_path / "a.h5"
    with pytest.raises(RuntimeError):
        with atomic_h5(out, input_hash="x") as f:
            f["a"] = np.arange(3)
            raise RuntimeError("boom")
    assert not out.exists() and not list(tmp_path.iterdir())


def test_skip_and_set_aside(tmp_path):
    out = tmp_path / "a.h5"
    h = config_hash({"a": 1})
    with atomic_h5(out, input_hash=h) as f:
        f["a"] = 1
    assert up_to_date(out, h) and not up_to_date(out, config_hash({"a": 2}))
    kept = set_aside(out, log=lambda m: None)
    assert kept.exists() and not out.exists() and h[:8] in kept.name


def test_field_layout_roundtrip_and_stream_function(tmp_path):
    grid = Grid(2.0, 1.0, 64, 32)
    X, Z = np.meshgrid(grid.x, grid.z)
    psi_true = np.sin(np.pi * X / 2.0) * np.sin(np.pi * Z)  # ψ = 0 on the walls
    jx = np.pi * np.sin(np.pi * X / 2) * np.cos(np.pi * Z)       # ∂ψ/∂z
    jz = -np.pi / 2 * np.cos(np.pi * X / 2) * np.sin(np.pi * Z)  # −∂ψ/∂x
    psi, div = stream_function(jx, jz, grid)
    assert np.max(np.abs(psi - psi_true)) < 5e-3
    assert div < 1e-2
    out = tmp_path / "f.h5"
    with atomic_h5(out, input_hash="h", case={"name": "t"}) as f:
        write_grid(f, grid)
        for n, a in (("rho", np.ones_like(jx)), ("jx", jx), ("jz", jz)):
            write_var(f, "cycle_mean", n, a, stderr=0 * a)
        write_var(f, "phase", "rho", np.ones((4, 32, 64)), phase=np.arange(4) * np.pi / 2)
    fs = read_fields(out)
    assert fs.get("cycle_mean", "jx").shape == (32, 64)
    assert fs.get("phase", "rho").shape == (4, 32, 64)
    with h5py.File(out) as f:
        assert f["cycle_mean/rho"].dims[1][0].name == "/cycle_mean/x"  # every group has its coordinates
