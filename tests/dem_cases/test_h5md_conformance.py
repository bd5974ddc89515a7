"""particles.h5 as H5MD 1.1: hard-linked clocks, fixed-length strings, units, what MDAnalysis opens."""
import h5py
import numpy as np
import pytest

from granconv.units import Units

from dem_cases.ingest import _write_layout, h5md_author

F, N = 12, 30


def _store(path, author=None, monkeypatch=None):
    units = Units(25.0)
    rng = np.random.default_rng(3)
    arr = {"step": 1000 + 50 * np.arange(F), "time": 2 * np.pi * np.arange(F) / 4,
           "phase": np.mod(2 * np.pi * np.arange(F) / 4, 2 * np.pi), "cycle": np.arange(F) // 4,
           "plate_z": np.zeros(F), "box_edges": np.array([40.0, 2.5, 50.0])}
    pos, vel = rng.uniform(1, 30, (F, N, 3)), rng.normal(0, 1, (F, N, 3))
    with h5py.File(path, "w") as f:
        p, v = _write_layout(f, arr, N, "0.1.0+test", units)
        p[...], v[...] = pos, vel
        g = f["particles/all"]
        g.create_dataset("id", data=np.arange(N))
        g.create_dataset("radius", data=np.full(N, 1.2)).attrs["unit"] = f"{units.length_m:.6g} m"
    return units, arr, pos, vel


def test_clocks_are_hard_links_and_strings_fixed_length(tmp_path, monkeypatch):
    monkeypatch.setenv("GRANCONV_AUTHOR", "Ada Lovelace")
    _store(tmp_path / "p.h5")
    with h5py.File(tmp_path / "p.h5") as f:
        pos = f["particles/all/position"]
        for el in ("particles/all/velocity", "particles/all/box/edges", "observables/phase", "observables/cycle",
                   "observables/plate_z"):
            for clock in ("step", "time"):
                assert f[el][clock].id == pos[clock].id, f"{el}/{clock} is a copy, not a hard link"
        assert f["particles/all/box"].attrs["boundary"].dtype.kind == "S"
        for grp, key in (("h5md/author", "name"), ("h5md/creator", "name"), ("h5md/creator", "version")):
            tid = f[grp].attrs.get_id(key).get_type()
            assert not tid.is_variable_str(), f"{grp}/{key} is variable-length"
        assert f["h5md/author"].attrs["name"].decode() == "Ada Lovelace"
        assert tuple(f["h5md/modules/units"].attrs["version"]) == (1, 0)
        assert "edges" not in f["particles/all/box"].attrs  # edges is the element, not an attribute


def test_unit_attributes_are_scaled_si(tmp_path):
    cf_units = pytest.importorskip("cf_units")
    units, *_ = _store(tmp_path / "p.h5")
    with h5py.File(tmp_path / "p.h5") as f:
        g = f["particles/all"]
        L = cf_units.Unit(g["radius"].attrs["unit"]).convert(1.0, "m")
        Lz = cf_units.Unit(f["observables/plate_z/value"].attrs["unit"]).convert(1.0, "m")
        assert f["observables/phase/value"].attrs["unit"] == "rad"
        # where MDAnalysis would refuse a `unit`, the same string under another name
        V = cf_units.Unit(g["velocity/value"].attrs["paper_unit_si"]).convert(1.0, "m s-1")
        T = cf_units.Unit(g["position/time"].attrs["paper_unit_si"]).convert(1.0, "s")
    assert L == pytest.approx(units.length_m, rel=1e-5) and Lz == pytest.approx(units.length_m, rel=1e-5)
    assert V == pytest.approx(units.velocity_m_s, rel=1e-5)
    assert T == pytest.approx(units.time_s, rel=1e-5)


def test_author_from_environment_else_login(monkeypatch):
    monkeypatch.setenv("GRANCONV_AUTHOR", "  B. Person ")
    assert h5md_author() == "B. Person"
    monkeypatch.delenv("GRANCONV_AUTHOR")
    assert h5md_author() not in ("", "granconv")


def test_mdanalysis_opens_it(tmp_path):
    """MDAnalysis 2.11 reads it with its H5MD reader. Its unit table has fixed names and no scale factors
    ("0.000397 m" is not in it), so paper-unit values load with convert_units=False; its Universe(path)
    guesses a topology from the extension only (.h5md), whatever `format` says."""
    mda = pytest.importorskip("MDAnalysis")
    units, arr, pos, vel = _store(tmp_path / "p.h5")
    u = mda.Universe.empty(N, trajectory=False)
    u.load_new(str(tmp_path / "p.h5"), format="H5MD", convert_units=False)
    assert len(u.trajectory) == F
    for k, ts in enumerate(u.trajectory):
        np.testing.assert_allclose(ts.positions, pos[k], rtol=1e-6)
        np.testing.assert_allclose(ts.velocities, vel[k], rtol=1e-6)
        assert ts.data["step"] == arr["step"][k] and ts.data["phase"] == pytest.approx(arr["phase"][k])
        np.testing.assert_allclose(ts.dimensions[:3], arr["box_edges"], rtol=1e-6)
