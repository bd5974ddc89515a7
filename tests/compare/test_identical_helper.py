"""The run-directory comparison of the kill tests (tests/helpers/identical.py) finds every kind of
difference but the listed clock readings."""
from __future__ import annotations

import json
import shutil

import h5py
import numpy as np

from tests.helpers.identical import differences


def _run(d):
    (d / "c" / "logs").mkdir(parents=True)
    (d / "c" / "logs" / "x.log").write_text("attempt at 12:00\n")
    with h5py.File(d / "c" / "f.h5", "w") as f:
        f.attrs["input_hash"] = "abc"
        f.attrs["dem_wall_time_s"] = 1.0
        f.attrs["stats_json"] = json.dumps({"wall_s": 1.0, "steps": 5, "r": float("nan")})
        x = f.create_dataset("x", data=np.arange(3.0))
        x.make_scale("x")
        v = f.create_dataset("g/v", data=np.array([1.0, np.nan, 3.0]))
        v.dims[0].attach_scale(x)
        v.attrs["unit"] = "g/omega^2"
    (d / "c" / "fit_A.json").write_text(json.dumps({"T": 1.5, "wall_time_s": 3.0, "status": "done"}))
    (d / "r.html").write_text('<p>generated 2026-01-01 10:00 UTC</p><td class="clock">3.0</td><td>1.5</td>')
    (d / "c.csv").write_text("a,b\n1,2\n")


def _edit_h5(p, fn):
    with h5py.File(p, "a") as f:
        fn(f)


def test_identical_runs_and_clock_readings_compare_equal(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _run(a)
    _run(b)
    _edit_h5(b / "c" / "f.h5", lambda f: f.attrs.modify("dem_wall_time_s", 9.0))
    _edit_h5(b / "c" / "f.h5", lambda f: f.attrs.modify("stats_json", json.dumps(
        {"wall_s": 7.0, "steps": 5, "r": float("nan")})))
    (b / "c" / "fit_A.json").write_text(json.dumps({"T": 1.5, "wall_time_s": 8.0, "status": "up-to-date"}))
    (b / "r.html").write_text('<p>generated 2026-01-02 11:00 UTC</p><td class="clock">8.5</td><td>1.5</td>')
    (b / "c" / "logs" / "x.log").write_text("other attempt\n")
    assert differences(a, b) == []


def test_every_other_difference_is_found(tmp_path):
    a = tmp_path / "a"
    _run(a)
    edits = {
        "dataset byte": lambda d: _edit_h5(d / "c" / "f.h5", lambda f: f["g/v"].__setitem__(0, np.nextafter(1.0, 2))),
        "dataset attribute": lambda d: _edit_h5(d / "c" / "f.h5", lambda f: f["g/v"].attrs.modify("unit", "m")),
        "root attribute": lambda d: _edit_h5(d / "c" / "f.h5", lambda f: f.attrs.modify("input_hash", "abd")),
        "json attribute key": lambda d: _edit_h5(d / "c" / "f.h5", lambda f: f.attrs.modify(
            "stats_json", json.dumps({"wall_s": 1.0, "steps": 6, "r": float("nan")}))),
        "json value": lambda d: (d / "c" / "fit_A.json").write_text(json.dumps({"T": 1.5000001, "wall_time_s": 3.0,
                                                                                  "status": "done"})),
        "json status": lambda d: (d / "c" / "fit_A.json").write_text(json.dumps({"T": 1.5, "wall_time_s": 3.0,
                                                                                   "status": "failed"})),
        "html cell": lambda d: (d / "r.html").write_text(
            '<p>generated 2026-01-01 10:00 UTC</p><td class="clock">3.0</td><td>1.6</td>'),
        "csv": lambda d: (d / "c.csv").write_text("a,b\n1,3\n"),
        "extra file": lambda d: (d / "c" / "f.superseded-12345678.h5").write_bytes(b"x"),
    }
    for what, edit in edits.items():
        b = tmp_path / what.replace(" ", "_")
        shutil.copytree(a, b)
        edit(b)
        assert differences(a, b), f"a changed {what} was not found"
