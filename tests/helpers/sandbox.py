"""The bad-input sandbox: run the real CLI on one bad input and check the whole contract.

Used by the bad-input catalogue (tests/granconv/test_bad_inputs.py) and the probes of issue 14
(test_probes*.py): exit 2, one stderr line, no traceback, nothing outside the run directory
created, nothing that existed changed. Also the small synthetic artifacts those tests feed it.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from granconv.artifacts import atomic_h5
from granconv.case import case_config, load_case

from tests.helpers.cli import EXAMPLES, assert_one_line_error, run_cli
from tests.helpers.dem import ISSUE14_CASE, edited

DEFAULT = EXAMPLES / "default.toml"


def snapshot(root: Path) -> dict:
    """SHA-256 of every file under `root`, by path."""
    return {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*") if p.is_file()}


class Sandbox:
    """tmp/in (inputs), tmp/run (run directory with an earlier file), tmp/cwd (working directory)."""

    timeout = 120

    def __init__(self, root: Path):
        self.root = root
        self.inp = root / "in"
        self.run = root / "run"
        self.cwd = root / "cwd"
        for d in (self.inp, self.run, self.cwd):
            d.mkdir(parents=True, exist_ok=True)
        (self.run / "earlier.txt").write_text("written by an earlier run\n")

    def file(self, name: str, text: str | bytes) -> Path:
        p = self.inp / name
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        return p

    def case(self, name: str = "bad.toml", edit: str = "", base: Path = DEFAULT) -> Path:
        return self.file(name, base.read_text() + "\n" + edit)

    def sweep(self, body: str, name: str = "bad_sweep.toml", base: Path = DEFAULT) -> Path:
        return self.file(name, f'base = "{base}"\n{body}')

    def check(self, args, *fragments, env=None, allowed: Path | None = None, cmd_prefix=None, status_prefix=None):
        """Run `granconv ARGS`; assert the bad-input contract. `allowed`: where new files may appear;
        `status_prefix`: status lines of the stage ("granconv dem: ...") tolerated before the one error line."""
        before = snapshot(self.root)
        if cmd_prefix:
            e = dict(os.environ)
            e.update(env or {})
            proc = subprocess.run([*cmd_prefix, sys.executable, "-m", "granconv.cli", *map(str, args)],
                                  cwd=self.cwd, env=e, capture_output=True, text=True, timeout=self.timeout)
        else:
            proc = run_cli(*args, cwd=self.cwd, env=env, timeout=self.timeout)
        if status_prefix:
            lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
            assert all(ln.startswith(status_prefix) for ln in lines[:-1]), proc.stderr
            proc = subprocess.CompletedProcess(proc.args, proc.returncode, proc.stdout, lines[-1] + "\n")
        assert_one_line_error(proc, *fragments)
        after = snapshot(self.root)
        for p, h in before.items():
            assert after.get(p) == h, f"{p} was changed or removed by a failed command"
        new = [p for p in after if p not in before]
        outside = [p for p in new if allowed is None or not p.is_relative_to(allowed)]
        assert not outside, f"files created outside the run directory: {outside}"
        return proc


class PatientSandbox(Sandbox):
    """The sandbox with a longer timeout: on a loaded box the import of numba alone takes minutes."""

    timeout = 900


def tiny(sb: Sandbox, name="tiny.toml", replace=(), extra="") -> Path:
    """Issue 14's tiny case written into the sandbox, with text replacements and extra lines."""
    return sb.file(name, edited(ISSUE14_CASE, replace, extra))


def write_fields(path: Path, case: dict, stage: str = "cg", h: str = "a" * 64) -> None:
    """A fields.h5 / solution.h5 in the shared field layout for `case`."""
    from granconv.fields import Grid, write_grid, write_var

    d = case["derived"]
    grid = Grid(d["continuum_width"], d["continuum_height"], 8, 8)
    phase = np.linspace(0, 2 * np.pi, 4, endpoint=False)
    with atomic_h5(path, input_hash=h, case=case_config(case), stage=stage) as f:
        write_grid(f, grid)
        for v in ("rho", "jx", "jz"):
            write_var(f, "cycle_mean", v, np.full((8, 8), 0.3), stderr=np.full((8, 8), 0.01))
            write_var(f, "phase", v, np.full((4, 8, 8), 0.3), phase=phase)


def write_run_dir(sb: Sandbox, case_for_solutions: dict | None = None, skip: str = "") -> Path:
    """sb.run/case1 with the default case, its fields and solutions A and B (without `skip`)."""
    d = sb.run / "case1"
    d.mkdir()
    case = load_case(DEFAULT)
    shutil.copyfile(DEFAULT, d / "case.toml")
    write_fields(d / "fields.h5", case)
    for m in "AB":
        if f"solution_{m}.h5" != skip:
            write_fields(d / f"solution_{m}.h5", case_for_solutions or case, stage="solve", h=m * 64)
    return d
