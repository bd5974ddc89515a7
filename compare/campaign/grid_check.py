"""Where a bed's grid check lives: the same bed solved and compared on a coarser grid, in a run directory
that shares the bed's DEM inputs (studies/campaign/model_c.py --grid-check writes it, `collect` reads it)."""
from __future__ import annotations

from pathlib import Path

GRID_CHECK_PREFIX = "grid_check_"


def linked_run_dir(case_dir: Path, run: Path) -> Path:
    """`run` with the bed's case.toml copied and its fields.h5 and seed directories linked (never copied),
    so that a solve and a comparison there read the bed's own DEM fields; existing entries are kept."""
    run.mkdir(parents=True, exist_ok=True)
    if not (run / "case.toml").exists():
        (run / "case.toml").write_text((case_dir / "case.toml").read_text())
    for item in [case_dir / "fields.h5", *sorted(case_dir.glob("seed_*"))]:
        if not (run / item.name).exists():
            (run / item.name).symlink_to(item.resolve())
    return run


def grid_check_dir(case_dir: Path, model: str) -> Path:
    """`<bed>/grid_check_<model>/`, prepared by `linked_run_dir`."""
    return linked_run_dir(case_dir, case_dir / f"{GRID_CHECK_PREFIX}{model}")
