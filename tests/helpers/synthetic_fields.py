"""Synthetic field files in the shared layout, for the compare/fit/rolls/report tests (no tests here)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from granconv.artifacts import atomic_h5, config_hash
from granconv.case import case_config, load_case, validate
from granconv.fields import Grid, write_grid, write_var

from tests.helpers.cli import EXAMPLES


def small_case(**over) -> dict:
    """The default example case, with section overrides {"section": {key: value}}."""
    raw = {k: v for k, v in case_config(load_case(EXAMPLES / "default.toml")).items()}
    for sec, vals in over.items():
        raw[sec] = {**raw.get(sec, {}), **vals}
    return validate(raw)


def write_case_toml(path, case: dict) -> None:
    """Write a case dict back as TOML (flat sections only; None values are left out)."""
    lines = [f'name = "{case["name"]}"', f'description = "{case.get("description", "")}"']
    for sec, vals in case_config(case).items():
        if not isinstance(vals, dict):
            continue
        lines.append(f"[{sec}]")
        for k, v in vals.items():
            if v is None:
                continue
            if isinstance(v, bool):
                lines.append(f"{k} = {'true' if v else 'false'}")
            elif isinstance(v, str):
                lines.append(f'{k} = "{v}"')
            else:
                lines.append(f"{k} = {v!r}")
    path.write_text("\n".join(lines) + "\n")


def roll_pair(grid: Grid, amp: float = 1e-2, n_rolls: int = 2, z_top: float | None = None):
    """ψ = amp sin(nπx/W) sin(πz/Hz) (zero on the walls) and its flux jx = ∂ψ/∂z, jz = −∂ψ/∂x."""
    X, Z = np.meshgrid(grid.x, grid.z)
    H = z_top or grid.height
    inside = Z <= H
    sx, cx = np.sin(n_rolls * np.pi * X / grid.width), np.cos(n_rolls * np.pi * X / grid.width)
    sz, cz = np.sin(np.pi * Z / H), np.cos(np.pi * Z / H)
    psi = np.where(inside, amp * sx * sz, 0.0)
    jx = np.where(inside, amp * sx * cz * np.pi / H, 0.0)
    jz = np.where(inside, -amp * cx * sz * n_rolls * np.pi / grid.width, 0.0)
    return psi, jx, jz


def write_fields(path, grid: Grid, cycle_mean: dict, *, stderr: dict | None = None, phase: dict | None = None,
                 phase_err: dict | None = None, phases=None, case: dict | None = None, stage: str = "cg",
                 input_hash: str | None = None) -> None:
    cfg = case_config(case) if case else None
    with atomic_h5(path, input_hash=input_hash or config_hash(stage, str(path)), case=cfg, stage=stage) as f:
        write_grid(f, grid)
        for name, arr in cycle_mean.items():
            write_var(f, "cycle_mean", name, arr, stderr=(stderr or {}).get(name))
        for name, arr in (phase or {}).items():
            write_var(f, "phase", name, arr, stderr=(phase_err or {}).get(name), phase=phases)


NPH = 8


def continuum_grid(case, nx=24, nz=32):
    """The case's continuum box on an nx × nz grid."""
    d = case["derived"]
    return Grid(d["continuum_width"], d["continuum_height"], nx, nz)


def write_roll_bed(path, case, grid, *, n_rolls=2, amp=0.05, err=0.0, seed=0, stage="cg", shift=0.0, phases=True):
    """A fields.h5 / solution_X.h5 file: mean density 0.5, a roll pattern, an oscillating phase part."""
    rng = np.random.default_rng(seed)
    _, jx, jz = roll_pair(grid, amp=amp, n_rolls=n_rolls)
    if shift:
        jx, jz = np.roll(jx, int(shift), axis=1), np.roll(jz, int(shift), axis=1)
    rho = np.full(jx.shape, 0.5)
    cm = {"rho": rho, "jx": jx, "jz": jz}
    stderr = None
    if err:
        stderr = {k: np.full(jx.shape, err) for k in ("rho", "jx", "jz")}
        cm = {k: v + err * rng.standard_normal(v.shape) for k, v in cm.items()}
    ph = (np.arange(NPH) + 0.5) * 2 * np.pi / NPH
    phase = None
    if phases:
        osc = np.sin(ph)[:, None, None]
        phase = {"rho": cm["rho"][None] * (1 + 0.1 * osc), "jx": np.broadcast_to(cm["jx"], (NPH,) + jx.shape),
                 "jz": cm["jz"][None] + 0.2 * osc * np.ones_like(jz)}
    write_fields(path, grid, cm, stderr=stderr, phase=phase, phases=ph, case=case, stage=stage,
                 input_hash=f"{stage}-{seed}-{n_rolls}-{shift}")


U5 = 9.81 / (2 * np.pi * 5.0) ** 2 * 1000  # one paper length unit at 5 Hz, in mm


def twin_case(n=10, cycles=4, gamma=1.2, **over):
    """The fit twins' case: a 4 × 4 (paper units) box at 5 Hz, small enough for a 10 × 10 grid to resolve the Stokes layer at R = 1."""
    sec = {"drive": {"gamma": gamma, "frequency_hz": 5.0},
           "box": {"width_mm": 4 * U5, "height_mm": 4 * U5, "gap_mm": 1.2},
           "continuum": {"T": 10.0, "R": 1.0, "mean_density": 0.3, "nx": n, "nz": n, "cycles": cycles,
                         "average_cycles": 2, "converge": "off"},
           "model_b": {"c0_sq": 10.0, "mu": 1.0, "tau": 1.0, "rho_c": 0.6, "beta": 0.5}}
    for k, v in over.items():
        sec[k] = {**sec[k], **v}
    return small_case(**sec)


def roll_run_dir(d: Path, case, solutions=(("A", 2, 2), ("B", 3, 4)), model_attr: bool = False) -> Path:
    """A run directory for compare: case.toml, fields.h5 (two rolls with DEM noise) and one
    solution_<M>.h5 per (model, seed, rolls); `model_attr` records the model as the solve stage does."""
    import h5py

    d.mkdir(parents=True, exist_ok=True)
    write_case_toml(d / "case.toml", case)
    g = continuum_grid(case)
    write_roll_bed(d / "fields.h5", case, g, err=1e-3, seed=1)
    for m, seed, n in solutions:
        write_roll_bed(d / f"solution_{m}.h5", case, g, stage="solve", seed=seed, n_rolls=n)
        if model_attr:
            with h5py.File(d / f"solution_{m}.h5", "r+") as f:
                f.attrs["model"] = m
    return d
