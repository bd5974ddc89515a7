"""A run directory (one case: case.toml, fields.h5, solution_X.h5, fit_X.json, compare.json) and
directories of them (a sweep): finding what a stage needs there, with the command that makes it."""
from __future__ import annotations

from pathlib import Path

from granconv.errors import InputError

STAGE_HINT = {
    "case.toml": "granconv dem CASE.toml --out {d} (or the sweep) writes it",
    "fields.h5": "granconv cg {d}/particles.h5 --out {d}/fields.h5",
    "compare.json": "granconv compare {d}",
}


def hint(run_dir: Path, name: str) -> str:
    if name.startswith("solution_") and name.endswith(".h5"):
        return f"granconv solve {name[9:-3]} {run_dir}/case.toml --out {run_dir}"
    return STAGE_HINT.get(name, "").format(d=run_dir)


def require(run_dir: Path, name: str) -> Path:
    """RUN_DIR/NAME, or an InputError naming the command that makes it."""
    p = Path(run_dir) / name
    if not p.exists():
        h = hint(Path(run_dir), name)
        raise InputError(f"run dir {run_dir}: missing {name}" + (f" (made by: {h})" if h else ""))
    return p


def run_dir(path) -> Path:
    rd = Path(path)
    if not rd.is_dir():
        raise InputError(f"run dir {rd}: not a directory")
    return rd


def case_dirs(run_dirs) -> list[Path]:
    """Case directories: each RUN_DIR holding case.toml, else its sub-directories that do."""
    out = []
    for rd in map(run_dir, run_dirs):
        if (rd / "case.toml").exists():
            out.append(rd)
            continue
        subs = sorted(p for p in rd.iterdir() if p.is_dir() and (p / "case.toml").exists())
        if not subs:
            raise InputError(f"run dir {rd}: no case.toml in it or in its sub-directories; "
                             "allowed: a case directory or a sweep directory of case directories")
        out.extend(subs)
    return out
