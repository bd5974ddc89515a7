"""Run the CLI as a user would, in a subprocess, and check its one-line errors; repository paths."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "dem_cases" / "examples"


def run_cli(*args, cwd=None, env=None, timeout=600):
    """Run `granconv ARGS` in a subprocess; returns CompletedProcess with text output."""
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "granconv.cli", *map(str, args)], cwd=cwd,
                          env=e, capture_output=True, text=True, timeout=timeout)


def assert_one_line_error(proc, *fragments):
    """Bad input: exit 2, exactly one non-empty stderr line, no traceback, naming each fragment."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for frag in fragments:
        assert frag in lines[0], (frag, lines[0])
