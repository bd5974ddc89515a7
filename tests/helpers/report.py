"""A synthetic compared case directory, the input of the report tests and the installed-wheel test."""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from compare.comparison.stage import compare_run
from granconv.case import case_config, validate

from tests.helpers.synthetic_fields import continuum_grid, small_case, write_case_toml, write_roll_bed


def compared_case_dir(root: Path, name: str, height_mm: float, fit=False, stability=False) -> Path:
    """root/NAME: a synthetic case (fields, solutions A and B with rolls; optionally a stability and a
    fit file, the forward fit not converged) and its compare.json, ready for `granconv report`."""
    case = small_case(box={"height_mm": height_mm}, fill={"layers": height_mm * 0.6})
    case = validate({**case_config(case), "name": name})
    d = root / name
    d.mkdir()
    write_case_toml(d / "case.toml", case)
    g = continuum_grid(case, 24, int(24 * height_mm / 30))
    write_roll_bed(d / "fields.h5", case, g, err=1e-3, seed=1)
    write_roll_bed(d / "solution_A.h5", case, g, stage="solve", seed=2, shift=1)
    write_roll_bed(d / "solution_B.h5", case, g, stage="solve", seed=3, n_rolls=4)
    if stability:
        with h5py.File(d / "stability_A.h5", "w") as f:
            q = np.linspace(0.05, 1.5, 30)
            f["q"] = q
            f["gamma"] = np.array([1.05, 1.2])
            f["sigma_eff"] = np.array([-0.05 - 0.1 * (q - 0.4) ** 2, 0.02 - 0.1 * (q - 0.4) ** 2])
            f["gamma_c"] = 1.12
            f["q_m"] = 0.4
    if fit:
        p = {"value": 9.5, "stderr": 0.2, "stderr_bootstrap": 0.3}
        meth = {"params": {"T": p, "R": {"value": 11.0, "stderr": 0.5, "stderr_bootstrap": 0.4}}, "misfit": 0.1,
                "wall_time_s": 0.2, "converged": True, "message": "ok"}
        bad = {**meth, "converged": False, "message": "least_squares did not converge (max evaluations)"}
        fields_hash = h5py.File(d / "fields.h5", "r").attrs["input_hash"]
        (d / "fit_A.json").write_text(json.dumps({
            "stage": "fit", "model": "A", "case_name": name, "fields_input_hash": fields_hash, "input_hash": "h",
            "methods": {"equation": meth, "forward": bad}, "best_method": "equation", "best": meth["params"],
            "converged": True, "all_converged": False}))
    compare_run(d, quiet=True)
    return d
